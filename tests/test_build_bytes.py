"""bag-build's bytes: two runs of one config (in process, and on two spawned workers with two llvmpipe
rasteriser threads each instead of none: ``gl_threads`` is not part of the data) write
byte-identical shards, and the worker's per-body sharing (XYZ tile, ``xyz.npz``, signed distance,
body PLY made once for the samples of one body) gives the bytes of a worker that shares nothing."""

from __future__ import annotations

from pathlib import Path

from hydra.utils import instantiate

from bagdata.build.job import plan_tasks, run
from bagdata.build.worker import STAGES
from conftest import compose

RES = 48
OVERRIDES = ["num_samples=6", "samples_per_body=3", "samples_per_shard=2", f"render.resolution={RES}", "seed=7",
             "preview.samples=0", "test_fraction=0.5"]


def _shards(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(out.glob("*.tar"))}


def test_two_runs_write_byte_identical_shards(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    run(compose("build", [f"out_dir={a}", "num_workers=1", *OVERRIDES]))
    run(compose("build", [f"out_dir={b}", "num_workers=2", "gl_threads=2", *OVERRIDES]))
    first, second = _shards(a), _shards(b)
    assert len(first) == 4 and {n.split("-")[0] for n in first} == {"train", "test"}
    assert first.keys() == second.keys()
    for name in first:
        assert first[name] == second[name], name


def test_shared_body_work_gives_the_bytes_of_a_fresh_worker(tmp_path):
    cfg = compose("build", [f"out_dir={tmp_path}", *OVERRIDES])
    tasks, library = plan_tasks(cfg)
    plans = [p for t in tasks for p in t.samples]
    assert len({p.body_index for p in plans}) < len(plans)  # some samples share a body
    worker = instantiate(cfg.worker, library=library)
    try:
        # consecutive samples of a body share its work
        shared = [worker.make_sample(p, dict.fromkeys(STAGES, 0.0)) for p in plans]
        fresh = []
        for p in plans:
            worker._shared = None  # nothing kept from the sample before
            fresh.append(worker.make_sample(p, dict.fromkeys(STAGES, 0.0)))
    finally:
        worker.close()
    for s, f in zip(shared, fresh):
        assert s.keys() == f.keys() and all(s[k] == f[k] for k in s), s["__key__"]
    assert any("body.ply" in s for s in shared)
