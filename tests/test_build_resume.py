"""bag-build killed with SIGKILL at a random moment and rerun gives the uninterrupted run's shards,
byte for byte; the Ray backend (a local instance) gives them too."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time

import pytest

from bagdata import shards as S
from bagdata.build.job import run
from conftest import REPO, compose

ARGS = ["num_samples=20", "samples_per_body=2", "samples_per_shard=2", "render.resolution=32", "seed=11",
        "test_fraction=0.2", "preview.samples=1", "preview.resolution=32"]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("reference")
    run(compose("build", [f"out_dir={out}", "num_workers=1"] + ARGS))
    return out


def _tars(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.glob("*.tar"))}


def _command(out, *extra):
    return [sys.executable, "-m", "bagdata.cli.build", f"out_dir={out}", *ARGS, *extra]


def _same_as_reference(out, reference):
    assert not list(out.rglob("*.tmp-*")), "a temporary (partial) file was left"
    got, want = _tars(out), _tars(reference)
    assert sorted(got) == sorted(want)
    for name in want:
        assert got[name] == want[name], f"{name} differs from the uninterrupted run"
    keys = [r["__key__"] for p in sorted(out.glob("*.tar")) for r in S.read_shard(p)]
    assert len(keys) == len(set(keys)) == json.loads((reference / "manifest.json").read_text())["num_samples"]
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["complete"] and manifest["num_samples"] == len(keys)


def test_sigkill_then_rerun_equals_uninterrupted_run(reference, tmp_path):
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "PYOPENGL_PLATFORM": "egl"}
    rng = random.Random()
    n_shards = len(_tars(reference))
    after = rng.randint(0, n_shards - 4)  # kill once this many shards exist, plus a random fraction of a second
    moment = rng.uniform(0.0, 0.3)
    proc = subprocess.Popen(_command(tmp_path, "num_workers=2"), cwd=REPO, env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        started = list(tmp_path.glob("logs/*.json")) or list(tmp_path.glob("*.tar.tmp-*"))
        if started and len(list(tmp_path.glob("*.tar"))) >= after:
            break
        time.sleep(0.02)
    time.sleep(moment)
    assert proc.poll() is None, "the job ended before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)  # the whole job, workers included (as a scheduler would)
    proc.wait(timeout=60)
    done_before = sorted(p.name for p in tmp_path.glob("*.tar"))
    assert len(done_before) < n_shards
    rerun = subprocess.run(_command(tmp_path, "num_workers=2"), cwd=REPO, env=env, capture_output=True, text=True,
                           timeout=400)
    assert rerun.returncode == 0, rerun.stderr[-3000:]
    _same_as_reference(tmp_path, reference)
    print(f"killed {moment:.2f} s after {after} shards existed; {len(done_before)} of {n_shards} done before the kill")


def test_ray_backend_on_a_local_instance(reference, tmp_path):
    pytest.importorskip("ray")
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "PYOPENGL_PLATFORM": "egl", "RAY_AUTH_MODE": "disabled"}
    result = subprocess.run(_command(tmp_path, "distributor=ray", "num_workers=2", "ray.num_cpus=2"), cwd=REPO,
                            env=env, capture_output=True, text=True, timeout=400)
    assert result.returncode == 0, result.stderr[-3000:]
    _same_as_reference(tmp_path, reference)


def test_job_array_shares_compose_the_whole_dataset(reference, tmp_path):
    for i in range(2):  # two array tasks, one after the other, into one folder
        run(compose("build", [f"out_dir={tmp_path}", "num_workers=1", f"job.index={i}", "job.count=2"] + ARGS))
    _same_as_reference(tmp_path, reference)


def test_damaged_shards_are_rebuilt_to_the_same_bytes(reference, tmp_path):
    import shutil

    from bagdata.shards import record as R
    from bagdata.shards.record import log_path

    out = tmp_path / "out"
    shutil.copytree(reference, out)
    names = sorted(_tars(reference))
    digest = json.loads((out / "build.json").read_text())["digest"]
    truncated, empty, no_log, foreign = (out / n for n in names[:4])
    truncated.write_bytes(truncated.read_bytes()[: truncated.stat().st_size // 2])
    empty.write_bytes(b"")
    log_path(out, no_log.name).unlink()
    entry = json.loads(log_path(out, foreign.name).read_text())
    log_path(out, foreign.name).write_text(json.dumps({**entry, "config_digest": "0" * 20}))
    reasons = {p.name: R.verify_shard(out, p.name, digest) for p in (truncated, empty, no_log, foreign)}
    assert all(reasons.values()), reasons
    assert all(R.verify_shard(out, n, digest) is None for n in names[4:])
    summary = run(compose("build", [f"out_dir={out}", "num_workers=1"] + ARGS))
    assert summary.shards_built == 4 and summary.shards_skipped == len(names) - 4
    _same_as_reference(out, reference)
