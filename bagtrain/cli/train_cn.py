"""``bag-train-cn``: train the XYZ ControlNet on the frozen multiview UNet (Hydra ``conf/train_cn.yaml``)."""

from __future__ import annotations

import logging

from hydra.utils import instantiate
from omegaconf import DictConfig

from bagdata.cli.app import hydra_app
from bagtrain.cli import train_mv
from bagtrain.models.loading import RandomModelSpec, SavedMultiviewSpec
from bagtrain.tasks.controlnet import ControlNetTask
from bagtrain.training.loop import TrainResult

log = logging.getLogger(__name__)


def load_multiview(cfg: DictConfig, scalings):
    """The frozen multiview model: ``mv_model=PATH``, or a fresh random one when ``model`` is random (tests)."""
    if cfg.mv_model:
        return SavedMultiviewSpec(cfg.mv_model).load(scalings)
    spec = instantiate(cfg.model)
    if not isinstance(spec, RandomModelSpec):
        raise ValueError("mv_model is not set: pass mv_model=PATH (the final/ folder of bag-train-mv); only a "
                         "random model (model=tiny) may start without one")
    log.warning("mv_model not set: training the ControlNet on a fresh random multiview model (tests only)")
    return spec.load(scalings)


def build_task(cfg: DictConfig, components=None) -> ControlNetTask:
    if cfg.train.get("train_ramp", False):
        raise ValueError("train.train_ramp=true: the ControlNet trainer keeps the multiview model (ramp included) "
                         "frozen; train the ramp with bag-train-mv")
    scalings = instantiate(cfg.scalings)
    data = instantiate(cfg.data)
    if data.resolution is None or data.cond_resolution is None:
        raise ValueError("data.resolution and data.cond_resolution must be set (pixels per view / condition image)")
    if not data.require_xyz:
        raise ValueError("data.require_xyz=false: the ControlNet is conditioned on the XYZ tiles, so it trains on "
                         "wearable shards only (object shards have none)")
    components = components if components is not None else load_multiview(cfg, scalings)
    train_mv.check_resolutions(data, components.vae)
    return ControlNetTask(components, scalings, instantiate(cfg.validation), 2 * data.resolution,
                          data.cond_resolution, instantiate(cfg.controlnet))


def run(cfg: DictConfig, task=None) -> TrainResult:
    """Train from a composed config (the multiview trainer's loop and data)."""
    return train_mv.run(cfg, task if task is not None else build_task(cfg))


@hydra_app("train_cn")
def main(cfg: DictConfig) -> None:
    result = run(cfg)
    log.info("done: %d steps, final pipeline in %s", max(result.losses, default=0), result.final_dir)


if __name__ == "__main__":
    main()
