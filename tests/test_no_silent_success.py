"""No silent success on garbage (issue #31): each bad input ends its command, run through the command's
``main()`` as a user runs it, with exit status 1 and one ``error:`` line naming what is wrong."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from conftest import REPO
from tiny_shards import write_tiny_shards


def run_main(monkeypatch, capsys, main, *overrides: str) -> tuple[int, list[str]]:
    """Run a console command's ``main()`` in process with ``overrides``: its exit status and its output
    lines (stdout, where Hydra's log goes, then stderr, whose last line is the error line)."""
    monkeypatch.setattr(sys, "argv", ["bag-test", *overrides])
    code = 0
    try:
        main()
    except SystemExit as stop:
        code = stop.code
    out = capsys.readouterr()
    return code, [ln for ln in (out.out + "\n" + out.err).splitlines() if ln.strip()]


@pytest.fixture(scope="module")
def train_shards(tmp_path_factory):
    return write_tiny_shards(tmp_path_factory.mktemp("shards"), 8)


def _tiny_training(out_dir, urls, *extra):
    return ["model=tiny", f"data.train_shards='{urls}'", "data.resolution=32", "data.cond_resolution=32",
            "data.num_workers=0", "data.shuffle=4", "train.batch_size=2", "train.warmup_steps=0",
            f"out_dir={out_dir}", *extra]


@pytest.mark.parametrize("command", ["train_mv", "train_cn"])
def test_a_diverging_run_stops_and_saves_nothing_non_finite(tmp_path, monkeypatch, capsys, train_shards, command,
                                                           one_torch_thread):
    from bagtrain.cli import train_cn, train_mv

    main = {"train_mv": train_mv.main, "train_cn": train_cn.main}[command]
    code, err = run_main(monkeypatch, capsys, main, *_tiny_training(
        tmp_path / "run", train_shards, "train.lr=1e6", "train.max_steps=12", "train.checkpoint_every=1",
        "train.checkpoint_limit=20"))
    assert code == 1, err[-5:]
    line = err[-1]
    assert line.startswith("error: training diverged at step ") and "loss nan" in line, line
    assert "more than train.max_bad_steps=3" in line and "train.lr" in line  # conf/bag_train/default.yaml's 3
    assert sum("step skipped (" in ln for ln in err) == 3  # three warnings, then the stop
    saved = list((tmp_path / "run").rglob("*.safetensors"))
    for path in saved:
        assert all(torch.isfinite(t).all() for t in load_file(path).values()), path
    assert not (tmp_path / "run" / "final").exists()


def test_a_few_bad_steps_are_skipped_and_the_run_goes_on(monkeypatch):
    from bagtrain.training.finite import BadStepGuard, NonFiniteTraining

    guard = BadStepGuard(max_bad_steps=2, lr=1e-4)
    assert guard.check(1, 0.5, 3.0) and not guard.check(2, float("nan"), 1.0)
    assert not guard.check(2, 0.5, float("inf")) and guard.check(2, 0.4, 2.0) and guard.skipped == 2
    assert guard.check(3, 0.5, None)  # fp16: the gradient is the loss scaler's business
    with pytest.raises(NonFiniteTraining, match=r"at step 3: loss inf; 3 non-finite steps in this run, more than "
                                                r"train.max_bad_steps=2"):
        guard.check(3, float("inf"), 1.0)


@pytest.mark.parametrize("command, override, key, nearest", [
    ("train_mv", "data.resolution=33", "data.resolution=33", "use 32 or 40"),
    ("train_cn", "data.cond_resolution=20", "data.cond_resolution=20", "use 16 or 24"),
])
def test_a_resolution_the_vae_cannot_map_is_refused(tmp_path, monkeypatch, capsys, train_shards, command, override,
                                                    key, nearest):
    from bagtrain.cli import train_cn, train_mv

    main = {"train_mv": train_mv.main, "train_cn": train_cn.main}[command]
    code, lines = run_main(monkeypatch, capsys, main, *_tiny_training(tmp_path / "run", train_shards, override,
                                                                      "train.max_steps=1"))
    assert code == 1
    assert lines[-1].startswith(f"error: {key}: not a multiple of 8, the VAE's downsampling") and nearest in lines[-1]
    assert not (tmp_path / "run" / "final").exists()


def test_the_valid_sizes_come_from_the_vae_config():
    from diffusers import AutoencoderKL

    from bagtrain.models.vae_latents import check_image_size, vae_downsampling

    vae = AutoencoderKL(block_out_channels=[8, 8, 8], down_block_types=["DownEncoderBlock2D"] * 3,
                        up_block_types=["UpDecoderBlock2D"] * 3, norm_num_groups=8, latent_channels=4)
    assert vae_downsampling(vae) == 4 and vae.encode(torch.zeros(1, 3, 36, 36)).latent_dist.mean.shape[-1] == 9
    assert check_image_size("data.resolution", 36, vae) == 36
    with pytest.raises(ValueError, match=r"data.resolution=2: not a multiple of 4, .*use 4$"):
        check_image_size("data.resolution", 2, vae)


# ------------------------------------------------------------------------------------------------
# decoders: shard members PNG (8-bit RGBA, the stated size) only; user images PNG / JPEG / WebP only
# ------------------------------------------------------------------------------------------------
def _encoded(array, fmt: str) -> bytes:
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format=fmt)
    return buf.getvalue()


@pytest.fixture
def foreign_plugins(monkeypatch):
    """PIL's EPS and TIFF plugins made to record (and refuse) every file they are asked to open."""
    from PIL import EpsImagePlugin, TiffImagePlugin

    opened = []
    for cls in (EpsImagePlugin.EpsImageFile, TiffImagePlugin.TiffImageFile):
        def spy(self, _format=cls.format):
            opened.append(_format)
            raise SyntaxError(f"the {_format} plugin was asked to open this file")
        monkeypatch.setattr(cls, "_open", spy)
    return opened


def _shard_with_member(path: Path, member: str, replace) -> Path:
    """A one-sample test shard (tiny_shards, 32 px, on the mean anny body) whose ``member`` is
    ``replace(its RGBA array)`` bytes."""
    import dataclasses

    from bagdata import shards as S
    from tiny_shards import tiny_sample

    sample = tiny_sample(0, 32, "test")
    anny = ("gender", "age", "muscle", "weight", "height", "proportions")  # the default body's, at its mean
    sample = dataclasses.replace(sample, meta=dataclasses.replace(sample.meta, shape_labels=anny, shape=(0.5,) * 6))
    files = {"__key__": sample.meta.key, **S.encode_sample(sample)}
    files[member] = replace(sample.rgb if member == "rgb.png" else sample.cond)
    path.parent.mkdir(parents=True, exist_ok=True)
    S.write_shard(path, [files])
    return path


BAD_MEMBERS = [
    ("rgb.png", lambda a: _encoded(a[..., :3], "JPEG"), "not a PNG (JPEG data)"),
    ("rgb.png", lambda a: _encoded(a[..., :3], "EPS"), "not a PNG (EPS data)"),
    ("cond.png", lambda a: _encoded(a, "TIFF"), "not a PNG (TIFF data)"),
    ("rgb.png", lambda a: _encoded(a[..., :3], "PNG"), "a PNG of mode RGB, not the 8-bit RGBA PNG"),
    ("rgb.png", lambda a: _encoded(a[:48, :48], "PNG"), "48x48 px, but meta.json's resolution=32 makes it 64x64"),
]


@pytest.mark.parametrize("member, replace, reason", BAD_MEMBERS)
def test_bag_dress_oracle_refuses_a_member_that_is_not_its_png(tmp_path, monkeypatch, capsys, foreign_plugins,
                                                              member, replace, reason):
    from bagtrain.cli import dress

    shard = _shard_with_member(tmp_path / "test-000000.tar", member, replace)
    code, lines = run_main(monkeypatch, capsys, dress.main, "views=oracle", f"views.shard={shard}",
                           f"out_dir={tmp_path / 'out'}")
    assert code == 1
    assert lines[-1].startswith(f"error: shard {shard}, sample tiny000000: member {member}: {reason}"), lines[-1]
    assert foreign_plugins == [] and not (tmp_path / "out" / "asset.glb").exists()


@pytest.mark.parametrize("member, replace, reason", BAD_MEMBERS[::2])
def test_training_refuses_a_member_that_is_not_its_png(tmp_path, monkeypatch, capsys, foreign_plugins, member,
                                                       replace, reason):
    from bagtrain.cli import train_mv

    shard = _shard_with_member(tmp_path / "train-000000.tar", member, replace)
    code, lines = run_main(monkeypatch, capsys, train_mv.main,
                           *_tiny_training(tmp_path / "run", str(shard), "train.max_steps=1", "data.shuffle=0"))
    assert code == 1
    assert lines[-1].startswith(f"error: shard {shard} holds a bad sample after 0 samples: ") and reason in lines[-1]
    assert "tiny000000" in lines[-1] and member in lines[-1], lines[-1]
    assert foreign_plugins == []


@pytest.mark.parametrize("fmt", ["EPS", "TIFF", "GIF"])
def test_a_user_image_of_another_format_is_refused_unopened(tmp_path, monkeypatch, capsys, foreign_plugins, fmt):
    import numpy as np

    from bagtrain.cli import dress

    from tiny_shards import tiny_sample

    image = tmp_path / "photo.png"  # the name says PNG; the bytes do not
    image.write_bytes(_encoded(np.full((32, 32, 3), 200, np.uint8), fmt))
    tile = tmp_path / "tile.png"
    tile.write_bytes(_encoded(tiny_sample(0, 32).rgb, "PNG"))
    for views, what in ((image, "views file"), (tile, "image")):
        code, lines = run_main(monkeypatch, capsys, dress.main, "views=files", f"views.path={views}",
                               f"image={image}", "body.seed=0", f"out_dir={tmp_path / 'out'}")
        assert code == 1
        assert lines[-1] == f"error: {what} {image}: not a readable image ({fmt} data; expected PNG / JPEG / WEBP)"
    assert foreign_plugins == []


def test_user_images_in_the_three_formats_decode_alike():
    import io

    import numpy as np
    from PIL import Image

    from bagdata.decoders import decode_image

    rgb = np.zeros((16, 16, 3), np.uint8)
    rgb[4:12, 4:12] = (200, 40, 40)
    png = decode_image(_encoded(rgb, "PNG"))
    assert png.shape == (16, 16, 4) and np.array_equal(png[..., :3], rgb) and (png[..., 3] == 255).all()
    for fmt in ("JPEG", "WEBP"):
        data = _encoded(rgb, fmt)
        with Image.open(io.BytesIO(data)) as im:  # PIL's own reading, any plugin: the same pixels
            assert im.format == fmt and np.array_equal(decode_image(data), np.asarray(im.convert("RGBA")))


def test_a_worker_error_is_the_same_one_line_as_without_workers(tmp_path, monkeypatch, capsys, one_torch_thread):
    from bagtrain.cli import train_mv

    urls = write_tiny_shards(tmp_path / "shards", 5, per_shard=5)
    shard = tmp_path / "shards" / "train-000000.tar"
    shard.write_bytes(shard.read_bytes()[: int(shard.stat().st_size * 0.55)])
    args = _tiny_training(tmp_path / "run", urls, "train.max_steps=4", "data.shuffle=0")
    code, lines = run_main(monkeypatch, capsys, train_mv.main, *args)
    assert code == 1
    assert lines[-1].startswith(f"error: shard {shard} is truncated or corrupt after ") and len(lines[-1]) < 300
    # as a user runs it, with 4 workers: the same line, and the last one (no progress bar drawn after it)
    proc = subprocess.run([sys.executable, "-m", "bagtrain.cli.train_mv", *args, "data.num_workers=4"], cwd=REPO,
                          env={**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 1
    assert proc.stderr.rstrip("\n").splitlines()[-1] == lines[-1]


def test_unwrap_rebuilds_the_workers_exception_from_torchs_wrapper():
    from torch._utils import ExceptionWrapper

    from bagdata.shards.worker_errors import unwrap_worker_error

    try:
        try:
            raise KeyError("inner")
        except KeyError:
            raise OSError("disk gone: /x/y.tar\nsecond line") from None
    except OSError:
        wrapped = ExceptionWrapper(where="in DataLoader worker process 3")
    with pytest.raises(OSError) as caught:
        wrapped.reraise()
    assert "Original Traceback" in str(caught.value)
    plain = unwrap_worker_error(caught.value)
    assert type(plain) is OSError and str(plain) == "disk gone: /x/y.tar\nsecond line"
    assert unwrap_worker_error(ValueError("a plain error")) is None


# ------------------------------------------------------------------------------------------------
# matting sanity: a matte that found no background, a mask mostly off the body
# ------------------------------------------------------------------------------------------------
def _dress_files(tmp_path, image: Path) -> list[str]:
    from tiny_shards import tiny_sample

    tile = tmp_path / "tile.png"
    tile.write_bytes(_encoded(tiny_sample(0, 32).rgb, "PNG"))
    return ["views=files", f"views.path={tile}", f"image={image}", "body.seed=0", f"out_dir={tmp_path / 'out'}"]


def test_a_photo_without_a_plain_background_is_refused(tmp_path, monkeypatch, capsys):
    import numpy as np

    from bagtrain.cli import dress

    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[:64, :64] / 64.0
    photo = np.stack([xx, yy, 0.5 + 0.5 * np.sin(9 * xx * yy)], -1) * 200 + rng.integers(0, 50, (64, 64, 3))
    image = tmp_path / "photo.jpg"
    image.write_bytes(_encoded(np.clip(photo, 0, 255).astype(np.uint8), "JPEG"))
    code, lines = run_main(monkeypatch, capsys, dress.main, *_dress_files(tmp_path, image))
    assert code == 1
    assert lines[-1].startswith(f"error: image {image}: the background was not found: the matte covers ")
    assert "mask=FILE" in lines[-1] and "matting=external" in lines[-1]
    assert not (tmp_path / "out" / "asset.glb").exists()


def test_the_matte_checks_coverage_and_the_four_edges():
    import numpy as np

    from bagtrain.dress.matting import BackgroundMatting

    m = BackgroundMatting(max_coverage=0.6)
    white = np.ones((40, 40, 3), np.float32)
    frame = white.copy()
    frame[:, :4] = frame[:, -4:] = frame[:4] = frame[-4:] = 0.0  # a dark frame: 36 % covered, all round
    with pytest.raises(ValueError, match="touches all four edges"):
        m.matte(frame, (1.0, 1.0, 1.0), "framed")
    shirt = white.copy()
    shirt[5:35, 8:32] = (0.8, 0.1, 0.1)  # 45 % covered, no edge touched: a wearable
    assert (m.matte(shirt, (1.0, 1.0, 1.0), "shirt") > 0.5).mean() == pytest.approx(0.45)
    with pytest.raises(ValueError, match=r"covers 45% of the window \(matting.max_coverage=0.4\)"):
        BackgroundMatting(max_coverage=0.4).matte(shirt, (1.0, 1.0, 1.0), "shirt")


def test_a_mask_mostly_off_the_body_is_refused(tmp_path, monkeypatch, capsys):
    import numpy as np

    from bagtrain.cli import dress

    rgba = np.zeros((64, 64, 4), np.uint8)
    rgba[8:56, 32:62] = (40, 90, 200, 255)  # the right half of the window: a sliver of it on the body
    image = tmp_path / "off.png"
    image.write_bytes(_encoded(rgba, "PNG"))
    code, lines = run_main(monkeypatch, capsys, dress.main, *_dress_files(tmp_path, image))
    assert code == 1
    assert lines[-1].startswith(f"error: image {image}: only ") and "of its mask (alpha) lies on the body's front " \
        "silhouette (min_front_overlap=0.4)" in lines[-1] and "mask=FILE or matting=external" in lines[-1]


# ------------------------------------------------------------------------------------------------
# body.params JSON with a value of the wrong type
# ------------------------------------------------------------------------------------------------
SHAPE = "shape must be a list of {n} numbers ({labels}), got "


@pytest.mark.parametrize("body, message", [
    ({"model": "anny", "shape": None, "arm_lambda": 0.5}, SHAPE + "null"),
    ({"model": "anny", "shape": ["tall"], "arm_lambda": 0.5}, SHAPE + '["tall"]'),
    ({"model": "anny", "shape": "0.5", "arm_lambda": 0.5}, SHAPE + '"0.5"'),
    ({"body_model": "anny", "shape": None, "arm_lambda": 0.5}, SHAPE + "null"),
    ({"model": "anny", "shape": [0.5], "arm_lambda": None}, "arm_lambda must be a number in [0, 1]"),
    ({"model": None, "shape": [0.5], "arm_lambda": 0.5}, "model must be the body model's name (a string), got null"),
])
def test_body_params_with_a_value_of_the_wrong_type_name_it(tmp_path, monkeypatch, capsys, body, message):
    import json

    from hydra.utils import instantiate

    from bagtrain.cli import dress
    from conftest import compose

    model = instantiate(compose("dress").body.model)
    labels = ", ".join(list(model.shape_labels[:4]) + (["..."] if model.num_shape > 4 else []))
    path = tmp_path / "body.json"
    path.write_text(json.dumps(body))
    args = _dress_files(tmp_path, tmp_path / "tile.png")
    code, lines = run_main(monkeypatch, capsys, dress.main, *[a for a in args if a != "body.seed=0"],
                           f"body.params={path}")
    assert code == 1
    assert lines[-1].startswith(f"error: body file {path}: " + message.format(n=model.num_shape, labels=labels))


# ------------------------------------------------------------------------------------------------
# bag-eval with nothing scorable
# ------------------------------------------------------------------------------------------------
def _eval_split(root: Path, good: int, bad: int) -> tuple[Path, Path]:
    """A test shard of ``good + bad`` samples (a disc tile, a sphere) and a predictions folder: exact
    copies for the first ``good``, an odd-width frame and an empty mesh for the others."""
    import json

    import numpy as np
    import trimesh

    from bagdata import shards as S
    from tiny_shards import tiny_sample

    samples, preds = [], root / "preds"
    preds.mkdir(parents=True)
    for i in range(good + bad):
        key, frame = f"s{i:03d}", tiny_sample(i, 32, "test").rgb
        sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.3).apply_translation([0.0, 1.0, 0.0])
        samples.append({"__key__": key, "rgb.png": _encoded(frame, "PNG"), "asset.ply": sphere.export(file_type="ply"),
                        "body.ply": sphere.export(file_type="ply"),
                        "meta.json": json.dumps({"key": key, "format_version": 2}).encode()})
        if i < good:
            (preds / f"{key}.png").write_bytes(_encoded(frame, "PNG"))
            (preds / f"{key}.ply").write_bytes(sphere.export(file_type="ply"))
        else:
            (preds / f"{key}.png").write_bytes(_encoded(np.zeros((64, 65, 3), np.uint8), "PNG"))
            (preds / f"{key}.ply").write_bytes(b"")
    S.write_shard(root / "test-000000.tar", samples)
    return root / "test-000000.tar", preds


@pytest.mark.parametrize("good", [0, 1])
def test_bag_eval_with_nothing_scored_fails_and_says_where_the_list_is(tmp_path, monkeypatch, capsys, good):
    from bagdata.cli import evaluate

    shard, preds = _eval_split(tmp_path / "split", good, 2)
    out = tmp_path / "eval"
    code, lines = run_main(monkeypatch, capsys, evaluate.main, f"shards={shard}", f"predictions={preds}",
                           f"out_dir={out}", "lpips=alex_shift_tolerant", "evaluator.shape.num_points=500",
                           "evaluator.alignment=null", "num_threads=1")
    assert (out / "unscorable.csv").is_file() and (out / "metrics.csv").is_file()
    if good:
        assert code == 0, lines[-3:]
        return
    assert code == 1
    assert lines[-1] == (f"error: no prediction could be scored: 4 prediction files of 2 samples were unscorable "
                         f"(listed with the reason in {out / 'unscorable.csv'})")


def test_bag_eval_with_no_prediction_at_all_fails(tmp_path, monkeypatch, capsys):
    from bagdata.cli import evaluate

    shard, preds = _eval_split(tmp_path / "split", 0, 1)
    for f in preds.iterdir():
        f.unlink()
    code, lines = run_main(monkeypatch, capsys, evaluate.main, f"shards={shard}", f"predictions={preds}",
                           f"out_dir={tmp_path / 'eval'}", "lpips=alex_shift_tolerant", "evaluator.alignment=null")
    assert code == 1
    assert lines[-1].startswith(f"error: no prediction could be scored: predictions={preds} holds no prediction for "
                                f"any of the 1 test samples")


# ------------------------------------------------------------------------------------------------
# an SMPL-X model file with a broken kinematic tree or faces
# ------------------------------------------------------------------------------------------------
def _break(arrays: dict, what: str) -> None:
    import numpy as np

    if what == "parent_out_of_range":
        arrays["kintree_table"][0, 20] = 99
    elif what == "parent_after_child":
        arrays["kintree_table"][0, 4] = 7
    elif what == "face_index":
        arrays["f"][10, 1] = 20000
    elif what == "float_faces":
        arrays["f"] = arrays["f"].astype(np.float32)
    elif what == "nan_template":
        arrays["v_template"][3, 1] = np.nan


@pytest.mark.parametrize("what, message", [
    ("parent_out_of_range", "kintree_table is not a kinematic tree: joint 20 (left_wrist) has parent 99, expected "
                            "an earlier joint (0..19)"),
    ("parent_after_child", "kintree_table is not a kinematic tree: joint 4 (left_knee) has parent 7"),
    ("face_index", "f (the faces) indexes vertices 0..20000; the model has 10475 (0..10474): 1 indices are out"),
    ("float_faces", "f (the faces) holds float32 values, not integer vertex indices"),
    ("nan_template", "v_template holds 1 non-finite values"),
])
def test_a_broken_smplx_model_file_is_named_with_its_array(tmp_path, monkeypatch, capsys, what, message):
    import numpy as np

    from bagdata.cli import bodies
    from synthetic_smplx import make_synthetic_smplx

    path = make_synthetic_smplx(tmp_path / "smplx")
    with np.load(path) as z:
        arrays = {k: z[k].copy() for k in z.files}
    _break(arrays, what)
    np.savez(path, **arrays)
    code, lines = run_main(monkeypatch, capsys, bodies.main, "body=smplx", f"body.model.model_dir={tmp_path / 'smplx'}",
                           f"out_dir={tmp_path / 'out'}", "num_bodies=1")
    assert code == 1
    assert lines[-1].startswith(f"error: SMPL-X model file {path}: {message}"), lines[-1]


def test_an_asset_texture_of_another_format_is_refused_unopened(tmp_path, foreign_plugins):
    import numpy as np

    from bagdata.assets.texture import load_texture_image

    path = tmp_path / "skin.png"
    path.write_bytes(_encoded(np.zeros((8, 8, 3), np.uint8), "TIFF"))
    with pytest.raises(ValueError, match=f"{path}: cannot read texture image"):
        load_texture_image(path)
    assert foreign_plugins == []
