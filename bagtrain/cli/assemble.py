"""``bag-assemble``: garment images placed on a body's front render -> ``input.png``, ``mask.png`` and
``body.json`` for ``bag-dress`` (the paper's input case (d); :mod:`bagtrain.dress.assemble`, conf/assemble.yaml)."""

from __future__ import annotations

from omegaconf import DictConfig

from bagdata.cli.app import hydra_app
from bagtrain.dress.assemble import assemble


@hydra_app("assemble")
def main(cfg: DictConfig) -> None:
    assemble(cfg)


if __name__ == "__main__":
    main()
