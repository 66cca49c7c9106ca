"""Invariants of training and sampling that a review found unguarded, each against an independent oracle.

* the reference latent is noised at the target's timestep (spy on the scheduler and the UNet's inputs);
* one sampler step of MultiviewPipeline equals the step computed by hand from the schedule;
* gradient accumulation of 2 x B equals one batch of 2B (same loss, same update);
* with EMA, final/ holds the EMA weights of the last checkpoint, and validation samples with them;
* a bf16 run on CPU leaves every frozen weight bit-identical in final/.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from hydra.utils import instantiate
from PIL import Image
from safetensors.torch import load_file

from bagdata.shards.loader import ReaderOptions, make_loader
from bagtrain.conditioning import ZeroScalings, encode_condition
from bagtrain.pipelines.multiview import MultiviewPipeline, make_scheduler
from bagtrain.tasks.multiview import MultiviewTask, ValidationSettings
from bagtrain.training.checkpoints import EMA_FILE
from bagtrain.training.grid import image_grid
from bagtrain.training.loop import train
from bagtrain.training.settings import TrainSettings
from conftest import compose
from tiny_shards import write_tiny_shards


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def tiny():
    return instantiate(compose("train_mv", ["model=tiny"]).model).load(ZeroScalings())


@pytest.fixture(scope="module")
def shard_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("inv_shards")
    write_tiny_shards(root, 4)
    write_tiny_shards(root, 2, split="test")
    return root


@pytest.fixture(scope="module")
def batch4(shard_dir):
    return next(iter(make_loader(str(shard_dir / "train-000000.tar"), ReaderOptions(batch_size=4))))


def _slice(batch, i, j):
    return dataclasses.replace(batch, **{f.name: getattr(batch, f.name)[i:j] for f in dataclasses.fields(batch)})


def test_reference_latent_is_noised_at_the_targets_timestep(tiny, batch4):
    task = MultiviewTask(tiny, ZeroScalings(cfg_dropout=0.0), ValidationSettings(), 64, 32)
    model = task.trainable_module()
    calls, seen = [], {}
    real = task.noise_scheduler.add_noise

    def spy(x, noise, t):
        out = real(x, noise, t)
        calls.append((x.detach().clone(), noise.clone(), t.clone(), out.detach().clone()))
        return out

    task.noise_scheduler.add_noise = spy
    hook = model.reference_unet.register_forward_pre_hook(
        lambda m, args, kwargs: seen.update(sample=args[0], t=args[1], ref=kwargs["reference_latents"]),
        with_kwargs=True)
    try:
        task.loss(model, batch4, torch.Generator().manual_seed(0))
    finally:
        hook.remove()
    assert len(calls) == 2  # the target, then the reference
    (_, noise, t, noisy), (ref_x0, ref_noise, ref_t, ref_noisy) = calls
    assert len(set(t.tolist())) > 1  # per-sample timesteps
    assert torch.equal(ref_t, t) and torch.equal(seen["t"], t)
    torch.testing.assert_close(ref_x0, encode_condition(tiny.vae, batch4.cond))
    assert not torch.equal(ref_noise, noise[:, : ref_noise.shape[1]]) or ref_noise.shape != noise.shape
    torch.testing.assert_close(seen["sample"], noisy)
    torch.testing.assert_close(seen["ref"], ref_noisy)  # DDPM: the model input is the noised latent itself
    abar = torch.cumprod(1 - torch.linspace(0.00085, 0.012, 1000, dtype=torch.float64), 0)[t].float()
    torch.testing.assert_close(ref_noisy, abar.sqrt()[:, None, None, None] * ref_x0
                               + (1 - abar).sqrt()[:, None, None, None] * ref_noise)


class _NaiveAttention:
    """Attention written out for the hand step: ``softmax(q k^T / sqrt(d)) v`` per head through the
    module's own projections; on self-attention (``attn1``) it stores its input in ``mode["now"] ==
    "write"`` and attends over ``[own, stored]`` in ``"read"`` (reference-only attention, Zero123++),
    independent of :mod:`bagtrain.models.reference_attention` and of diffusers' processors."""

    def __init__(self, name: str, store: dict, mode: dict) -> None:
        self.name, self.store, self.mode = name, store, mode

    def __call__(self, attn, hidden_states, encoder_hidden_states=None, attention_mask=None, temb=None):
        assert attention_mask is None and attn.group_norm is None and attn.spatial_norm is None
        assert not attn.residual_connection and attn.norm_q is None and hidden_states.ndim == 3
        context = encoder_hidden_states
        if self.name.endswith("attn1.processor"):
            assert context is None
            if self.mode["now"] == "write":
                self.store[self.name] = hidden_states
            own = hidden_states
            context = torch.cat([own, self.store[self.name]], 1) if self.mode["now"] == "read" else own
        q, k, v = attn.to_q(hidden_states), attn.to_k(context), attn.to_v(context)
        b, n, c = q.shape
        d = c // attn.heads

        def heads(x):  # (B, N, C) -> (B, heads, N, d)
            return x.reshape(b, -1, attn.heads, d).transpose(1, 2)

        w = torch.softmax(heads(q) @ heads(k).transpose(-1, -2) / d**0.5, dim=-1)
        out = (w @ heads(v)).transpose(1, 2).reshape(b, n, c)
        return attn.to_out[1](attn.to_out[0](out)) / attn.rescale_output_factor


def test_one_sampler_step_matches_the_step_by_hand(tiny):
    """One Euler-ancestral step from t = 999 to sigma = 0 against a step built from other parts: the
    CLIP image processor itself (not :func:`clip_pixels`), the diffusers VAE's posterior mean (not
    :func:`encode_condition`), a copy of the stock UNet in float64 with written-out attention (not
    :class:`ReferenceUNet`), the sigma of the schedule, and the latent scalings undone by hand."""
    s = ZeroScalings()
    pipe = MultiviewPipeline(tiny.vae, tiny.unet, tiny.image_encoder, tiny.feature_extractor, tiny.global_condition,
                             make_scheduler("euler_ancestral", s), frame_size=64, cond_size=32)
    pixels = torch.randint(0, 256, (32, 32, 3), generator=torch.Generator().manual_seed(1), dtype=torch.uint8)
    cond = pixels.permute(2, 0, 1)[None].float() / 255 * 2 - 1  # exact 8-bit values: the processor sees the same image
    got = pipe(cond, num_inference_steps=1, guidance_scale=2.5, generator=torch.Generator().manual_seed(3),
               output_type="pt", progress=False).images
    # by hand: one trailing step from t = 999 to sigma = 0 is the v-prediction's x0
    abar = torch.cumprod(1 - torch.linspace(s.beta_start, s.beta_end, 1000, dtype=torch.float64), 0)[999]
    sigma = float(((1 - abar) / abar).sqrt())
    c_in = 1.0 / (sigma**2 + 1) ** 0.5
    unet, vae = copy.deepcopy(tiny.unet).double(), copy.deepcopy(tiny.vae).double()
    store, mode = {}, {"now": None}
    unet.set_attn_processor({name: _NaiveAttention(name, store, mode) for name in unet.attn_processors})
    with torch.no_grad():
        g = torch.Generator().manual_seed(3)
        latents = (torch.randn(1, 4, 8, 8, generator=g) * sigma).double()  # trailing: init_noise_sigma = sigma_max
        ref_noise = torch.randn(2, 4, 4, 4, generator=g).double()  # the 32 px condition image -> 4x4 latents
        images = torch.cat([torch.zeros_like(cond), cond]).double()  # the null condition image is gray
        ref = vae.encode(images).latent_dist.mean
        clip_in = tiny.feature_extractor(images=pixels.numpy(), return_tensors="pt").pixel_values
        embeds = tiny.image_encoder(clip_in).image_embeds.double()
        gc = tiny.global_condition
        empty, ramp = gc.empty_prompt.double()[None], gc.ramp.double()[None]
        ehs = torch.cat([empty, empty + embeds[:, None, :] * ramp])
        t = torch.full((2,), 999.0, dtype=torch.float64)
        mode["now"] = "write"
        unet(((ref + sigma * ref_noise) * c_in), t, ehs)
        mode["now"] = "read"
        v = unet(torch.cat([latents] * 2) * c_in, t, ehs).sample
        v = v[:1] + 2.5 * (v[1:] - v[:1])
        x0 = v * (-sigma * c_in) + latents * c_in**2
        z = (x0 / s.latent_scale + s.latent_shift) / vae.config.scaling_factor
        expected = ((vae.decode(z).sample / s.image_scale).clamp(-1, 1) + 1) / 2
    assert len(store) == len([n for n in unet.attn_processors if n.endswith("attn1.processor")]) > 0
    # the pipeline runs in float32 (this step in float64); a wrong step is off by ~1e-1
    torch.testing.assert_close(got, expected.float(), rtol=1e-4, atol=1e-4)


class _PerSampleDraws(MultiviewTask):
    """The multiview loss with each sample's draws from its own key, so they do not depend on the batching."""

    def loss(self, model, batch, generator):
        parts = [MultiviewTask.loss(self, model, _slice(batch, i, i + 1), torch.Generator().manual_seed(int(k[-6:])))
                 for i, k in enumerate(batch.keys)]
        return torch.stack(parts).mean()


def test_gradient_accumulation_of_two_halves_equals_one_full_batch(tiny, batch4, tmp_path):
    # lr / eps make Adam's first update ~ lr * g / eps: proportional to the gradient, not its sign
    common = dict(max_steps=1, lr=10.0, adam_eps=1e3, weight_decay=0.0, warmup_steps=0, lr_scheduler="constant",
                  checkpoint_every=10**6, validate_every=10**6)
    runs = {}
    for name, accum, batches in (("full", 1, [batch4]), ("halves", 2, [_slice(batch4, 0, 2), _slice(batch4, 2, 4)])):
        task = _PerSampleDraws(copy.deepcopy(tiny), ZeroScalings(cfg_dropout=0.5), ValidationSettings(), 64, 32)
        result = train(task, lambda seed, skip, b=batches: itertools.islice(itertools.cycle(b), skip, None),
                       TrainSettings(grad_accum=accum, batch_size=len(batches[0].keys), **common), tmp_path / name)
        runs[name] = (result.losses[1], {k: v.clone() for k, v in task.c.unet.state_dict().items()})
    before = tiny.unet.state_dict()
    (loss_full, w_full), (loss_halves, w_halves) = runs["full"], runs["halves"]
    assert loss_halves == pytest.approx(loss_full, rel=1e-5)
    moved = 0.0
    for k, w0 in before.items():
        torch.testing.assert_close(w_halves[k] - w0, w_full[k] - w0, rtol=1e-3, atol=1e-7)
        moved = max(moved, float((w_full[k] - w0).abs().max()))
    assert moved > 1e-4


def _run_mv(shard_dir, out_dir, *extra):
    from bagtrain.cli.train_mv import run

    return run(compose("train_mv", ["model=tiny", f"data.train_shards={shard_dir}", f"data.val_shards={shard_dir}",
                                    "data.num_val_samples=2", "data.resolution=32", "data.cond_resolution=32",
                                    "data.num_workers=0", "data.shuffle=0", "train.batch_size=2",
                                    "train.warmup_steps=0", "train.lr=1e-3", "validation.num_inference_steps=2",
                                    f"out_dir={out_dir}", *extra]))


def test_final_folder_and_validation_hold_the_ema_weights(shard_dir, tmp_path):
    result = _run_mv(shard_dir, tmp_path / "run", "train.max_steps=3", "train.checkpoint_every=3", "train.ema=true",
                     "train.ema_decay=0.5", "train.validate_every=3")
    ckpt = result.checkpoints[-1]
    assert not list(ckpt.glob("custom_checkpoint*"))  # no pickled EMA
    ema = load_file(str(ckpt / EMA_FILE))
    raw = load_file(str(ckpt / "model.safetensors"))
    final = load_file(str(result.final_dir / "unet" / "diffusion_pytorch_model.safetensors"))
    prefix = "reference_unet.unet."
    assert {k.removeprefix(prefix) for k in ema if k.startswith(prefix)} == set(final)
    assert all(torch.equal(final[k], ema[prefix + k]) for k in final)
    assert any(not torch.equal(final[k], raw[prefix + k]) for k in final)  # EMA differs from the raw weights
    # the step-3 validation grid is what the final (EMA) pipeline samples from the same seed
    pipe = MultiviewPipeline.from_pretrained(result.final_dir)
    batch = next(iter(make_loader(str(shard_dir / "test-000000.tar"), ReaderOptions(batch_size=2))))
    v = ValidationSettings(num_inference_steps=2)
    pred = pipe.sample(batch.cond, None, v.num_inference_steps, v.guidance_scale, torch.Generator().manual_seed(0),
                       "pt", False).images
    expected = image_grid([(batch.cond + 1) / 2, pred, (batch.rgb + 1) / 2])
    np.testing.assert_array_equal(np.asarray(Image.open(result.validation_grids[-1]).convert("RGB")), expected)


def test_bf16_on_cpu_leaves_every_frozen_weight_bit_identical(tiny, shard_dir, tmp_path):
    """bag-train-cn in bf16 (its own process: accelerate fixes the precision once per process)."""
    mv = tmp_path / "mv"
    MultiviewPipeline(tiny.vae, tiny.unet, tiny.image_encoder, tiny.feature_extractor, tiny.global_condition,
                      make_scheduler("euler_ancestral", ZeroScalings()), frame_size=64, cond_size=32).save_pretrained(mv)
    cmd = [sys.executable, "-m", "bagtrain.cli.train_cn", "model=sd2", f"mv_model={mv}", f"data.train_shards={shard_dir}",
           "data.resolution=32", "data.cond_resolution=32", "data.num_workers=0", "train.batch_size=2",
           "train.max_steps=1", "train.mixed_precision=bf16", f"out_dir={tmp_path / 'cn'}"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path,
                         env={**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"})
    assert out.returncode == 0, out.stderr[-3000:]
    final = tmp_path / "cn" / "final"
    files = {"vae": "diffusion_pytorch_model.safetensors", "unet": "diffusion_pytorch_model.safetensors",
             "global_condition": "diffusion_pytorch_model.safetensors", "image_encoder": "model.safetensors"}
    for sub, name in files.items():
        before, after = load_file(str(mv / sub / name)), load_file(str(final / sub / name))
        assert set(before) == set(after), sub
        assert all(after[k].dtype == v.dtype and torch.equal(after[k], v) for k, v in before.items()), sub
    trained = load_file(str(final / "controlnet" / "diffusion_pytorch_model.safetensors"))
    assert all(v.dtype == torch.float32 for v in trained.values())
