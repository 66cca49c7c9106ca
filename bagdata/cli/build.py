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

from omegaconf import DictConfig

from bagdata.build.job import run
from bagdata.cli.app import hydra_app

logger = logging.getLogger(__name__)


@hydra_app("build")
def main(cfg: DictConfig) -> None:
    summary = run(cfg)
    if summary.shard_errors:
        raise SystemExit(f"{len(summary.shard_errors)} shards could not be written; see {summary.manifest}")


if __name__ == "__main__":
    main()
