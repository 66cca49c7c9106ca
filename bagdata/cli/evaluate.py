"""``bag-eval``: score predictions against a test split (the paper's Tables 1 and 2).

    bag-eval shards=out/build predictions=preds/ours out_dir=out/eval
    bag-eval shards=... 'predictions={w_body: preds/a, wo_body: preds/b}' lpips=alex

Writes ``out_dir/metrics.csv`` (one row per method and sample), ``out_dir/table.md`` and
``out_dir/plots/hist_*.png``. See :mod:`bagdata.metrics.evaluator` for the predictions layout.
"""

from __future__ import annotations

import csv
import logging
import math
from dataclasses import asdict, dataclass
from pathlib import Path

from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from bagdata import checks
from bagdata.cli.app import hydra_app, torch_threads
from bagdata.metrics.report import markdown_tables, summarize, write_csv, write_histograms

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class EvalOutputs:
    """What a run wrote: the CSV, the Markdown tables and the histogram PNGs."""

    csv: Path
    table: Path
    plots: tuple[Path, ...]
    unscorable: Path | None = None  # unscorable.csv: prediction files left unscored, with the reason


def run(cfg: DictConfig) -> EvalOutputs:
    out_dir = Path(cfg.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    threads = checks.as_int(cfg.get("num_threads"), "num_threads", lo=1, none_ok=True)
    max_samples = checks.as_int(cfg.max_samples, "max_samples", lo=1, none_ok=True)
    bins = checks.as_int(cfg.histogram_bins, "histogram_bins", lo=1)
    checks.as_int(cfg.evaluator.shape.num_points, "evaluator.shape.num_points", lo=1)
    if threads is not None:  # for this run only: the caller's thread count is restored afterwards
        with torch_threads(threads):
            return run(OmegaConf.merge(cfg, {"num_threads": None}))
    evaluator = instantiate(cfg.evaluator)
    predictions = cfg.predictions
    if isinstance(predictions, DictConfig):
        predictions = OmegaConf.to_container(predictions)
    shards = cfg.shards if isinstance(cfg.shards, (str, type(None))) else list(cfg.shards)
    result = evaluator.evaluate(shards, predictions, max_samples=max_samples)
    records = result.records
    csv_path = write_csv(records, out_dir / "metrics.csv", evaluator.image.lpips_label)
    table = markdown_tables(summarize(records), evaluator.image.lpips_status, evaluator.shape.num_points)
    unscorable_path = None
    if result.unscorable:
        unscorable_path = write_unscorable(result.unscorable, out_dir / "unscorable.csv")
        table += "\n## Not scored\n\n| method | file | reason |\n|---|---|---|\n" + "".join(
            f"| {u.method} | {Path(u.path).name} | {u.reason.replace('|', '/')} |\n" for u in result.unscorable)
    table_path = out_dir / "table.md"
    table_path.write_text(table)
    plots = write_histograms(records, out_dir / "plots", bins=bins)
    logger.info("wrote %s, %s and %d plots\n%s", csv_path, table_path, len(plots), table)
    check_something_scored(records, result.unscorable, unscorable_path, predictions)
    return EvalOutputs(csv=csv_path, table=table_path, plots=tuple(plots), unscorable=unscorable_path)


def check_something_scored(records, unscorable, unscorable_path: Path | None, predictions) -> None:
    """A ValueError when no method's record holds a score (every prediction missing, empty or
    unreadable): how many files were unscorable and where they are listed. The ground-truth
    reference rows do not count."""
    from bagdata.metrics.evaluator import GROUND_TRUTH

    methods = [r for r in records if r.method != GROUND_TRUTH]
    if any(not math.isnan(v) for r in methods for v in asdict(r).values() if isinstance(v, float)):
        return
    samples = len({r.key for r in methods})
    if unscorable:
        raise ValueError(f"no prediction could be scored: {len(unscorable)} prediction files of {samples} samples "
                         f"were unscorable (listed with the reason in {unscorable_path})")
    raise ValueError(f"no prediction could be scored: predictions={predictions} holds no prediction for any of the "
                     f"{samples} test samples (<key>.png, <key>.front.png or <key>.ply / .obj / .glb / .off / .stl)")


def write_unscorable(items, path: Path) -> Path:
    """``method,key,file,reason`` rows of the prediction files left unscored."""
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["method", "key", "file", "reason"])
        writer.writerows([u.method, u.key, u.path, u.reason] for u in items)
    return path


@hydra_app("eval")
def main(cfg: DictConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
