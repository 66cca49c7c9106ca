"""Re-posing quality of bag-dress outputs: each dressed layer re-posed to arm poses lambda in {0, 0.5, 1}
on its own body shape and on ``--shapes`` other sampled shapes, with two weight transfers:

* ``closest``: every vertex takes the weights at its closest body point (no match test, nothing inpainted);
* ``configured``: conf/dress.yaml's retargeter (matches where distance and normal agree, the rest
  inpainted harmonically, Abdrashitov et al. 2023).

    python scripts/repose_figures.py --runs out/dress out/dress_2 [--shapes 2 --seed 0]

Each run's dressed.glb gives the layers as dressed (skinned in the input pose) and report.json the
body. Prints per setting, shape (the run's own, or the others) and target lambda: the share of the
surface inside the target body (median, worst over layers x shapes), the p99 relative edge-length change, and the self-intersecting
triangle pairs the re-pose added (median, worst).
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import numpy as np
import torch
from hydra.utils import instantiate

from bagdata.assets.types import Asset
from bagdata.body.base import BodyParams
from bagdata.cli.app import compose_config
from bagdata.geometry import unique_edges
from bagdata.metrics.intersections import intersecting_pairs
from bagdata.metrics.penetration import surface_figures
from bagdata.sdf import BodySDF
from bagtrain.dress.gltf_read import read_glb, skinned_positions

LAMBDAS = (0.0, 0.5, 1.0)
log = logging.getLogger("repose_figures")


def edge_change_p99(before: np.ndarray, after: np.ndarray, faces: np.ndarray) -> float:
    """p99 of ``|l' / l - 1|`` over the unique edges of ``faces``."""
    e = unique_edges(faces)
    lb = np.linalg.norm(before[e[:, 0]] - before[e[:, 1]], axis=1)
    la = np.linalg.norm(after[e[:, 0]] - after[e[:, 1]], axis=1)
    ok = lb > 1e-9
    return float(np.quantile(np.abs(la[ok] / lb[ok] - 1), 0.99))


def welded(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mesh with the vertices a UV atlas split along its seams joined again (equal positions)."""
    v, inverse = np.unique(vertices, axis=0, return_inverse=True)
    return v, inverse.reshape(-1)[faces]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=Path, nargs="+", required=True, help="bag-dress out_dirs")
    ap.add_argument("--shapes", type=int, default=2, help="other body shapes to re-pose onto")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--samples-per-m2", type=float, default=20000.0)
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    cfg = compose_config("dress")
    body_model = instantiate(cfg.body.model)
    shapes = instantiate(cfg.body.shape_sampler)(body_model, args.shapes, torch.Generator().manual_seed(args.seed))
    settings = {"closest": {"match_distance": 10.0, "match_angle_deg": 180.0}, "configured": {}}
    rows: dict[tuple[str, str, float], list[tuple[float, float, int]]] = {}
    for run in args.runs:
        report = json.loads((run / "report.json").read_text())
        body = BodyParams.from_dict(report["body"])
        glb = read_glb(run / "dressed.glb")
        layers = [(la["name"], *welded(*skinned_positions(glb, la["name"]))) for la in report["layers"]]
        targets = [body.shape] + [tuple(float(x) for x in s) for s in shapes]
        with torch.no_grad():
            outs = {(i, lam): body_model.forward_params([BodyParams(body.model, s, lam)])
                    for i, s in enumerate(targets) for lam in LAMBDAS}
        sdfs = {k: BodySDF.from_body(o, 0) for k, o in outs.items()}
        for name, v, f in layers:
            pairs_before = len(intersecting_pairs(v, f))
            for setting, over in settings.items():
                rt = instantiate(cfg.rigging.retargeter, **over)(body_model=body_model)
                asset = Asset(id=f"{run.name}/{name}", category=cfg.category, z_depth=0, vertices=v, faces=f,
                              color=np.full(3, 0.7), source=str(run), body=body)
                binding = rt.bind(asset)
                for (i, lam), out in outs.items():
                    moved = rt.retarget(binding, out, 0, quality=False).vertices
                    fig = surface_figures(sdfs[(i, lam)], moved, f, samples_per_m2=args.samples_per_m2)
                    added = len(intersecting_pairs(moved, f)) - pairs_before
                    rows.setdefault((setting, "own" if i == 0 else "other", lam), []).append((fig.area_inside_fraction,
                                                                edge_change_p99(v, moved, f), added))
                log.info("%s %s %s: %d vertices, %.1f%% inpainted", run, name, setting, len(v),
                         100 * (1 - binding.matched.mean()))
    print(f"{len(args.runs)} runs x layers x {1 + args.shapes} shapes; inside: % of the surface inside the target "
          f"body; edge: p99 |l'/l - 1| %; new pairs: self-intersecting triangle pairs added")
    print(f"{'setting':12s}{'shape':>7s}{'lambda':>8s}{'inside med':>12s}{'inside max':>12s}{'edge med':>10s}"
          f"{'edge max':>10s}"
          f"{'pairs med':>11s}{'pairs max':>11s}")
    for (setting, shape, lam), r in sorted(rows.items()):
        a = np.asarray(r, np.float64)
        print(f"{setting:12s}{shape:>7s}{lam:8.1f}{100 * np.median(a[:, 0]):12.3f}{100 * a[:, 0].max():12.3f}"
              f"{100 * np.median(a[:, 1]):10.2f}{100 * a[:, 1].max():10.2f}{np.median(a[:, 2]):11.0f}"
              f"{a[:, 2].max():11.0f}")


if __name__ == "__main__":
    main()
