"""``bag-build``: the dataset job (bodies x assets -> paired 2x2 RGB / XYZ tiles -> webdataset shards).

    bag-build                                               # embedded demo: anny + built-in garments
    bag-build out_dir=/data/bag num_samples=70000 render.resolution=320 num_workers=16
    bag-build assets=makehuman assets.dir=../shared/assets/makehuman
    bag-build job.index=$SLURM_ARRAY_TASK_ID job.count=$SLURM_ARRAY_TASK_COUNT   # array job
    bag-build distributor=ray ray.address=auto                                    # Ray cluster

Rerunning the same command resumes (existing shards are skipped). See ``conf/build.yaml``.
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
from omegaconf import DictConfig

from bagdata.build.job import run

logger = logging.getLogger(__name__)
CONF_DIR = str(Path(__file__).resolve().parents[2] / "conf")


@hydra.main(config_path=CONF_DIR, config_name="build", version_base=None)
def main(cfg: DictConfig) -> None:
    summary = run(cfg)
    if summary.shard_errors:
        raise SystemExit(f"{len(summary.shard_errors)} shards could not be written; see {summary.manifest}")


if __name__ == "__main__":
    main()
