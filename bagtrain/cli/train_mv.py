"""``bag-train-mv``: fine-tune the multiview UNet (Hydra ``conf/train_mv.yaml``; also ``accelerate launch -m``)."""

from __future__ import annotations

import logging

from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from bagdata.cli.app import hydra_app
from bagtrain.models.vae_latents import check_image_size
from bagtrain.tasks.multiview import MultiviewTask
from bagtrain.training.checkpoints import ResumeRules
from bagtrain.training.loop import TrainResult, train

log = logging.getLogger(__name__)


def build_task(cfg: DictConfig, components=None) -> MultiviewTask:
    """The task of a composed config (loads the model unless ``components`` are given)."""
    scalings = instantiate(cfg.scalings)
    data = instantiate(cfg.data)
    if data.resolution is None or data.cond_resolution is None:
        raise ValueError("data.resolution and data.cond_resolution must be set (pixels per view / condition image)")
    components = components if components is not None else instantiate(cfg.model).load(scalings)
    check_resolutions(data, components.vae)
    return MultiviewTask(components, scalings, instantiate(cfg.validation), 2 * data.resolution, data.cond_resolution,
                         train_ramp=bool(cfg.train.get("train_ramp", False)))


def check_resolutions(data, vae) -> None:
    """``data.resolution`` and ``data.cond_resolution`` (set) both multiples of the VAE's downsampling, so
    the saved ``frame_size`` / ``cond_size`` are the sizes the model makes (ValueError naming the key)."""
    if data.resolution is None or data.cond_resolution is None:
        raise ValueError("data.resolution and data.cond_resolution must be set (pixels per view / condition image)")
    check_image_size("data.resolution", data.resolution, vae)
    check_image_size("data.cond_resolution", data.cond_resolution, vae)


def run(cfg: DictConfig, task=None) -> TrainResult:
    """Train from a composed config; returns the :class:`TrainResult`."""
    task = task if task is not None else build_task(cfg)
    data, settings = instantiate(cfg.data), instantiate(cfg.train)
    return train(task, lambda seed, skip: data.train_batches(settings.batch_size, seed, skip), settings, cfg.out_dir,
                 seed=cfg.seed, resume=cfg.resume, val_batch=data.val_batch(),
                 hparams=_flat(OmegaConf.to_container(cfg.train, resolve=True)),
                 rules=ResumeRules.from_config(OmegaConf.to_container(cfg, resolve=True)))


def _flat(d: dict) -> dict:
    return {k: v for k, v in d.items() if not k.startswith("_")}


@hydra_app("train_mv")
def main(cfg: DictConfig) -> None:
    result = run(cfg)
    log.info("done: %d steps, final model in %s", max(result.losses, default=0), result.final_dir)


if __name__ == "__main__":
    main()
