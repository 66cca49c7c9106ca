"""Reference attention, the global condition and CFG dropout on a tiny random multiview model."""

from __future__ import annotations

import copy

import pytest
import torch
from diffusers.models.attention_processor import Attention, AttnProcessor
from hydra.utils import instantiate

from bagtrain.conditioning import ZeroScalings, encode_condition, null_condition_image
from bagtrain.models.reference_attention import ReferenceAttnProcessor, ReferenceState
from bagtrain.models.reference_unet import ReferenceUNet
from conftest import compose


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def tiny():
    return instantiate(compose("train_mv", ["model=tiny"]).model).load(ZeroScalings())


def _inputs(unet, b=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(b, 4, 8, 8, generator=g)
    ehs = torch.randn(b, 77, unet.config.cross_attention_dim, generator=g)
    ref = torch.randn(b, 4, 4, 4, generator=g)
    return x, torch.tensor([10, 500]), ehs, ref


def test_only_attn1_processors_are_replaced_and_no_reference_is_a_no_op(tiny):
    stock = copy.deepcopy(tiny.unet).eval()
    before = dict(tiny.unet.attn_processors)
    model = ReferenceUNet(copy.deepcopy(tiny.unet)).eval()
    after = model.unet.attn_processors
    assert set(after) == set(before)
    attn1 = [n for n in after if n.endswith("attn1.processor")]
    assert attn1 and all(isinstance(after[n], ReferenceAttnProcessor) for n in attn1)
    for n, p in after.items():
        if not n.endswith("attn1.processor"):
            assert not isinstance(p, ReferenceAttnProcessor) and type(p) is type(before[n])
    x, t, ehs, _ = _inputs(stock)
    with torch.no_grad():
        expected = stock(x, t, ehs).sample
        assert torch.equal(model(x, t, ehs), expected)
        assert torch.equal(model.unet(x, t, ehs).sample, expected)


def test_read_mode_changes_the_output_and_depends_on_the_reference(tiny):
    model = ReferenceUNet(copy.deepcopy(tiny.unet)).eval()
    x, t, ehs, ref = _inputs(model.unet)
    with torch.no_grad():
        plain = model(x, t, ehs)
        read = model(x, t, ehs, reference_latents=ref)
        read2 = model(x, t, ehs, reference_latents=ref * 0.5)
    assert read.shape == plain.shape
    assert (read - plain).abs().max() > 1e-3
    assert (read - read2).abs().max() > 1e-4


def test_reference_processor_matches_naive_attention_over_concatenated_keys():
    torch.manual_seed(0)
    attn = Attention(query_dim=16, heads=2, dim_head=8).eval()
    proc = ReferenceAttnProcessor("layer")
    h, r = torch.randn(2, 5, 16), torch.randn(2, 3, 16)
    state = {"layer": r}
    with torch.no_grad():
        out = proc(attn, h, bag_reference=ReferenceState("read", state))
        kv = torch.cat([h, r], dim=1)
        q, k, v = attn.to_q(h), attn.to_k(kv), attn.to_v(kv)
        split = lambda z: z.reshape(2, -1, 2, 8).transpose(1, 2)  # noqa: E731
        w = torch.softmax(split(q) @ split(k).transpose(-1, -2) / 8**0.5, dim=-1)
        naive = attn.to_out[0]((w @ split(v)).transpose(1, 2).reshape(2, 5, 16))
        write = {}
        same = proc(attn, h, bag_reference=ReferenceState("write", write))
    torch.testing.assert_close(out, naive, rtol=1e-5, atol=1e-6)
    assert write["layer"] is h
    torch.testing.assert_close(same, AttnProcessor()(attn, h), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="mode"):
        ReferenceState("copy")


def test_a_later_set_attn_processor_does_not_remove_reference_attention(tiny):
    model = ReferenceUNet(copy.deepcopy(tiny.unet)).eval()
    x, t, ehs, ref = _inputs(model.unet)
    with torch.no_grad():
        expected = model(x, t, ehs, reference_latents=ref)
        model.unet.set_attn_processor(AttnProcessor())  # e.g. an attention-backend switch
        assert not isinstance(model.unet.attn_processors[next(iter(model.unet.attn_processors))], ReferenceAttnProcessor)
        again = model(x, t, ehs, reference_latents=ref)
    procs = model.unet.attn_processors
    assert all(isinstance(p, ReferenceAttnProcessor) and isinstance(p.inner, AttnProcessor)
               for n, p in procs.items() if n.endswith("attn1.processor"))
    torch.testing.assert_close(again, expected, rtol=1e-4, atol=1e-5)


def test_cfg_dropout_drops_to_the_pipeline_negative(tiny):
    from bagtrain.pipelines.multiview import MultiviewPipeline, make_scheduler
    from bagtrain.tasks.multiview import MultiviewTask, ValidationSettings

    s = ZeroScalings()
    task = MultiviewTask(tiny, s, ValidationSettings(), frame_size=64, cond_size=32)
    cond = torch.rand(3, 3, 32, 32) * 2 - 1
    batch = type("B", (), {"cond": cond})()
    gen = torch.Generator().manual_seed(0)
    dropped = task.condition(batch, gen, dropout=0.999999)
    kept = task.condition(batch, gen, dropout=0.0)
    assert not dropped.keep.any() and kept.keep.all()
    pipe = MultiviewPipeline(tiny.vae, tiny.unet, tiny.image_encoder, tiny.feature_extractor, tiny.global_condition,
                             make_scheduler("ddpm", s), frame_size=64, cond_size=32)
    lat, ehs = pipe.encode_condition(cond, guidance=True)
    torch.testing.assert_close(lat[:3], dropped.reference)
    torch.testing.assert_close(ehs[:3], dropped.hidden_states)
    torch.testing.assert_close(lat[3:], kept.reference)
    torch.testing.assert_close(ehs[3:], kept.hidden_states)
    # the null condition: a gray image and the bare "" prompt embedding
    torch.testing.assert_close(dropped.reference, encode_condition(tiny.vae, null_condition_image(cond)))
    torch.testing.assert_close(dropped.hidden_states, tiny.global_condition.empty_prompt.expand(3, -1, -1))
    ramp = tiny.global_condition.ramp[:, 0]
    assert ramp[0] == 0.0 and ramp[-1] == 1.0 and (ramp.diff() > 0).all()


def test_gradient_checkpointing_keeps_reference_gradients(tiny):
    """The write pass's stored states are recomputed under checkpointing: same loss, same gradients."""
    x, t, ehs, ref = _inputs(tiny.unet)
    grads = []
    for checkpointing in (False, True):
        unet = copy.deepcopy(tiny.unet).train()
        if checkpointing:
            unet.enable_gradient_checkpointing()
        model = ReferenceUNet(unet)
        loss = model(x, t, ehs, reference_latents=ref).square().mean()
        loss.backward()
        grads.append((loss.detach(), [p.grad.clone() for p in unet.parameters()]))
    (l0, g0), (l1, g1) = grads
    torch.testing.assert_close(l1, l0)
    for a, b in zip(g0, g1):
        torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-6)
    assert sum(float(g.abs().sum()) for g in g0) > 0
