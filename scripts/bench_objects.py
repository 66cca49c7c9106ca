"""Benchmark of the object job (``bag-build task=objects``) against the wearable job, same machine, same run.

    python scripts/bench_objects.py                         # 320^2 per view, 2 workers, demo meshes
    python scripts/bench_objects.py --samples 48 --workers 2 --resolution 320 --repeats 2 --set render.shading=lambert

Part 1 times one object worker in this process (one torch thread, as in the job): load (read the
file, colours, normalise), render, encode, per sample. Part 2 runs both whole jobs with ``--workers``
processes - the objects (the demo meshes of the pyvista wheel, turned by random yaws so that every
sample is a new render: ``source.samples_per_object``) and the default wearable build (anny + built-in
garments) - and prints end-to-end samples/s with and without start-up, and bytes per sample.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path


def compose(overrides: list[str]):
    """The packaged ``build`` config with ``overrides``."""
    from bagdata.cli.app import compose_config

    return compose_config("build", overrides)


def _object_overrides(tmp: str, samples: int, meshes: str) -> list[str]:
    per_object = math.ceil(samples / 5)  # the demo collection has 5 objects
    return ["task=objects", f"meshes.folder={meshes}", f"num_samples={samples}", "source.random_yaw=true",
            f"source.samples_per_object={per_object}", "test_fraction=0", f"out_dir={tmp}"]


def per_stage(resolution: int, samples: int, meshes: str, extra: list[str]) -> dict:
    """Time each stage of ``samples`` object samples on one in-process worker."""
    import torch
    from hydra.utils import instantiate

    from bagdata.build.job import plan_tasks

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = compose(_object_overrides(tmp, samples + 2, meshes) + [f"render.resolution={resolution}",
                                                                     f"samples_per_shard={samples + 2}", *extra])
        tasks, _ = plan_tasks(cfg)
        worker = instantiate(cfg.worker)
        plans = [p for t in tasks for p in t.samples]
        for p in plans[:2]:  # warm-up: GL programs
            worker.make_sample(p, {})
        seconds, size, t0 = {}, 0, time.perf_counter()
        for p in plans[2:]:
            files = worker.make_sample(p, seconds)
            size += sum(len(v) for k, v in files.items() if k != "__key__")
        t1 = time.perf_counter()
        worker.close()
    n = len(plans) - 2
    return {"ms": {k: 1000 * v / n for k, v in seconds.items()}, "samples_per_s": n / (t1 - t0), "bytes": size / n}


def end_to_end(overrides: list[str], samples: int, workers: int) -> dict:
    """Run one whole bag-build job; samples/s with and without start-up."""
    from bagdata.build.job import run

    cfg = compose(overrides + [f"samples_per_shard={max(1, samples // (4 * workers))}", f"num_workers={workers}",
                               "preview.samples=0"])
    t0 = time.perf_counter()
    summary = run(cfg)
    wall = time.perf_counter() - t0
    manifest = json.loads((Path(cfg.out_dir) / "manifest.json").read_text())
    busy = sum(manifest["seconds_per_stage"].values()) / workers
    return {"samples": summary.samples_built, "wall_s": wall, "samples_per_s": summary.samples_built / wall,
            "steady": summary.samples_built / busy if busy else float("nan"), "bytes": manifest["bytes_per_sample"]}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--resolution", type=int, default=320)
    ap.add_argument("--samples", type=int, default=40, help="samples per job")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=1, help="runs of each job, alternated")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="extra overrides for both jobs")
    args = ap.parse_args(argv)
    res = [f"render.resolution={args.resolution}", *args.set]
    print(f"bench_objects: {args.samples} samples per job at {args.resolution}^2/view, {args.workers} workers, "
          f"overrides {args.set} (machine may be shared)", flush=True)
    with tempfile.TemporaryDirectory() as meshes:
        s = per_stage(args.resolution, min(args.samples, 20), meshes, args.set)
        print("object worker, ms per sample: " + ", ".join(f"{k} {v:.0f}" for k, v in s["ms"].items())
              + f"; {s['samples_per_s']:.2f} samples/s on 1 worker", flush=True)
        rows = []
        for _ in range(args.repeats):  # alternated, so a change of machine load hits both jobs alike
            with tempfile.TemporaryDirectory() as tmp:
                rows.append(("objects", end_to_end(_object_overrides(tmp, args.samples, meshes) + res, args.samples,
                                                   args.workers)))
            with tempfile.TemporaryDirectory() as tmp:
                rows.append(("wearables", end_to_end([f"out_dir={tmp}", f"num_samples={args.samples}", *res],
                                                     args.samples, args.workers)))
    print(f"{'job':>10} {'samples':>7} {'wall s':>7} {'e2e /s':>7} {'steady /s':>9} {'MB/sample':>9}")
    for name, e in rows:
        print(f"{name:>10} {e['samples']:>7} {e['wall_s']:>7.1f} {e['samples_per_s']:>7.2f} {e['steady']:>9.2f} "
              f"{e['bytes'] / 1e6:>9.3f}")
    print("e2e: samples / wall time of the whole bag-build run (start-up included); steady: samples / (worker busy "
          "seconds / workers)")


if __name__ == "__main__":
    sys.exit(main())
