"""Benchmark and quality figures for retargeting: MakeHuman assets onto sampled anny bodies.

Prints, per asset, the fraction of vertices inside the body (median and worst over the bodies),
the deepest penetration and the mean offset change, then the time to bind (once per asset) and
milliseconds per asset per body to retarget (with and without the signed-distance quality).

    python scripts/bench_retarget.py bench.num_bodies=20 'bench.assets=[clothes/female_sportsuit01]'
    python scripts/bench_retarget.py assets.dir=/path/to/makehuman assets.retargeter.clearance=0

Hydra overrides of conf/bench/penetration.yaml, as scripts/bench_penetration.py:
the same bodies for the same ``bench.num_bodies`` and ``bench.seed`` (:mod:`bagdata.body.bench_bodies`), the
asset folder ``assets.dir``, the assets ``bench.assets`` (``all``: every clothes and hair item),
``bench.builtin=true`` adds the built-in procedural garments.
"""

from __future__ import annotations

import logging
import sys
import time

import numpy as np
import torch
from hydra.utils import instantiate

from bagdata.assets.library import load_makehuman_entries, makehuman_entries, resolve_path
from bagdata.body.bench_bodies import bench_bodies
from bagdata.cli.app import compose_config


def main(overrides: list[str]) -> None:
    logging.basicConfig(level=logging.WARNING)
    cfg = compose_config("bench/penetration", overrides)
    builtin_cfg = compose_config("assets/builtin")
    bench = cfg.bench
    model = instantiate(cfg.body.model)
    folder = resolve_path(cfg.assets.dir)
    if not folder.is_dir():
        raise ValueError(f"assets.dir={cfg.assets.dir!r}: no such folder ({folder})")
    entries = makehuman_entries(folder) if bench.assets in ("all", None) else list(bench.assets)
    library = list(load_makehuman_entries(entries, folder).values())
    if bench.builtin:
        library += list(instantiate(builtin_cfg.assets.library, builtin={"body_model": model}))
    retargeter = instantiate(cfg.assets.retargeter)(body_model=model)
    bodies = bench_bodies(model, cfg.body, bench.num_bodies, bench.seed)
    nb = bodies.vertices.shape[0]
    overrides = overrides or ["none"]
    assets = library
    print(f"{len(assets)} assets x {nb} anny bodies (thin, heavy, heavy-muscular, thin-frail first), "
          f"overrides {' '.join(overrides)}")
    print(f"{'asset':34s} {'verts':>6s} {'in% med':>8s} {'in% max':>8s} {'depth mm':>9s} {'offs mm':>8s} "
          f"{'bind ms':>8s} {'ms/body':>8s} {'+quality':>9s}")
    all_med, all_max, pooled, t_plain, t_quality = [], [], [], [], []
    for a in assets:
        t0 = time.perf_counter()
        binding = retargeter.bind(a)
        t_bind = time.perf_counter() - t0
        t0 = time.perf_counter()
        for i in range(nb):
            retargeter.retarget(binding, bodies, i, quality=False)
        t_p = (time.perf_counter() - t0) / nb
        t0 = time.perf_counter()
        qs = [retargeter.retarget(binding, bodies, i).quality for i in range(nb)]
        t_q = (time.perf_counter() - t0) / nb
        inside = np.array([q.inside_fraction for q in qs])
        all_med.append(np.median(inside))
        pooled.extend(inside.tolist())
        all_max.append(inside.max())
        t_plain.append(t_p)
        t_quality.append(t_q)
        print(f"{a.id:34s} {a.num_vertices:6d} {100 * np.median(inside):8.2f} {100 * inside.max():8.2f} "
              f"{1000 * max(q.max_depth for q in qs):9.2f} {1000 * np.mean([q.offset_change for q in qs]):8.2f} "
              f"{1000 * t_bind:8.1f} {1000 * t_p:8.1f} {1000 * t_q:9.1f}")
    print(f"inside fraction over all {len(pooled)} asset-body pairs: median {100 * np.median(pooled):.2f} %, "
          f"worst {100 * max(pooled):.2f} %")
    print(f"inside fraction over assets: median of medians {100 * np.median(all_med):.2f} %, "
          f"worst median {100 * max(all_med):.2f} %, worst single body {100 * max(all_max):.2f} %")
    print(f"retarget: {1000 * np.mean(t_plain):.1f} ms per asset per body (binding cached), "
          f"{1000 * np.mean(t_quality):.1f} ms with quality; torch threads {torch.get_num_threads()}")


if __name__ == "__main__":
    main(sys.argv[1:])
