"""Benchmark and quality figures for retargeting: MakeHuman assets onto sampled anny bodies.

Prints, per asset, the fraction of vertices inside the body (median and worst over the bodies),
the deepest penetration and the mean offset change, then the time to bind (once per asset) and
milliseconds per asset per body to retarget (with and without the signed-distance quality).

    python scripts/bench_retarget.py --bodies 20 --select suit
    python scripts/bench_retarget.py --select all --override assets.retargeter.clearance=0
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

import numpy as np
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

REPO = Path(__file__).resolve().parents[1]


def extreme_shapes(model) -> torch.Tensor:
    """Thin, heavy, heavy-and-muscular and thin-and-frail bodies (the rest of the phenotypes 0.5)."""
    lab = model.shape_labels
    out = model.default_shape().repeat(4, 1).clone()
    for row, (weight, muscle) in enumerate([(0.0, 0.5), (1.0, 0.5), (1.0, 1.0), (0.0, 0.0)]):
        out[row, lab.index("weight")] = weight
        out[row, lab.index("muscle")] = muscle
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bodies", type=int, default=20, help="bodies in all (4 of them thin/heavy extremes)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--select", default="suit", help="category to run (suit, hair, shoes, hat, ...) or 'all'")
    ap.add_argument("--builtin", action="store_true", help="also run the built-in garments")
    ap.add_argument("--override", action="append", default=[], help="Hydra override for conf/assets/makehuman.yaml")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)

    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base=None):
        body_cfg = compose("bodies")
        asset_cfg = compose("assets/makehuman", args.override)
        builtin_cfg = compose("assets/builtin")
    model = instantiate(body_cfg.body.model)
    library = instantiate(asset_cfg.assets.library)
    if args.builtin:
        library = library.merged(instantiate(builtin_cfg.assets.library, builtin={"body_model": model}))
    retargeter = instantiate(asset_cfg.assets.retargeter)(body_model=model)

    from bagdata.body.sampling import sample_bodies

    n_sampled = max(args.bodies - 4, 0)
    params = sample_bodies(model, instantiate(body_cfg.body.shape_sampler), instantiate(body_cfg.body.pose_sampler),
                           n_sampled, seed=args.seed)
    shapes = torch.cat([torch.tensor([p.shape for p in params], dtype=torch.float64).reshape(-1, model.num_shape),
                        extreme_shapes(model)])[: args.bodies]
    gen = torch.Generator().manual_seed(args.seed + 1)
    lam = torch.cat([torch.tensor([p.arm_lambda for p in params], dtype=torch.float64),
                     torch.rand(4, generator=gen, dtype=torch.float64)])[: args.bodies]
    with torch.no_grad():
        bodies = model.forward(shapes, lam)
    nb = bodies.vertices.shape[0]

    assets = [a for a in library if args.select == "all" or a.category == args.select or a.id.startswith("builtin/")]
    print(f"{len(assets)} assets x {nb} anny bodies (4 thin/heavy extremes), overrides {args.override or 'none'}")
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
