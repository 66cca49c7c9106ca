"""Benchmark the penetration solver on MakeHuman assets retargeted onto sampled anny bodies.

    python scripts/bench_penetration.py [hydra overrides, e.g. bench.num_bodies=4]

Composes conf/penetration.yaml (with ``+assets=makehuman`` for the retargeter), samples
``bench.num_bodies`` bodies (the first two forced thin and heavy), retargets every
``bench.assets`` entry onto each, solves each asset alone and one two-layer outfit per body
(``bench.outfit``, inner to outer), and prints the figures of the issue: vertices inside before and
after, deepest vertex after, median displacement of vertices that were not penetrating,
self-intersecting triangle pairs before/after, seconds per asset (warm kernels) and the kernel
compilation time apart (``bench.cold_compile=true`` compiles into an empty cache to time a first run). Writes a before/after picture to ``bench.out_dir``.
"""

from __future__ import annotations

import logging
import sys
import time
from pathlib import Path

import numpy as np
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from bagdata.assets.makehuman import base_mesh_path, load_makehuman_asset, read_base_mesh, read_obj_groups
from bagdata.body.sampling import sample_bodies
from bagdata.penetration.resolver import LayerInput, compile_kernels
from bagdata.penetration.picture import before_after_picture
from bagdata.sdf import BodySDF

REPO = Path(__file__).resolve().parents[1]


def load_assets(entries, folder: Path) -> dict:
    """``{entry: Asset}`` for folder entries such as ``clothes/shoes01`` (``helper/...`` entries excluded)."""
    base = read_base_mesh()
    out = {}
    for entry in entries:
        if entry.startswith("helper/"):
            continue
        mhclo = next((folder / entry).glob("*.mhclo"))
        out[entry] = load_makehuman_asset(mhclo, base, folder_kind=Path(entry).parts[0])
    return out


def helper_shell(name: str) -> tuple[np.ndarray, np.ndarray]:
    """Vertex indices (K,) into the anny/hm08 mesh and faces (F, 3) on them of a base-mesh helper
    group, e.g. ``tights`` (the ``helper-tights`` shell that MakeHuman suits are registered to)."""
    faces = read_obj_groups(base_mesh_path())
    _, all_faces, groups = faces
    f = all_faces[groups[f"helper-{name}"]]
    used = np.unique(f)
    remap = np.full(all_faces.max() + 1, -1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    return used, remap[f]


def bodies_with_extremes(model, cfg) -> torch.Tensor:
    params = sample_bodies(model, instantiate(cfg.body.shape_sampler), instantiate(cfg.body.pose_sampler),
                           cfg.bench.num_bodies, cfg.bench.seed)
    shape = torch.tensor([p.shape for p in params], dtype=model.dtype)
    lam = torch.tensor([p.arm_lambda for p in params], dtype=model.dtype)
    w = model.shape_labels.index("weight")
    if shape.shape[0] >= 2:
        shape[0, w], shape[1, w] = 0.0, 1.0  # thin and heavy
    return model.forward(shape, lam)


def main(overrides: list[str]) -> None:
    logging.basicConfig(level=logging.WARNING)
    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base=None):
        cfg = compose("penetration", overrides=["+assets=makehuman", *overrides])
    if cfg.bench.cold_compile:  # measure a first run: compile into a fresh, empty kernel cache
        import tempfile

        import warp as wp

        wp.config.kernel_cache_dir = tempfile.mkdtemp(prefix="warp_cold_")
    compile_s = compile_kernels(cfg.resolver.solver.device)
    print(f"kernel compilation ({'cold, empty cache' if cfg.bench.cold_compile else 'cache load'}): {compile_s:.2f} s")
    model = instantiate(cfg.body.model)
    retargeter = instantiate(cfg.assets.retargeter)(body_model=model)
    resolver = instantiate(cfg.resolver)
    folder = Path(cfg.bench.assets_dir)
    folder = folder if folder.is_absolute() else (Path.cwd() / folder)
    outfits = [list(o) for o in cfg.bench.outfits]
    library = load_assets(list(dict.fromkeys([*cfg.bench.assets, *(e for o in outfits for e in o)])), folder)
    helpers = {e: helper_shell(e.split("/", 1)[1]) for o in outfits for e in o if e.startswith("helper/")}
    assets = [library[e] for e in cfg.bench.assets]
    bindings = {a.id: retargeter.bind(a) for a in library.values()}
    bodies = bodies_with_extremes(model, cfg)
    rows = []
    pair_rows = []
    picture_case = None
    n = bodies.vertices.shape[0]
    for b in range(n):
        sdf = BodySDF.from_body(bodies, b)
        posed = {a.id: retargeter.retarget(bindings[a.id], bodies, b, quality=False) for a in library.values()}
        for a in assets:
            layer = LayerInput(a.id, posed[a.id].vertices, posed[a.id].faces)
            t0 = time.perf_counter()
            res = resolver.resolve(sdf, [layer])
            rep = res.layers[0]
            rows.append((a.id, b, rep, time.perf_counter() - t0))
            if picture_case is None or rep.inside_before > picture_case[3].inside_before:
                if a.category != "hair" or picture_case is None:
                    picture_case = (b, layer, res.vertices[0], rep)
            print(f"body {b:2d} {a.id:32s} inside {rep.inside_before:7.2%} -> {rep.inside_after:6.2%}  "
                  f"depth {1e3 * rep.max_depth_before:5.1f} -> {1e3 * rep.max_depth_after:4.2f} mm  "
                  f"disp(clear) med {1e3 * rep.disp_median_clear:5.3f} mm  "
                  f"self-x {rep.self_intersections_before}->{rep.self_intersections_after}  "
                  f"it {rep.iterations:3d}  {rows[-1][3]:5.2f} s", flush=True)
        for outfit in outfits:
            layers = []
            for e in outfit:
                if e in helpers:
                    idx, hf = helpers[e]
                    layers.append(LayerInput(e, bodies.vertices[b, idx].numpy().astype(np.float64), hf))
                else:
                    r = posed[library[e].id]
                    layers.append(LayerInput(library[e].id, r.vertices, r.faces))
            res = resolver.resolve(sdf, layers)
            for p in res.pairs:
                pair_rows.append((b, p, res.layers))
                print(f"body {b:2d} outfit {p.inner} under {p.outer}: inner vertices outside the covering outer "
                      f"layer (> {1e3 * p.tolerance:.0f} mm) {p.outside_before} -> {p.outside_after} of {p.covered}; "
                      + "; ".join(f"{r.name} inside {r.inside_before:.2%}->{r.inside_after:.2%} self-x "
                                  f"{r.self_intersections_before}->{r.self_intersections_after}" for r in res.layers))
    summarise(rows, pair_rows, compile_s, n)
    if cfg.bench.picture and picture_case is not None:
        out_dir = Path(cfg.bench.out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        b, layer, after, rep = picture_case
        sdf = BodySDF.from_body(bodies, b)
        path = before_after_picture(out_dir / "before_after.png", sdf, layer.vertices, after, title=f"{layer.name}, body {b}")
        print(f"picture: {path}")


def summarise(rows, pair_rows, compile_s: float, n_bodies: int) -> None:
    print(f"\n== summary: {n_bodies} bodies, machine shared (2 cores), kernels warm; compile {compile_s:.2f} s apart ==")
    ids = sorted({r[0] for r in rows})
    for i in ids + ["ALL"]:
        rs = [r for r in rows if i in ("ALL", r[0])]
        reps = [r[2] for r in rs]
        secs = np.array([r[3] for r in rs])
        print(f"{i:32s} n={len(rs):3d} inside before {np.mean([r.inside_before for r in reps]):7.2%} "
              f"after {np.mean([r.inside_after for r in reps]):6.3%} | max depth after "
              f"{1e3 * max(r.max_depth_after for r in reps):.3f} mm | median disp(clear) worst "
              f"{1e3 * max(r.disp_median_clear for r in reps):.3f} mm | self-x grew in "
              f"{sum(r.self_intersections_after > r.self_intersections_before for r in reps)} (pairs "
              f"{sum(r.self_intersections_before for r in reps)}->{sum(r.self_intersections_after for r in reps)}, "
              f"worst +{max(r.self_intersections_after - r.self_intersections_before for r in reps)}) | "
              f"s/asset median {np.median(secs):.2f} max {secs.max():.2f} | proxy s {np.median([r.proxy_seconds for r in reps]):.2f}"
              f" solve s {np.median([r.solve_seconds for r in reps]):.2f} | iters med {np.median([r.iterations for r in reps]):.0f}")
    for key in sorted({(p.inner, p.outer) for _, p, _ in pair_rows}):
        ps = [p for _, p, _ in pair_rows if (p.inner, p.outer) == key]
        lays = [la for _, p, la in pair_rows if (p.inner, p.outer) == key]
        print(f"two-layer outfit {key[0]} under {key[1]}: {len(ps)} bodies, inner vertices outside the covering "
              f"outer layer (> 1 mm) before {sum(p.outside_before for p in ps)} -> after {sum(p.outside_after for p in ps)}"
              f" (worst body {max(p.outside_after for p in ps)}); max depth after "
              f"{1e3 * max(r.max_depth_after for la in lays for r in la):.3f} mm; self-x per layer "
              + ", ".join(f"{la_[k].name} {sum(la[k].self_intersections_before for la in lays)}->"
                          f"{sum(la[k].self_intersections_after for la in lays)}" for la_ in lays[:1] for k in range(len(la_)))
              + f"; s/outfit median {np.median([sum(r.seconds for r in la) for la in lays]):.2f}")


if __name__ == "__main__":
    main(sys.argv[1:])
