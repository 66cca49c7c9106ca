"""``bag-build``: the dataset job (bodies x assets -> paired 2x2 RGB / XYZ tiles -> webdataset shards).

    bag-build                                               # embedded demo: anny + built-in garments
    bag-build out_dir=/data/bag num_samples=70000 render.resolution=320 num_workers=16
    bag-build assets=makehuman assets.dir=../shared/assets/makehuman
    bag-build job.index=$SLURM_ARRAY_TASK_ID job.count=$SLURM_ARRAY_TASK_COUNT   # array job
    bag-build distributor=ray ray.address=auto                                    # Ray cluster
    bag-build task=objects meshes=folder meshes.root=/data/meshes                 # first-stage object shards

Rerunning the same command resumes: shards that verify against ``build.json`` (the config's digest and
their sample count) are kept, the rest rebuilt; another config in the same ``out_dir`` is refused unless
``overwrite=true``. See ``conf/build.yaml`` and ``conf/task/``.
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
