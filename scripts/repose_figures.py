"""Re-posing quality of bag-dress outputs: each dressed layer re-posed to arm poses lambda in {0, 0.5, 1}
on its own body shape and on ``--shapes`` other sampled shapes (bagtrain.dress.repose_quality), with
the weight transfer of conf/dress.yaml's ``rigging.retargeter`` ("configured"), the same with
``--before`` overrides ("before"), with ``--correctives`` the configured transfer followed by
``rigging.correctives``' cloth solve ("correctives"), and with ``--closest`` every vertex taking its
closest body point's weights (no match test, nothing inpainted, no seams):

    python scripts/repose_figures.py --runs out/dress out/dress_2 [--shapes 2 --seed 0]
    python scripts/repose_figures.py --runs out/dress_suit --picture docs/images/dress_suit_reposed.png --picture-only
    python scripts/repose_figures.py --batch out/dress_tpose --correctives --before rigging.retargeter.refine_iterations=2 \\
        rigging.retargeter.seam=null

``--runs``: bag-dress out_dirs (dressed.glb and report.json); ``--batch``: bag-dress batch out_dirs
(``shards=... split=test``: predictions/<key>.ply, each sample's body from its shard). Prints, per
setting, shape (the layer's own, or the others) and target lambda, over all layers and over those
dressing a top: the share of the surface inside the target body (median, worst over layers x shapes),
the share the re-pose added to the layer's own as dressed, the p99 relative edge-length change and the
self-intersecting triangle pairs the re-pose added (``--json``: every figure).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
from pathlib import Path

import numpy as np
import torch
from hydra.utils import instantiate
from tqdm import tqdm

from bagdata.cli.app import compose_config
from bagdata.io import atomic_path
from bagtrain.dress.repose_quality import (
    layers_of_batch,
    layers_of_run,
    repose_figures,
    stretch_picture,
    target_bodies,
)

LAMBDAS = (0.0, 0.5, 1.0)
log = logging.getLogger("repose_figures")


def table(figures, title: str) -> list[str]:
    """Markdown rows: setting, shape, lambda, inside and inside added med / max (%), p99 edge change med / max
    (%), pairs added med / max."""
    groups: dict[tuple[str, str, float], list] = {}
    for setting, f in figures:
        groups.setdefault((setting, "own" if f.shape == 0 else "other", f.arm_lambda), []).append(f)
    lines = [f"{title} ({len({f.layer for _, f in figures})} layers)",
             ("| weights | shape | lambda | inside med / max (%) | inside added med / max (%) | "
              "p99 edge change med / max (%) | added pairs med / max |"),
             "|---|---|---|---|---|---|---|"]
    for (setting, shape, lam), fs in sorted(groups.items()):
        a = np.array([(f.inside, f.edge_p99, f.added_pairs, f.inside - f.inside_input) for f in fs], np.float64)
        lines.append(f"| {setting} | {shape} | {lam:g} | {100 * np.median(a[:, 0]):.3f} / {100 * a[:, 0].max():.3f} | "
                     f"{100 * np.median(a[:, 3]):.3f} / {100 * a[:, 3].max():.3f} | "
                     f"{100 * np.median(a[:, 1]):.1f} / {100 * a[:, 1].max():.1f} | "
                     f"{np.median(a[:, 2]):.0f} / {a[:, 2].max():.0f} |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=Path, nargs="*", default=[], help="bag-dress out_dirs")
    ap.add_argument("--batch", type=Path, nargs="*", default=[], help="bag-dress batch out_dirs")
    ap.add_argument("--before", nargs="*", default=None, help="dress config overrides of the 'before' setting")
    ap.add_argument("--closest", action="store_true", help="also the closest-point transfer")
    ap.add_argument("--correctives", action="store_true",
                    help="also the configured transfer with rigging.correctives (skinning, then the cloth solve)")
    ap.add_argument("--shapes", type=int, default=2, help="other body shapes to re-pose onto")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--samples-per-m2", type=float, default=20000.0)
    ap.add_argument("--json", type=Path, default=None, help="also every figure, one object per layer and target")
    ap.add_argument("--picture", type=Path, default=None,
                    help="also a PNG of the first run re-posed to lambda 1, linear skinning above pose correctives, "
                         "coloured by edge change (red at 30 %%); only the picture with --picture-only")
    ap.add_argument("--picture-only", action="store_true", help="draw --picture and stop")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if not args.runs and not args.batch:
        ap.error("give --runs and/or --batch")
    if args.picture is not None and not args.runs:
        ap.error("--picture draws the first of --runs")
    cfg = compose_config("dress")
    body_model = instantiate(cfg.body.model)
    if args.picture is not None:
        riggers = {"linear skinning": instantiate(cfg.rigging, correctives=None),
                   "pose correctives": instantiate(cfg.rigging)}
        with atomic_path(args.picture) as tmp:
            stretch_picture(body_model, layers_of_run(args.runs[0]), riggers).save(tmp, format="PNG")
        log.info("wrote %s", args.picture)
        if args.picture_only:
            return
    shapes = instantiate(cfg.body.shape_sampler)(body_model, args.shapes, torch.Generator().manual_seed(args.seed))
    shapes = [tuple(float(x) for x in s) for s in shapes]
    settings = {"configured": cfg.rigging.retargeter}
    if args.correctives and cfg.rigging.get("correctives") is None:
        ap.error("--correctives: conf/dress.yaml has no rigging.correctives")
    correctives = instantiate(cfg.rigging.correctives) if args.correctives else None
    if args.before is not None:
        settings["before"] = compose_config("dress", list(args.before)).rigging.retargeter
    if args.closest:
        settings["closest"] = compose_config("dress", ["rigging.retargeter.match_distance=10.0",
                                                       "rigging.retargeter.match_angle_deg=180.0",
                                                       "rigging.retargeter.seam=null"]).rigging.retargeter
    layers = [la for run in args.runs for la in layers_of_run(run)]
    layers += [la for b in args.batch for la in layers_of_batch(b)]
    figures = []
    for layer in tqdm(layers, desc="repose", unit="layer"):
        targets = target_bodies(body_model, layer, shapes, LAMBDAS)
        runs = [(setting, node, None) for setting, node in settings.items()]
        if correctives is not None:
            runs.append(("correctives", cfg.rigging.retargeter, correctives))
        for setting, node, solve in runs:
            figs, inpainted = repose_figures(instantiate(node)(body_model=body_model), layer, targets, cfg.category,
                                             args.samples_per_m2, correctives=solve)
            figures += [(setting, f) for f in figs]
            log.info("%s %s: %d vertices, %.1f%% inpainted, lambda=1 own shape: p99 edge %.1f%%, inside %.3f%%",
                     layer.name, setting, len(layer.vertices), 100 * inpainted,
                     *[100 * x for f in figs if f.shape == 0 and f.arm_lambda == 1.0 for x in (f.edge_p99, f.inside)])
    if args.json is not None:
        rows = [{"setting": s, **dataclasses.asdict(f)} for s, f in figures]
        with atomic_path(args.json) as tmp:
            Path(tmp).write_text(json.dumps(rows, indent=1))
    inputs = sorted({la.body.arm_lambda for la in layers})
    print(f"{len(layers)} layers x {1 + args.shapes} shapes; input lambda {inputs[0]:.2f}..{inputs[-1]:.2f}; inside: % "
          f"of the surface inside the target body; edge: p99 |l'/l - 1| %; pairs: self-intersecting pairs added")
    print("\n".join(table(figures, "all layers")))
    tops = [(s, f) for s, f in figures if "top" in f.categories]
    if tops:
        print("\n".join(table(tops, "layers dressing a top")))


if __name__ == "__main__":
    main()
