"""``bag-sketch``: route (b) - a sketch over bag-assemble's body render -> SDXL + T2I-Adapter -> ``input.png``,
``mask.png`` and ``body.json`` for ``bag-dress`` (:mod:`bagtrain.dress.sketch_route`, conf/sketch.yaml)."""

from __future__ import annotations

from omegaconf import DictConfig

from bagdata.cli.app import hydra_app
from bagtrain.dress.sketch_route import sketch_to_input


@hydra_app("sketch")
def main(cfg: DictConfig) -> None:
    sketch_to_input(cfg)


if __name__ == "__main__":
    main()
