"""One clear line per bad input: the console commands, run as a user runs them, end with one
``error: ...`` line on stderr that names the key or file and what is expected, and exit non-zero."""

from __future__ import annotations

import io
import os
import subprocess
import sys
import tarfile

import numpy as np
import pytest
from PIL import Image

from conftest import REPO

ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "PYOPENGL_PLATFORM": "egl"}
SMALL = ["num_samples=4", "samples_per_body=2", "samples_per_shard=2", "render.resolution=32", "num_workers=1",
         "preview.samples=1", "preview.resolution=32", "test_fraction=0"]
INSIDE = ("assets.library.builtin.garments=[{name: inner, category: top, z_depth: 40, shell: helper-tights, "
          "min_weight: 0.5, offset: -0.03, joints: [spine01, spine02]}]")


def last_error(module: str, *args: str, timeout: int = 300) -> str:
    proc = subprocess.run([sys.executable, "-m", module, *args], cwd=REPO, env=ENV, capture_output=True, text=True,
                          timeout=timeout)
    assert proc.returncode != 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert lines, "no error message"
    return lines[-1]


BAD_BUILD_KEYS = [
    ("num_samples=abc", "num_samples='abc': expected an integer >= 1"),
    ("num_samples=2.5", "num_samples=2.5: expected an integer >= 1"),
    ("render.resolution=100000", "render.resolution=100000: expected an integer in [8, 4096] (pixels per view;"),
    ("render.cond_resolution=0", "render.cond_resolution=0: expected an integer in [8, 4096] or null"),
    ("test_fraction=1.5", "test_fraction=1.5: expected a number in [0.0, 1.0)"),
    ("seed=-1", "seed=-1: expected an integer >= 0"),
    ("job.index=3", "job.index=3: expected an integer in [0, 0]"),
    ("distributor=slurm", "distributor='slurm': expected one of local, ray"),
    ("samples_per_shard=0", "samples_per_shard=0: expected an integer >= 1"),
    ("max_failure_fraction=2", "max_failure_fraction=2: expected a number in [0.0, 1.0]"),
    ("check_quality=maybe", "check_quality='maybe': expected true or false"),
]


@pytest.mark.parametrize("override, expected", BAD_BUILD_KEYS)
def test_build_config_checks_name_the_key(override, expected):
    from bagdata.build.job import check_config
    from conftest import compose

    with pytest.raises(ValueError) as err:
        check_config(compose("build", [override]))
    assert str(err.value).startswith(expected)


@pytest.mark.parametrize("override, expected", [BAD_BUILD_KEYS[0], BAD_BUILD_KEYS[2]])
def test_bag_build_prints_the_bad_key_as_its_last_line(tmp_path, override, expected):
    assert last_error("bagdata.cli.build", f"out_dir={tmp_path}", override).startswith(f"error: {expected}")


def test_bag_build_all_failing_then_another_seed(tmp_path):
    line = last_error("bagdata.cli.build", f"out_dir={tmp_path}", INSIDE, "max_inside_fraction=0.05", *SMALL)
    assert line.startswith("error: 4 of 4 samples of this job failed (100%, max_failure_fraction=0.25); most common")
    assert "inside the body" in line and str(tmp_path / "manifest.json") in line
    line = last_error("bagdata.cli.build", f"out_dir={tmp_path}", INSIDE, "max_inside_fraction=0.05", "seed=7", *SMALL)
    assert line == (f"error: out_dir={tmp_path} holds a build made with another config (seed: 0 -> 7); pass "
                    f"overwrite=true to delete it and build this one there, or choose another out_dir")


def test_zero_byte_smplx_file_names_the_path(tmp_path):
    (tmp_path / "SMPLX_NEUTRAL.npz").write_bytes(b"")
    line = last_error("bagdata.cli.bodies", "body=smplx", f"body.model.model_dir={tmp_path}", f"out_dir={tmp_path}/o")
    assert line.startswith("error: ") and f"SMPL-X model file {tmp_path}/SMPLX_NEUTRAL.npz is empty (0 bytes)" in line


def test_bag_bodies_count(tmp_path):
    assert last_error("bagdata.cli.bodies", "num_bodies=many", f"out_dir={tmp_path}") == \
        "error: num_bodies='many': expected an integer >= 1"


def _png(a):
    buf = io.BytesIO()
    Image.fromarray(a).save(buf, format="PNG")
    return buf.getvalue()


def test_bag_eval_refuses_a_key_with_a_path_and_pipe_urls(tmp_path):
    shard = tmp_path / "test-000000.tar"
    with tarfile.open(shard, "w", format=tarfile.USTAR_FORMAT) as tar:
        data = _png(np.zeros((8, 8, 4), np.uint8))
        info = tarfile.TarInfo("../../outside.rgb.png")
        info.size = len(data)
        tar.addfile(info, io.BytesIO(data))
    preds = tmp_path / "preds"
    preds.mkdir()
    line = last_error("bagdata.cli.evaluate", f"shards={shard}", f"predictions={preds}", f"out_dir={tmp_path}/e")
    assert line == (f"error: shard {shard} holds a bad sample after 0 samples: sample key '../../outside' is not a "
                    f"plain name (no path separators, '..', absolute paths or control characters)")
    marker = tmp_path / "ran"
    line = last_error("bagdata.cli.evaluate", f"shards='pipe:touch {marker}'", f"predictions={preds}",
                      f"out_dir={tmp_path}/e")
    assert line.startswith(f"error: shard URL 'pipe:touch {marker}' runs a shell command") and not marker.exists()
    assert last_error("bagdata.cli.evaluate", f"shards={shard}", f"predictions={preds}", "max_samples=abc",
                      f"out_dir={tmp_path}/e") == "error: max_samples='abc': expected an integer >= 1 or null"
