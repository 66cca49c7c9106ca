"""``bag-fit-photo``: route (a) - a photo and the SMPL-X fit of an external estimator -> ``input.png``,
``mask.png`` and ``body.json`` for ``bag-dress`` (:mod:`bagtrain.dress.photo_route`, conf/fit_photo.yaml)."""

from __future__ import annotations

from omegaconf import DictConfig

from bagdata.cli.app import hydra_app
from bagtrain.dress.photo_route import fit_photo


@hydra_app("fit_photo")
def main(cfg: DictConfig) -> None:
    fit_photo(cfg)


if __name__ == "__main__":
    main()
