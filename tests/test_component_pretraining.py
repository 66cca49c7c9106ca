"""bagtrain.component_pretraining: the VAE and CLIP image encoder of a model built from scratch, trained on
tiny shards, calibrated to Stable Diffusion's latent statistics and saved as a multiview folder."""

from __future__ import annotations

import math

import pytest
import torch
from hydra.utils import instantiate
from tiny_shards import write_tiny_shards

from bagdata.shards import resolve_shard_urls
from bagtrain.component_pretraining import (EncoderPretraining, ShardReading, VAEPretraining, calibrate_latents,
                                            contrastive_loss, optimize, pretrain_multiview_folder)
from bagtrain.models.vae_latents import set_posterior_std
from conftest import compose

RES = 32


def test_contrastive_loss_matches_a_loop_and_its_bounds():
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(5, 7, generator=g), torch.randn(5, 7, generator=g)
    t = 0.3
    na, nb = a / a.norm(dim=1, keepdim=True), b / b.norm(dim=1, keepdim=True)
    total = 0.0
    for i in range(5):  # cross-entropy of row i over the columns, and of column i over the rows
        row = [float(na[i] @ nb[j]) / t for j in range(5)]
        col = [float(na[j] @ nb[i]) / t for j in range(5)]
        total += -row[i] + math.log(sum(math.exp(x) for x in row))
        total += -col[i] + math.log(sum(math.exp(x) for x in col))
    assert float(contrastive_loss(a, b, t)) == pytest.approx(total / 10, rel=1e-5)
    same = torch.ones(4, 3)  # every embedding alike: chance, log(B)
    assert float(contrastive_loss(same, same, 0.1)) == pytest.approx(math.log(4), rel=1e-6)


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    return resolve_shard_urls(write_tiny_shards(tmp_path_factory.mktemp("pre"), 16, RES, per_shard=8))


def test_pretrained_folder_learns_and_has_sd_latent_statistics(shards, tmp_path, one_torch_thread):
    from bagdata.shards.loader import make_loader
    from bagtrain.cli.generate import load_pipeline

    cfg = compose("train_mv", ["model=tiny"])
    scalings = instantiate(cfg.scalings)
    comps = instantiate(cfg.model).load(scalings)
    reading = ShardReading(RES, shuffle=8, seed=0)
    vae = VAEPretraining(steps=40, batch_size=4, lr=2e-3)
    enc = EncoderPretraining(steps=30, batch_size=8, lr=2e-3)
    folder = pretrain_multiview_folder(comps, scalings, shards, tmp_path / "init", vae, enc, reading)
    pipe = load_pipeline(folder)
    batch = next(iter(make_loader(shards, reading.options(16, partial=True))))
    with torch.no_grad():
        post = pipe.vae.encode(batch.rgb * scalings.image_scale).latent_dist
        rec = pipe.vae.decode(post.mode()).sample
    z = post.mode()
    assert float(z.std()) == pytest.approx(vae.latent_std, rel=1e-3)  # raw std: SD's
    assert float((z * pipe.vae.config.scaling_factor).std()) == pytest.approx(1.0, rel=1e-3)  # unit scaled
    assert float(post.std.mean()) < 0.1 * float(z.std())  # a narrow posterior: targets carry the image
    blank = float(((batch.rgb * scalings.image_scale) ** 2).mean())
    assert float(((rec - batch.rgb * scalings.image_scale) ** 2).mean()) < 0.5 * blank  # it reconstructs
    # the image encoder tells the samples apart better than chance
    from bagtrain.conditioning import clip_pixels, processor_geometry

    size, mean, std = processor_geometry(pipe.feature_extractor)
    with torch.no_grad():
        e = pipe.image_encoder(clip_pixels(batch.cond, size, mean, std)).image_embeds
    e = e / e.norm(dim=1, keepdim=True)
    off = (e @ e.T)[~torch.eye(len(e), dtype=torch.bool)]
    assert float(off.mean()) < 0.9  # not every condition image embedded alike


def test_wide_posterior_and_short_shards_are_refused(shards):
    cfg = compose("train_mv", ["model=tiny"])
    scalings = instantiate(cfg.scalings)
    comps = instantiate(cfg.model).load(scalings)
    set_posterior_std(comps.vae, 50.0)
    with pytest.raises(ValueError, match="posterior std"):
        calibrate_latents(comps.vae, shards, scalings, ShardReading(RES), 1 / 0.18215)
    with pytest.raises(ValueError, match="no full batch"):
        optimize(comps.vae, lambda b: b.rgb.sum(), shards, 1, 1e-3, 64, ShardReading(RES), "vae")
