"""The oracle table of bag-dress: shape scores and surface inside the body by asset category.

    bag-dress views=oracle shards=out/build split=test out_dir=out/dress_oracle
    bag-eval shards=out/build predictions=out/dress_oracle/predictions out_dir=out/eval_oracle
    python scripts/dress_oracle_table.py --dress out/dress_oracle --eval out/eval_oracle

Reads ``batch.json`` of the bag-dress batch run (categories of each sample, surface figures before
and after the penetration solve, seconds) and ``metrics.csv`` of bag-eval (CD, NC, P2S in cm, as
bag-eval computes them), and prints one row per asset category (every sample holding an asset of
it: an outfit counts under each of its categories), one for single assets, one for outfits and one
for all samples: median (and mean) CD, median NC / P2S, the share of the surface inside the body
before / after the solve (median %), the deepest inside point after (mm), and seconds per sample.
"""

from __future__ import annotations

import argparse
import csv
import json
from collections import defaultdict
from pathlib import Path

import numpy as np


def table(dress: Path, evaluation: Path, method: str | None = None) -> str:
    batch = json.loads((dress / "batch.json").read_text())
    with (evaluation / "metrics.csv").open(newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["method"] != "ground truth" and (method is None or r["method"] == method)]
    scores = {r["key"]: r for r in rows}
    groups = defaultdict(list)
    for s in batch["samples"]:
        if s["key"] not in scores:
            continue
        cats = sorted(set(s["categories"]))
        for c in cats:
            groups[c].append(s)
        groups["single asset" if len(s["categories"]) == 1 else "outfit (2-3 assets)"].append(s)
        groups["all"].append(s)
    lines = ["| category | n | CD (cm) | CD mean | NC (%) | P2S (cm) | surface inside before (%) | after (%) | deepest after (mm) "
             "| s / sample |", "|---|---|---|---|---|---|---|---|---|---|"]

    def med(values):
        return float(np.median(values)) if values else float("nan")

    order = {"single asset": 1, "outfit (2-3 assets)": 2, "all": 3}
    for name in sorted(groups, key=lambda g: (order.get(g, 0), g)):
        ss = groups[name]
        sc = [scores[s["key"]] for s in ss]
        lines.append("| {} | {} | {:.3f} | {:.3f} | {:.2f} | {:.3f} | {:.3f} | {:.3f} | {:.2f} | {:.1f} |".format(
            name, len(ss), med([float(r["cd_cm"]) for r in sc]), float(np.mean([float(r["cd_cm"]) for r in sc])),
            med([float(r["nc_pct"]) for r in sc]),
            med([float(r["p2s_cm"]) for r in sc]),
            100 * med([s["surface_before"]["area_inside_fraction"] for s in ss]),
            100 * med([s["surface_after"]["area_inside_fraction"] for s in ss]),
            1000 * max(s["surface_after"]["max_depth"] for s in ss), med([s["seconds"] for s in ss])))
    failed = batch.get("failures", [])
    lines.append("")
    lines.append(f"{len(groups['all'])} samples scored, {len(failed)} failed"
                 + (": " + ", ".join(f["key"] for f in failed) if failed else ""))
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dress", type=Path, default=Path("out/dress_oracle"), help="bag-dress batch out_dir")
    ap.add_argument("--eval", type=Path, default=Path("out/eval_oracle"), help="bag-eval out_dir")
    ap.add_argument("--method", default=None, help="the method name in metrics.csv (default: every row but ground truth)")
    args = ap.parse_args()
    print(table(args.dress, args.eval, args.method))


if __name__ == "__main__":
    main()
