"""bag-dress views=model through every stage on real generated views: a tiny body-aligned model
(VAE, multiview UNet, XYZ ControlNet) fitted for a few dozen steps on one real sample, then its
views matted, reconstructed (an external mesh in a generator's unit cube, so the Sim(3) fit runs),
penetration-solved and rigged."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
import trimesh
from hydra.utils import instantiate

from bagdata import shards as S
from bagdata.body.base import BodyParams
from bagdata.build.plan import SamplePlan, ShardTask
from bagdata.shards.loader import ReaderOptions, make_loader
from bagtrain.cli import train_cn, train_mv
from bagtrain.cli.dress import run
from bagtrain.pipelines.multiview import MultiviewPipeline, make_scheduler
from conftest import compose

pytestmark = pytest.mark.usefixtures("one_torch_thread")
RES = 32  # pixels per view of conf/model/tiny.yaml (a 64 px frame)
#: conf/model/tiny.yaml with a VAE of factor 4 (16 x 16 latents): factor 8 blurs a 32 px garment away.
TINY = ["model=tiny", "model.vae.block_out_channels=[16,32,32]",
        "model.vae.down_block_types=[DownEncoderBlock2D,DownEncoderBlock2D,DownEncoderBlock2D]",
        "model.vae.up_block_types=[UpDecoderBlock2D,UpDecoderBlock2D,UpDecoderBlock2D]", "model.unet.sample_size=16"]


def _sample_shard(out):
    cfg = compose("build", [f"out_dir={out}", f"render.resolution={RES}", "render.color_jitter.hue=0",
                            "render.color_jitter.saturation=0", "render.color_jitter.value=0"])
    worker = instantiate(cfg.worker)
    try:
        body = BodyParams("anny", tuple(float(x) for x in worker.body_model.default_shape()), 0.3)
        plan = SamplePlan(0, "pants", "test", 0, body, ("builtin/trousers",), 3)  # test split: with asset.ply
        assert worker.run_shard(ShardTask("test", 0, (plan,))).num_samples == 1
    finally:
        worker.close()
    return out / "test-000000.tar"


def _fit_vae(shard, folder, steps=150):
    """The tiny components with their VAE fitted to the sample's frames, saved as a multiview folder."""
    cfg = compose("train_mv", TINY)
    scalings = instantiate(cfg.scalings)
    comps = instantiate(cfg.model).load(scalings)
    batch = next(iter(make_loader(str(shard), ReaderOptions(batch_size=1, split_by_node=False))))
    vae = comps.vae.train().requires_grad_(True)
    opt = torch.optim.Adam(vae.parameters(), lr=3e-3)
    gen = torch.Generator().manual_seed(0)
    for _ in range(steps):
        loss = 0.0
        for x in (batch.rgb * scalings.image_scale, batch.cond):
            post = vae.encode(x).latent_dist
            loss = loss + F.mse_loss(vae.decode(post.sample(generator=gen)).sample, x) + 1e-6 * post.kl().mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    vae.eval().requires_grad_(False)
    with torch.no_grad():
        z = vae.encode(batch.rgb * scalings.image_scale).latent_dist.mode()
    vae.register_to_config(scaling_factor=float(1.0 / z.std()))
    MultiviewPipeline(vae=vae, unet=comps.unet, image_encoder=comps.image_encoder,
                      feature_extractor=comps.feature_extractor, global_condition=comps.global_condition,
                      scheduler=make_scheduler("euler_ancestral", scalings), image_scale=scalings.image_scale,
                      latent_shift=scalings.latent_shift, latent_scale=scalings.latent_scale,
                      frame_size=2 * RES, cond_size=RES).save_pretrained(folder)
    return folder


def _train(kind, shard, init, out, steps, mv_model=None):
    overrides = ["model=tiny", "~model.unet", "~model.vae", "~model.image_encoder", "~model.text_encoder",
                 "~model.image_size", "~model.seed", "~model._convert_",
                 "model._target_=bagtrain.models.loading.SavedMultiviewSpec", f"+model.path={init}",
                 f"out_dir={out}", f"data.train_shards={shard}", "data.val_shards=null", f"data.resolution={RES}",
                 f"data.cond_resolution={RES}", "data.num_workers=0", "data.shuffle=0", f"train.max_steps={steps}",
                 "train.batch_size=1", "train.lr=2e-3", "train.warmup_steps=0", "train.lr_scheduler=constant",
                 f"train.checkpoint_every={steps}", "train.checkpoint_limit=1", f"train.validate_every={steps}",
                 "scalings.cfg_dropout=0.0"]
    if kind == "mv":
        return train_mv.run(compose("train_mv", overrides)).final_dir
    return train_cn.run(compose("train_cn", overrides + [f"mv_model={mv_model}",
                                                         "controlnet.conditioning_embedding_out_channels=[16,32,64]"])
                        ).final_dir


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    root = tmp_path_factory.mktemp("dress_model")
    shard = _sample_shard(root / "data")
    init = _fit_vae(shard, root / "init")
    mv = _train("mv", shard, init, root / "mv", 80)
    cn = _train("cn", shard, init, root / "cn", 10, mv_model=mv)
    return shard, cn


def test_views_model_runs_every_stage_on_generated_views(model, tmp_path):
    shard, folder = model
    files = S.read_shard(shard)[0]
    (tmp_path / "image.png").write_bytes(files["cond.png"])
    (tmp_path / "meta.json").write_bytes(files["meta.json"])
    gt = trimesh.load(trimesh.util.wrap_as_stream(files["asset.ply"]), file_type="ply", process=False)
    # a generator's output: the garment in its own unit cube, turned and scaled (the fit must undo it)
    cube = gt.copy()
    cube.apply_translation(-cube.bounds.mean(0))
    cube.apply_scale(1.0 / cube.extents.max())
    cube.apply_transform(trimesh.transformations.rotation_matrix(0.2, (0, 1, 0)))
    cube.export(tmp_path / "generated.ply")
    cfg = compose("dress", ["views=model", f"views.model={folder}", "views.num_inference_steps=8",
                            "views.guidance_scale=1.0", f"image={tmp_path / 'image.png'}",
                            f"body.params={tmp_path / 'meta.json'}", "recon=external",
                            f"recon.path={tmp_path / 'generated.ply'}", f"out_dir={tmp_path / 'out'}",
                            "repose.arm_lambda=1.0", "preview.resolution=64", "preview.azimuths=2",
                            "samples_per_m2=5000"])
    report = run(cfg)
    layer = report["layers"][0]
    assert layer["matting"] == ["background"] * 4  # generated views are RGB on white
    assert layer["fit"] is not None and 0.5 < layer["fit"]["scale"] < 3.0
    assert min(layer["view_iou"].values()) > 0.4, layer["view_iou"]  # the views show the garment, not noise
    assert layer["penetration"]["surface"]["after"]["max_depth"] < 1e-3
    assert {"views", "matting", "reconstruction", "fit", "surface", "penetration", "rigging"} <= set(report["seconds"])
    scene = trimesh.load(tmp_path / "out" / "reposed.glb")
    assert set(scene.geometry) == {"body", "asset"}
