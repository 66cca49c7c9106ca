"""Benchmark the penetration solver on MakeHuman assets retargeted onto anny bodies.

    python scripts/bench_penetration.py [hydra overrides]
    python scripts/bench_penetration.py bench.num_bodies=4 'bench.assets=[clothes/female_sportsuit01]'
    python scripts/bench_penetration.py assets.dir=/path/to/makehuman bench.asset=clothes/female_sportsuit01 bench.body=heavy

Composes conf/bench/penetration.yaml (the solver as ``resolver``; the MakeHuman asset folder ``assets.dir``, as
for bag-build and scripts/bench_retarget.py), builds ``bench.num_bodies`` bodies
(:mod:`bagdata.body.bench_bodies`: thin, heavy, heavy-muscular, thin-frail, then sampled with
``bench.seed``; the same bodies as scripts/bench_retarget.py), retargets every ``bench.assets``
entry (``all``: every clothes and hair item of the folder) onto each, solves each asset alone and
the two-layer ``bench.outfits`` on each body, and prints per solve and in a summary, against the
goals of the issue:

- the surface figures after the solve (:func:`bagtrain.penetration.surface_figures`, samples laid
  out independently of the solver's): deepest surface sample inside the body, body-cloth
  triangle pairs that intersect, share of the area inside;
- for the outfits, the inner layer's surface sticking out of its covering layer;
- the median displacement of the cloth that was clear, each layer's area and edge-length change;
- seconds per asset with warm kernels (compilation timed apart).

Writes a lit before/after render (body and cloth, zoomed on the asset) of ``bench.asset`` on
``bench.body`` (index or name) to ``bench.picture``.
"""

from __future__ import annotations

import logging
import sys
import time

import numpy as np
from hydra.utils import instantiate

from bagdata.assets.library import load_makehuman_entries, makehuman_entries, resolve_path
from bagdata.assets.makehuman import base_mesh_path, read_obj_groups
from bagdata.body.bench_bodies import bench_bodies, body_index, body_names
from bagdata.cli.app import compose_config
from bagdata.sdf import BodySDF
from bagtrain.penetration import LayerInput, compile_kernels
from bagtrain.penetration.picture import before_after_render

GOALS = {"depth_mm": 1.0, "pairs": 0, "disp_clear_mm": 1.0, "area_pct": 2.0, "max_s": 10.0, "median_s": 2.0}


def helper_shell(name: str) -> tuple[np.ndarray, np.ndarray]:
    """Vertex indices (K,) into the anny/hm08 mesh and faces (F, 3) on them of a base-mesh helper
    group, e.g. ``tights`` (the ``helper-tights`` shell that MakeHuman suits are registered to)."""
    _, all_faces, groups = read_obj_groups(base_mesh_path())
    f = all_faces[groups[f"helper-{name}"]]
    used = np.unique(f)
    remap = np.full(all_faces.max() + 1, -1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    return used, remap[f]


def _row(rep) -> str:
    a, b = rep.surface_before, rep.surface_after
    return (f"surface inside {a.area_inside_fraction:7.3%} -> {b.area_inside_fraction:6.3%}  depth "
            f"{1e3 * a.max_depth:5.2f} -> {1e3 * b.max_depth:5.3f} mm  pairs {a.intersecting_pairs:4d} -> "
            f"{b.intersecting_pairs:3d}  disp(clear) med {1e3 * rep.disp_median_clear:5.3f} mm  area "
            f"{100 * rep.area_change:+6.2f} %  edge med {100 * rep.edge_change_median:5.2f} % max "
            f"{100 * rep.edge_change_max:6.1f} %  lift {1e3 * rep.lift:4.1f} mm  pressed {1e3 * rep.yielded:4.1f} mm"
            f"{'  taut' if rep.relaxed else ''}  self-x {rep.self_intersections_before}"
            f"->{rep.self_intersections_after}  {'ok' if rep.converged else 'NOT CLEAR'}  {rep.seconds:5.2f} s")


def main(overrides: list[str]) -> None:
    logging.basicConfig(level=logging.WARNING)
    cfg = compose_config("bench/penetration", overrides)
    bench = cfg.bench
    if bench.cold_compile:  # measure a first run: compile into a fresh, empty kernel cache
        import tempfile

        import warp as wp

        wp.config.kernel_cache_dir = tempfile.mkdtemp(prefix="warp_cold_")
    compile_s = compile_kernels(cfg.resolver.solver.device)
    print(f"kernel compilation ({'cold, empty cache' if bench.cold_compile else 'cache load'}): {compile_s:.2f} s")
    folder = resolve_path(cfg.assets.dir)
    if not folder.is_dir():
        raise ValueError(f"assets.dir={cfg.assets.dir!r}: no such folder ({folder})")
    entries = makehuman_entries(folder) if bench.assets in ("all", None) else list(bench.assets)
    outfits = [list(o) for o in bench.outfits]
    model = instantiate(cfg.body.model)
    retargeter = instantiate(cfg.assets.retargeter)(body_model=model)
    resolver = instantiate(cfg.resolver)
    wanted = list(dict.fromkeys([*entries, *(e for o in outfits for e in o),
                                 *([bench.asset] if bench.picture else [])]))
    library = load_makehuman_entries(wanted, folder)
    helpers = {e: helper_shell(e.split("/", 1)[1]) for o in outfits for e in o if e.startswith("helper/")}
    bindings = {e: retargeter.bind(a) for e, a in library.items()}
    bodies = bench_bodies(model, cfg.body, bench.num_bodies, bench.seed)
    names = body_names(bench.num_bodies)
    pic_body = body_index(bench.body, bench.num_bodies) if bench.picture else -1
    print(f"{len(entries)} assets x {len(names)} bodies ({', '.join(names[:4])}, ...), {len(outfits)} outfits; "
          f"assets.dir={folder}")
    rows, outfit_rows, picture = [], [], None
    for b in range(len(names)):
        sdf = BodySDF.from_body(bodies, b)
        posed = {e: retargeter.retarget(bindings[e], bodies, b, quality=False) for e in library}
        for e in entries:
            layer = LayerInput(e, posed[e].vertices, posed[e].faces)
            t0, c0 = time.perf_counter(), time.process_time()
            res = resolver.resolve(sdf, [layer])
            seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
            rep = res.layers[0]
            rows.append((e, b, rep, seconds, cpu))
            print(f"{names[b]:15s} {e:32s} {_row(rep)} (cpu {cpu:5.2f} s)", flush=True)
            if b == pic_body and e == bench.asset:
                picture = (layer, res.vertices[0], rep)
        for outfit in outfits:
            layers = []
            for e in outfit:
                if e in helpers:
                    idx, hf = helpers[e]
                    layers.append(LayerInput(e, bodies.vertices[b, idx].numpy().astype(np.float64), hf))
                else:
                    layers.append(LayerInput(e, posed[e].vertices, posed[e].faces))
            t0 = time.perf_counter()
            res = resolver.resolve(sdf, layers)
            seconds = time.perf_counter() - t0
            outfit_rows.append((tuple(outfit), b, res, seconds))
            for rep in res.layers:
                print(f"{names[b]:15s} outfit layer {rep.name:25s} {_row(rep)}", flush=True)
            for p in res.pairs:
                s0, s1 = p.surface_before, p.surface_after
                print(f"{names[b]:15s} outfit {p.inner} under {p.outer}: inner surface outside the outer "
                      f"(> {1e3 * p.tolerance:.0f} mm) {s0.area_outside_fraction:.3%} -> {s1.area_outside_fraction:.3%}"
                      f", farthest {1e3 * s0.max_outside:.2f} -> {1e3 * s1.max_outside:.2f} mm, crossing pairs {s0.intersecting_pairs} -> "
                      f"{s1.intersecting_pairs}; vertices outside {p.outside_before} -> {p.outside_after}; "
                      f"{seconds:.2f} s", flush=True)
    summarise(rows, outfit_rows, compile_s, names)
    if picture is not None:
        layer, after, rep = picture
        b = pic_body
        s0, s1 = rep.surface_before, rep.surface_after
        path = before_after_render(
            bench.picture, bodies.vertices[b].numpy(), np.asarray(bodies.skin_faces), [layer.faces],
            [layer.vertices], [after], title=f"{layer.name} on the {names[b]} body (anny)",
            labels=(f"before: {s0.area_inside_fraction:.2%} of the surface inside the body, deepest "
                    f"{1e3 * s0.max_depth:.1f} mm, {s0.intersecting_pairs} crossing triangle pairs",
                    f"after: {s1.area_inside_fraction:.2%} inside, deepest {1e3 * s1.max_depth:.2f} mm, "
                    f"{s1.intersecting_pairs} crossing pairs; area {100 * rep.area_change:+.2f} %"),
            resolution=int(bench.picture_resolution))
        print(f"picture: {path}")


def summarise(rows, outfit_rows, compile_s: float, names: list[str]) -> None:
    print(f"\n== summary: {len(names)} bodies, kernels warm (compile/cache load {compile_s:.2f} s apart) ==")
    ids = sorted({r[0] for r in rows})
    for i in ids + ["ALL"]:
        rs = [r for r in rows if i in ("ALL", r[0])]
        if not rs:
            continue
        reps = [r[2] for r in rs]
        secs = np.array([r[3] for r in rs])
        cpus = np.array([r[4] for r in rs])
        print(f"{i:32s} n={len(rs):3d} depth after max {1e3 * max(r.surface_after.max_depth for r in reps):6.3f} mm | "
              f"pairs after {sum(r.surface_after.intersecting_pairs for r in reps):3d} | area inside after max "
              f"{max(r.surface_after.area_inside_fraction for r in reps):.4%} | disp(clear) median "
              f"{1e3 * np.median([r.disp_median_clear for r in reps]):.3f} worst {1e3 * max(r.disp_median_clear for r in reps):.3f} mm"
              f" | |area| max {100 * max(abs(r.area_change) for r in reps):.2f} % | edge med "
              f"{100 * np.median([r.edge_change_median for r in reps]):.2f} % | not clear "
              f"{sum(not r.converged for r in reps)} | s median {np.median(secs):.2f} max {secs.max():.2f} (cpu "
              f"{np.median(cpus):.2f}, {cpus.max():.2f})")
    for key in sorted({o[0] for o in outfit_rows}):
        os_ = [o for o in outfit_rows if o[0] == key]
        pairs = [p for o in os_ for p in o[2].pairs]
        lays = [la for o in os_ for la in o[2].layers]
        print(f"outfit {' + '.join(key)}: {len(os_)} bodies | inner surface outside the outer after: max "
              f"{max(p.surface_after.area_outside_fraction for p in pairs):.4%}, farthest "
              f"{1e3 * max(p.surface_after.max_outside for p in pairs):.2f} mm, crossing pairs "
              f"{sum(p.surface_after.intersecting_pairs for p in pairs)} | depth after max "
              f"{1e3 * max(r.surface_after.max_depth for r in lays):.3f} mm, body pairs "
              f"{sum(r.surface_after.intersecting_pairs for r in lays)} | |area| max "
              f"{100 * max(abs(r.area_change) for r in lays):.2f} % | lift "
              + ", ".join(f"{la.name} {1e3 * np.median([r.lift for r in lays if r.name == la.name]):.1f} mm"
                          for la in os_[0][2].layers)
              + " | pressed in " + ", ".join(f"{la.name} {1e3 * max(r.yielded for r in lays if r.name == la.name):.1f} mm"
                                            for la in os_[0][2].layers)
              + f" | s median {np.median([o[3] for o in os_]):.2f} max {max(o[3] for o in os_):.2f}")
    reps = [r[2] for r in rows] + [la for o in outfit_rows for la in o[2].layers]
    if not reps:
        return
    secs = np.array([r[3] for r in rows] or [0.0])
    cpus = np.array([r[4] for r in rows] or [0.0])
    pairs = [p for o in outfit_rows for p in o[2].pairs]
    checks = [
        ("no surface sample > 1 mm inside the body", 1e3 * max(r.surface_after.max_depth for r in reps), "mm",
         GOALS["depth_mm"]),
        ("intersecting body-cloth triangle pairs", sum(r.surface_after.intersecting_pairs for r in reps), "",
         GOALS["pairs"]),
        ("inner surface outside its covering layer (area share, %)",
         100 * max((p.surface_after.area_outside_fraction for p in pairs), default=0.0), "%", 0.0),
        ("median displacement of clear cloth (median over solves)",
         1e3 * np.median([r.disp_median_clear for r in reps]), "mm", GOALS["disp_clear_mm"]),
        ("layer area change, worst", 100 * max(abs(r.area_change) for r in reps), "%", GOALS["area_pct"]),
        ("seconds per asset, worst", float(secs.max()), "s", GOALS["max_s"]),
        ("seconds per asset, median", float(np.median(secs)), "s", GOALS["median_s"]),
        ("CPU seconds per asset, worst", float(cpus.max()), "s", GOALS["max_s"]),
        ("CPU seconds per asset, median", float(np.median(cpus)), "s", GOALS["median_s"]),
        ("seconds per outfit layer, worst", max((la.seconds for o in outfit_rows for la in o[2].layers), default=0.0),
         "s", GOALS["max_s"]),
        ("seconds per outfit layer, median", float(np.median([la.seconds for o in outfit_rows for la in o[2].layers]
                                                             or [0.0])), "s", GOALS["median_s"]),
        ("seconds per outer outfit layer (over another), median",
         float(np.median([la.seconds for o in outfit_rows for la in o[2].layers[1:]] or [0.0])), "s",
         GOALS["median_s"]),
    ]
    import os

    print(f"\n== goals (load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores at the end) ==")
    for label, value, unit, goal in checks:
        print(f"{'MET ' if value <= goal else 'MISS'} {label}: {value:.3f} {unit} (goal <= {goal})")


if __name__ == "__main__":
    main(sys.argv[1:])
