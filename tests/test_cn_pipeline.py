"""BodyAlignedMultiviewPipeline: save/load round trip, body params == their XYZ tiles, mv_model loading."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hydra.utils import instantiate

from bagdata.body import BodyParams
from bagtrain.conditioning import ZeroScalings
from bagtrain.models.controlnet import ControlNetSettings, build_controlnet
from bagtrain.pipelines.body_aligned import BodyAlignedMultiviewPipeline, render_body_xyz
from bagtrain.pipelines.multiview import MultiviewPipeline, make_scheduler
from bagtrain.cli.train_cn import build_task
from conftest import compose


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def pipe():
    c = instantiate(compose("train_cn", ["model=tiny"]).model).load(ZeroScalings())
    cn = build_controlnet(c.unet, 8, ControlNetSettings())
    with torch.no_grad():  # as after training: the ControlNet steers
        for p in list(cn.controlnet_down_blocks.parameters()) + list(cn.controlnet_mid_block.parameters()):
            p.normal_(0, 0.05, generator=torch.Generator().manual_seed(0))
    return BodyAlignedMultiviewPipeline(c.vae, c.unet, cn, c.image_encoder, c.feature_extractor, c.global_condition,
                                        make_scheduler("euler_ancestral", ZeroScalings()), frame_size=64, cond_size=32)


KW = dict(num_inference_steps=2, guidance_scale=2.0, output_type="np", progress=False)


def test_round_trip_and_conditioning_scale(tmp_path, pipe):
    image = torch.zeros(1, 3, 32, 32)
    xyz = torch.rand(1, 4, 64, 64, generator=torch.Generator().manual_seed(1))
    a = pipe(image, xyz=xyz, generator=torch.Generator().manual_seed(3), **KW).images
    pipe.save_pretrained(tmp_path / "p")
    loaded = BodyAlignedMultiviewPipeline.from_pretrained(tmp_path / "p")
    b = loaded(image, xyz=xyz, generator=torch.Generator().manual_seed(3), **KW).images
    np.testing.assert_array_equal(a, b)
    off = loaded(image, xyz=xyz, controlnet_conditioning_scale=0.0, generator=torch.Generator().manual_seed(3),
                 **KW).images
    base = MultiviewPipeline(loaded.vae, loaded.unet, loaded.image_encoder, loaded.feature_extractor,
                             loaded.global_condition, loaded.scheduler, frame_size=64, cond_size=32)
    plain = base(image, generator=torch.Generator().manual_seed(3), **KW).images
    np.testing.assert_array_equal(off, plain)  # scale 0: exactly the multiview model alone
    assert np.abs(a.astype(int) - off.astype(int)).max() > 0
    with pytest.raises(ValueError, match="either"):
        loaded(image, **KW)


def test_body_params_give_the_same_images_as_their_xyz_tiles(pipe, anny_body):
    body = BodyParams(model=anny_body.name, shape=tuple(anny_body.default_shape().tolist()), arm_lambda=0.5)
    xyz = render_body_xyz(anny_body, body, 32)
    assert xyz.shape == (1, 4, 64, 64) and 0.05 < xyz[:, 3].mean() < 0.6
    assert set(torch.unique(xyz[:, 3]).tolist()) <= {0.0, 1.0}
    image = torch.zeros(1, 3, 32, 32)
    from_tiles = pipe(image, xyz=xyz, generator=torch.Generator().manual_seed(5), **KW).images
    from_body = pipe(image, body=body, body_model=anny_body, generator=torch.Generator().manual_seed(5), **KW).images
    np.testing.assert_array_equal(from_tiles, from_body)
    with pytest.raises(ValueError, match="body_model"):
        pipe(image, body=body, **KW)


def test_mv_model_folder_is_the_frozen_unet(tmp_path, pipe):
    base = MultiviewPipeline(pipe.vae, pipe.unet, pipe.image_encoder, pipe.feature_extractor, pipe.global_condition,
                             pipe.scheduler, frame_size=64, cond_size=32)
    base.save_pretrained(tmp_path / "mv")
    task = build_task(compose("train_cn", ["model=sd2", f"mv_model={tmp_path / 'mv'}", "data.resolution=32",
                                           "data.cond_resolution=32"]))
    assert all(torch.equal(v, pipe.unet.state_dict()[k]) for k, v in task.c.unet.state_dict().items())
    with pytest.raises(ValueError, match="latent_shift"):
        build_task(compose("train_cn", ["model=sd2", f"mv_model={tmp_path / 'mv'}", "scalings.latent_shift=0.3",
                                        "data.resolution=32", "data.cond_resolution=32"]))
