"""``bag-eval``: score predictions against a test split (the paper's Tables 1 and 2).

    bag-eval shards='out/demo/test-{000000..000001}.tar' predictions=preds/ours out_dir=out/eval
    bag-eval shards=... 'predictions={w_body: preds/a, wo_body: preds/b}' lpips=alex

Writes ``out_dir/metrics.csv`` (one row per method and sample), ``out_dir/table.md`` and
``out_dir/plots/hist_*.png``. See :mod:`bagdata.metrics.evaluator` for the predictions layout.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from bagdata.cli.app import hydra_app
from bagdata.metrics.report import markdown_tables, summarize, write_csv, write_histograms

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class EvalOutputs:
    """What a run wrote: the CSV, the Markdown tables and the histogram PNGs."""

    csv: Path
    table: Path
    plots: tuple[Path, ...]


def run(cfg: DictConfig) -> EvalOutputs:
    out_dir = Path(cfg.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if cfg.get("num_threads") is not None:
        if int(cfg.num_threads) < 1:
            raise ValueError(f"num_threads must be >= 1 or null, got {cfg.num_threads}")
        torch.set_num_threads(int(cfg.num_threads))
    evaluator = instantiate(cfg.evaluator)
    predictions = cfg.predictions
    if isinstance(predictions, DictConfig):
        predictions = OmegaConf.to_container(predictions)
    shards = cfg.shards if isinstance(cfg.shards, (str, type(None))) else list(cfg.shards)
    max_samples = None if cfg.max_samples is None else int(cfg.max_samples)
    records = evaluator.run(shards, predictions, max_samples=max_samples)
    csv_path = write_csv(records, out_dir / "metrics.csv", evaluator.image.lpips_label)
    table = markdown_tables(summarize(records), evaluator.image.lpips_status, evaluator.shape.num_points)
    table_path = out_dir / "table.md"
    table_path.write_text(table)
    plots = write_histograms(records, out_dir / "plots", bins=int(cfg.histogram_bins))
    logger.info("wrote %s, %s and %d plots\n%s", csv_path, table_path, len(plots), table)
    return EvalOutputs(csv=csv_path, table=table_path, plots=tuple(plots))


@hydra_app("eval")
def main(cfg: DictConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
