"""Pretraining the frozen components of a multiview model built from scratch: the VAE and the CLIP image encoder.

A real run loads Stable Diffusion's VAE and CLIP trained; a model built from scratch (``conf/model/tiny.yaml``,
a new resolution, a CPU-scale reproduction of the paper's tables) has to train them before the UNet, or the
diffusion has nothing to learn from:

* a random, frozen VAE decodes nothing, and a VAE from scratch keeps (or, under a KL term, grows) a posterior
  as wide as its latents' spread, so the training targets (posterior samples) are mostly unpredictable noise.
  :func:`train_vae` starts from a narrow constant posterior (:func:`bagtrain.models.vae_latents.set_posterior_std`)
  and trains reconstruction only (a KL weight is optional); :func:`calibrate_latents` then sets the
  scaling factor to unit-variance scaled latents and rescales the latent space exactly to Stable Diffusion's raw
  statistics (Zero123++ feeds the reference latent unscaled, so its signal must be that large);
* a random CLIP embeds every (mostly white) condition image alike, so the global condition carries nothing.
  :func:`train_image_encoder` trains it contrastively (InfoNCE both ways): a sample's condition image against
  one of its other views, the other samples of the batch as negatives.

:func:`pretrain_multiview_folder` does both on shards and saves a :class:`~bagtrain.pipelines.multiview.
MultiviewPipeline` folder that ``bag-train-mv`` starts from (``model._target_=bagtrain.models.loading.
SavedMultiviewSpec +model.path=FOLDER``). ``scripts/toy_table2.py`` and ``scripts/paper_protocol.py`` use it.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import torch

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ShardReading:
    """How the pretraining reads shards: ``resolution`` pixels per view (the condition too), a shuffle
    buffer of ``shuffle`` samples (epoch ``e`` shuffled with ``seed + e``); object shards (no XYZ) allowed."""

    resolution: int
    shuffle: int = 200
    seed: int = 0

    def options(self, batch_size: int, epoch: int = 0, partial: bool = False):
        from bagdata.shards.loader import ReaderOptions

        return ReaderOptions(batch_size=batch_size, resolution=self.resolution, cond_resolution=self.resolution,
                             shuffle=self.shuffle, seed=self.seed + epoch, split_by_node=False, partial=partial,
                             require_xyz=False)


@dataclass(frozen=True)
class VAEPretraining:
    """steps / batch_size / lr: AdamW; kl: weight of the KL term (0: none; > 0 widens the posterior);
    latent_noise: Gaussian noise added to the sampled latents in training, times their std (a decoder
    robust to a diffusion sample's small errors); posterior_std: the initial constant posterior std;
    latent_std: the raw latent std after :func:`calibrate_latents` (Stable Diffusion's: 1 / 0.18215)."""

    steps: int = 450
    batch_size: int = 8
    lr: float = 1e-3
    kl: float = 0.0
    latent_noise: float = 0.05
    posterior_std: float = 0.02
    latent_std: float = 1 / 0.18215


@dataclass(frozen=True)
class EncoderPretraining:
    """steps / batch_size / lr: AdamW; temperature: of the InfoNCE logits."""

    steps: int = 400
    batch_size: int = 32
    lr: float = 1e-3
    temperature: float = 0.1


def optimize(module: torch.nn.Module, loss_fn: Callable, shards: Sequence[str], steps: int, lr: float,
             batch_size: int, reading: ShardReading, what: str) -> list[float]:
    """``steps`` AdamW steps of ``module`` on ``loss_fn(batch) -> scalar`` over shuffled epochs of ``shards``;
    leaves the module frozen in eval mode. Returns the loss of every step."""
    from tqdm import tqdm

    from bagdata.shards.loader import make_loader

    if steps < 1 or batch_size < 1 or not lr > 0:
        raise ValueError(f"{what}: steps and batch_size must be >= 1 and lr > 0, got {steps}, {batch_size}, {lr}")
    module.train().requires_grad_(True)
    opt = torch.optim.AdamW(module.parameters(), lr=lr, weight_decay=0.0)
    losses, epoch = [], 0
    with tqdm(total=steps, desc=what, unit="step", leave=False) as bar:
        while len(losses) < steps:
            n0 = len(losses)
            for batch in make_loader(list(shards), reading.options(batch_size, epoch)):
                loss = loss_fn(batch)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                losses.append(float(loss.detach()))
                bar.update(1)
                if len(losses) >= steps:
                    break
            epoch += 1
            if len(losses) == n0:
                raise ValueError(f"{what}: the shards hold no full batch of {batch_size} samples: {list(shards)[:3]}")
    module.eval().requires_grad_(False)
    log.info("%s: %d steps, loss %.5f -> %.5f", what, steps, losses[0], losses[-1])
    return losses


def train_vae(vae, shards: Sequence[str], scalings, settings: VAEPretraining, reading: ShardReading,
              generator: torch.Generator) -> list[float]:
    """Train ``vae`` (a diffusers ``AutoencoderKL``) on the shards' target frames (scaled by
    ``scalings.image_scale``, as the trainer encodes them) and conditions: reconstruction MSE of a posterior
    sample plus ``settings.kl`` times the KL term. Returns the step losses."""
    import torch.nn.functional as F

    from bagtrain.models.vae_latents import set_posterior_std

    set_posterior_std(vae, settings.posterior_std)

    def loss_fn(batch):
        loss = 0.0
        for x in (batch.rgb * scalings.image_scale, batch.cond):
            post = vae.encode(x).latent_dist
            z = post.sample(generator=generator)
            z = z + settings.latent_noise * z.detach().std() * torch.randn(z.shape, generator=generator)
            loss = loss + F.mse_loss(vae.decode(z).sample, x) + settings.kl * post.kl().mean()
        return loss

    return optimize(vae, loss_fn, shards, settings.steps, settings.lr, settings.batch_size, reading, "vae")


def contrastive_loss(a: torch.Tensor, b: torch.Tensor, temperature: float) -> torch.Tensor:
    """Symmetric InfoNCE of paired embeddings ``a, b: (B, D)`` (row i of a matches row i of b)."""
    import torch.nn.functional as F

    logits = F.normalize(a, dim=-1) @ F.normalize(b, dim=-1).T / temperature
    labels = torch.arange(len(a))
    return 0.5 * (F.cross_entropy(logits, labels) + F.cross_entropy(logits.T, labels))


def train_image_encoder(encoder, feature_extractor, shards: Sequence[str], settings: EncoderPretraining,
                        reading: ShardReading, generator: torch.Generator) -> list[float]:
    """Train a CLIP vision encoder (``image_embeds``) contrastively: each condition image against one of its
    sample's other views (left, back or right, drawn per sample), the batch's other samples as negatives."""
    from bagdata.conventions import untile
    from bagtrain.conditioning import clip_pixels, processor_geometry

    size, mean, std = processor_geometry(feature_extractor)

    def loss_fn(batch):
        views = untile(batch.rgb.permute(0, 2, 3, 1))  # (B, 4, H, W, 3), the conventions' view order
        pick = torch.randint(1, 4, (len(views),), generator=generator)
        other = views[torch.arange(len(views)), pick].permute(0, 3, 1, 2)
        a = encoder(clip_pixels(batch.cond, size, mean, std)).image_embeds
        b = encoder(clip_pixels(other, size, mean, std)).image_embeds
        return contrastive_loss(a, b, settings.temperature)

    return optimize(encoder, loss_fn, shards, settings.steps, settings.lr, settings.batch_size, reading,
                    "image encoder (InfoNCE)")


def calibrate_latents(vae, shards: Sequence[str], scalings, reading: ShardReading, latent_std: float,
                      num_samples: int = 64) -> tuple[float, float]:
    """Set ``vae.config.scaling_factor`` so that scaled latents of the shards' frames have unit std, then
    rescale the latent space exactly (:func:`~bagtrain.models.vae_latents.rescale_latent_space`) so that the
    raw latents' std is ``latent_std`` (the same scaled latents, the same decoded images).

    Returns ``(scaling_factor, posterior std / means' spread)``; raises ValueError when the posterior is
    wider than half its means' spread (the targets would be mostly noise)."""
    from bagdata.shards.loader import make_loader
    from bagtrain.conditioning import target_noise_ratio
    from bagtrain.models.vae_latents import rescale_latent_space

    options = dataclasses.replace(reading.options(num_samples, partial=True), shuffle=0)  # the first samples
    batch = next(iter(make_loader(list(shards), options)))
    with torch.no_grad():
        z = vae.encode(batch.rgb * scalings.image_scale).latent_dist.mode()
    ratio = target_noise_ratio(vae, batch.rgb, scalings)
    if ratio > 0.5:
        raise ValueError(f"the VAE's posterior std is {ratio:.2f} x its means' spread: the diffusion targets would "
                         "be mostly noise (lower the KL weight, or the initial posterior std)")
    std = float(z.std())
    vae.register_to_config(scaling_factor=1.0 / std)
    rescale_latent_space(vae, latent_std / std)
    return float(vae.config.scaling_factor), float(ratio)


def pretrain_multiview_folder(components, scalings, shards: Sequence[str], folder: str | Path,
                              vae: VAEPretraining, encoder: EncoderPretraining, reading: ShardReading,
                              scheduler: str = "euler_ancestral") -> Path:
    """Train ``components``' VAE and image encoder (:class:`~bagtrain.models.loading.MultiviewComponents`,
    from ``instantiate(cfg.model).load(scalings)``) on ``shards``, calibrate the latents and save the
    components as a :class:`~bagtrain.pipelines.multiview.MultiviewPipeline` folder (the UNet as built)."""
    from bagtrain.pipelines.multiview import MultiviewPipeline, make_scheduler

    t0 = time.perf_counter()
    gen = torch.Generator().manual_seed(reading.seed)
    train_vae(components.vae, shards, scalings, vae, reading, gen)
    gen = torch.Generator().manual_seed(reading.seed + 1)
    train_image_encoder(components.image_encoder, components.feature_extractor, shards, encoder,
                        ShardReading(reading.resolution, reading.shuffle, reading.seed + 100), gen)
    factor, ratio = calibrate_latents(components.vae, shards, scalings, reading, vae.latent_std)
    pipe = MultiviewPipeline(vae=components.vae, unet=components.unet, image_encoder=components.image_encoder,
                             feature_extractor=components.feature_extractor,
                             global_condition=components.global_condition,
                             scheduler=make_scheduler(scheduler, scalings), image_scale=scalings.image_scale,
                             latent_shift=scalings.latent_shift, latent_scale=scalings.latent_scale,
                             frame_size=2 * reading.resolution, cond_size=reading.resolution)
    pipe.save_pretrained(folder)
    log.info("pretrained components (VAE %d + image encoder %d steps in %.0f s; scaling factor %.5f, posterior "
             "std / means' spread %.3f) -> %s", vae.steps, encoder.steps, time.perf_counter() - t0, factor, ratio,
             folder)
    return Path(folder)


def tiny_model_overrides(vae_channels: Sequence[int], unet_channels: Sequence[int], unet_layers: int,
                         resolution: int) -> list[str]:
    """Hydra overrides of ``model=tiny`` (conf/model/tiny.yaml) for a model built from scratch with these widths:
    the VAE's and the UNet's ``block_out_channels`` (one down and one up block per entry), the UNet's
    ``layers_per_block``, and the sample sizes of ``resolution``-pixel views in the 2x2 frame."""
    if not vae_channels or not unet_channels:
        raise ValueError(f"vae_channels and unet_channels must not be empty, got {vae_channels}, {unet_channels}")
    vae, unet = ",".join(map(str, vae_channels)), ",".join(map(str, unet_channels))
    n, m = len(vae_channels), len(unet_channels)
    return ["model=tiny", f"model.vae.block_out_channels=[{vae}]",
            f"model.vae.down_block_types=[{','.join(['DownEncoderBlock2D'] * n)}]",
            f"model.vae.up_block_types=[{','.join(['UpDecoderBlock2D'] * n)}]",
            f"model.vae.norm_num_groups={min(vae_channels)}", f"model.vae.sample_size={2 * resolution}",
            f"model.unet.block_out_channels=[{unet}]",
            f"model.unet.down_block_types=[{','.join(['CrossAttnDownBlock2D'] * m)}]",
            f"model.unet.up_block_types=[{','.join(['CrossAttnUpBlock2D'] * m)}]",
            f"model.unet.layers_per_block={unet_layers}",
            f"model.unet.sample_size={2 * resolution // 2 ** (n - 1)}", f"model.image_size={resolution}"]
