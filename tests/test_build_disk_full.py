"""bag-build on a full disk: a write in the shard writer that raises ENOSPC ends the build with one error line
naming the shard and out_dir and what to do; only verified shards are left; the rerun completes."""

from __future__ import annotations

import errno
import os
import subprocess
import sys

import pytest

from bagdata.build.distribute import DiskFull
from bagdata.build.job import run
from bagdata.cli.app import error_line
from bagdata.shards import format as shard_format
from bagdata.shards import record as R
from conftest import compose

ARGS = ["num_samples=4", "samples_per_body=1", "samples_per_shard=1", "render.resolution=32", "seed=5",
        "test_fraction=0.0", "preview.samples=0", "num_workers=1"]
FULL = "train-000002.tar"


def _fill_disk_at(monkeypatch, shard: str) -> None:
    """The shard writer's second member of ``shard`` raises ENOSPC (the first is already in the temporary)."""
    real, seen = shard_format._add_member, []

    def add(tar, name, data):
        if f"{shard}.tmp-" in str(tar.fileobj.name):
            seen.append(name)
            if len(seen) == 2:
                raise OSError(errno.ENOSPC, "No space left on device")
        return real(tar, name, data)

    monkeypatch.setattr(shard_format, "_add_member", add)


def test_full_disk_keeps_the_verified_shards_and_the_rerun_completes(tmp_path, monkeypatch):
    out = tmp_path / "build"
    cfg = compose("build", [f"out_dir={out}", *ARGS])
    _fill_disk_at(monkeypatch, FULL)
    with pytest.raises(DiskFull) as full:
        run(cfg)
    line = error_line(full.value)
    assert "\n" not in line and line.startswith("error: no space left on the device writing train-000002.tar")
    assert f"out_dir={out}" in line and "2 of 4 shards written and verified, kept" in line
    assert "rerun the same command" in line
    assert not list(out.rglob("*.tmp-*"))  # the interrupted shard's temporary is gone
    digest = R.read_record(out)["digest"]
    assert sorted(p.name for p in out.glob("*.tar")) == ["train-000000.tar", "train-000001.tar"]
    assert all(R.verify_shard(out, p.name, digest) is None for p in out.glob("*.tar"))
    monkeypatch.undo()  # space freed
    again = run(cfg)
    assert (again.shards_built, again.shards_skipped) == (2, 2)
    assert all(R.verify_shard(out, f"train-{i:06d}.tar", digest) is None for i in range(4))


def test_spawned_workers_stop_on_a_full_disk(tmp_path):
    """Two worker processes: the one that meets the full disk reports it, the build stops with the same line."""
    script = ("import errno\n"
              "from bagdata.shards import format as F\n"
              "real = F._add_member\n"
              "def add(tar, name, data):\n"
              f"    if '{FULL}.tmp-' in str(tar.fileobj.name): raise OSError(errno.ENOSPC, 'No space left on device')\n"
              "    return real(tar, name, data)\n"
              "F._add_member = add\n")
    # the spawned workers import the patch through a sitecustomize on their path
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(script)
    out = tmp_path / "build"
    env = {"PYTHONPATH": str(site), "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "PYOPENGL_PLATFORM": "egl"}
    proc = subprocess.run([sys.executable, "-m", "bagdata.cli.build", f"out_dir={out}", *ARGS[:-1], "num_workers=2",
                           f"hydra.run.dir={tmp_path / 'hydra'}"], cwd=tmp_path, env={**os.environ, **env},
                          capture_output=True, text=True, timeout=600)
    last = proc.stderr.strip().splitlines()[-1]
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert last.startswith(f"error: no space left on the device writing {FULL}"), proc.stderr[-2000:]
    assert not list(out.rglob("*.tmp-*")) and not (out / FULL).exists()
