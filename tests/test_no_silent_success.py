"""No silent success on garbage (issue #31): each bad input ends its command, run through the command's
``main()`` as a user runs it, with exit status 1 and one ``error:`` line naming what is wrong."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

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
        "train.checkpoint_limit=20", "train.max_bad_steps=2"))
    assert code == 1, err[-5:]
    line = err[-1]
    assert line.startswith("error: training diverged at step ") and "loss nan" in line, line
    assert "train.max_bad_steps=2" in line and "train.lr" in line
    assert sum("step skipped (" in ln for ln in err) == 2  # two warnings, then the stop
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
    with pytest.raises(NonFiniteTraining, match=r"at step 3: loss inf, .*train.max_bad_steps=2"):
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
