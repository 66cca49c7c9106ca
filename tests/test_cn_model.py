"""The XYZ ControlNet on the tiny multiview UNet: zero init, residuals only in the read pass."""

from __future__ import annotations

import copy

import pytest
import torch
from hydra.utils import instantiate

from bagtrain.conditioning import ZeroScalings
from bagtrain.models.controlnet import ControlNetSettings, build_controlnet, check_control
from bagtrain.models.reference_attention import ReferenceAttnProcessor
from bagtrain.models.reference_unet import ReferenceUNet
from conftest import compose


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def parts():
    c = instantiate(compose("train_cn", ["model=tiny"]).model).load(ZeroScalings())
    model = ReferenceUNet(c.unet).eval()
    cn = build_controlnet(c.unet, 8, instantiate(compose("train_cn", ["model=tiny"]).controlnet)).eval()
    g = torch.Generator().manual_seed(0)
    x = torch.randn(2, 4, 8, 8, generator=g)
    ehs = torch.randn(2, 77, 32, generator=g)
    ref = torch.randn(2, 4, 4, 4, generator=g)
    xyz = torch.rand(2, 4, 64, 64, generator=g)
    return model, cn, (x, torch.tensor([20, 700]), ehs, ref, xyz)


def _residuals(cn, x, t, ehs, xyz):
    return cn(x, t, ehs, controlnet_cond=xyz, return_dict=False)


def test_fresh_controlnet_changes_nothing_and_uses_plain_attention(parts):
    model, cn, (x, t, ehs, ref, xyz) = parts
    assert not any(isinstance(p, ReferenceAttnProcessor) for p in cn.attn_processors.values())
    assert cn.config.conditioning_channels == 4
    with torch.no_grad():
        down, mid = _residuals(cn, x, t, ehs, xyz)
        alone = model(x, t, ehs, reference_latents=ref)
        steered = model(x, t, ehs, reference_latents=ref, down_block_additional_residuals=down,
                        mid_block_additional_residual=mid)
    assert all(torch.count_nonzero(d) == 0 for d in down) and torch.count_nonzero(mid) == 0
    assert torch.equal(steered, alone)


def test_residuals_reach_only_the_read_pass(parts):
    model, cn, (x, t, ehs, ref, xyz) = parts
    cn = copy.deepcopy(cn)
    with torch.no_grad():
        for p in list(cn.controlnet_down_blocks.parameters()) + list(cn.controlnet_mid_block.parameters()):
            p.normal_(0, 0.1)  # as after training: non-zero residuals
        down, mid = _residuals(cn, x, t, ehs, xyz)
    seen = []
    attn1 = model.unet.up_blocks[-1].attentions[0].transformer_blocks[0].attn1  # after the residuals
    hook = attn1.register_forward_hook(lambda m, args, out: seen.append(args[0].clone()))
    try:
        with torch.no_grad():
            plain = model(x, t, ehs, reference_latents=ref)
            steered = model(x, t, ehs, reference_latents=ref, down_block_additional_residuals=down,
                            mid_block_additional_residual=mid)
    finally:
        hook.remove()
    write_plain, read_plain, write_steered, read_steered = seen
    assert torch.equal(write_plain, write_steered)  # the reference (write) pass never sees residuals
    assert (read_plain - read_steered).abs().max() > 1e-4
    assert (plain - steered).abs().max() > 1e-4


def test_embedding_must_match_the_vae_and_control_range(parts):
    model, _, (_, _, _, _, xyz) = parts
    with pytest.raises(ValueError, match="downsamples by 4"):
        build_controlnet(model.unet, 8, ControlNetSettings(conditioning_embedding_out_channels=(8, 16, 32)))
    check_control(xyz, 4, 64)
    with pytest.raises(ValueError, match="lie in"):
        check_control(xyz * 2 - 1, 4, 64)
    with pytest.raises(ValueError, match="64x64"):
        check_control(xyz[..., :32, :32], 4, 64)


def test_frozen_unet_in_eval_mode_noises_the_reference_as_its_own_training(tmp_path):
    """At init the ControlNet task's loss (UNet frozen, eval()) equals the multiview task's (UNet training)."""
    import sys

    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
    from bagdata.shards.loader import ReaderOptions, make_loader
    from bagtrain.tasks.controlnet import ControlNetTask
    from bagtrain.tasks.multiview import MultiviewTask, ValidationSettings
    from tiny_shards import write_tiny_shards

    cfg = compose("train_cn", ["model=tiny"])
    c = instantiate(cfg.model).load(ZeroScalings())
    batch = next(iter(make_loader(write_tiny_shards(tmp_path, 2), ReaderOptions(batch_size=2))))
    mv = MultiviewTask(c, ZeroScalings(cfg_dropout=0.5), ValidationSettings(), 64, 32)
    mv_model = mv.trainable_module()
    with torch.no_grad():
        expected = mv.loss(mv_model, batch, torch.Generator().manual_seed(3))
    cn = ControlNetTask(c, ZeroScalings(cfg_dropout=0.5), ValidationSettings(), 64, 32, instantiate(cfg.controlnet))
    cn_model = cn.trainable_module()
    assert not c.unet.training and cn_model.training
    got = cn.loss(cn_model, batch, torch.Generator().manual_seed(3))
    torch.testing.assert_close(got, expected, rtol=1e-6, atol=0)
    got.backward()
    assert all(p.grad is None for p in c.unet.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in cn_model.controlnet_down_blocks.parameters())
