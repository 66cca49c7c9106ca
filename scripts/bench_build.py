"""Benchmark of the dataset job: samples/s and bytes/sample, split into body, retarget, render, encode, write.

    python scripts/bench_build.py                       # 320 and 512 per view, built-in garments
    python scripts/bench_build.py --samples 40 --workers 2 --resolutions 320

Part 1 runs one worker in this process (one torch thread, as in the job) and times each stage per
sample. Part 2 runs the whole ``bag-build`` job with ``--workers`` processes at each resolution and
reports end-to-end samples/s, with and without the start-up (model, library and GL context per
worker). Goal: >= 5 samples/s end to end at 320^2/view on 2 cores, <= 1.5 MB per sample.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def compose(overrides: list[str]):
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base=None):
        return hydra_compose(config_name="build", overrides=overrides)


def per_stage(resolution: int, samples: int, assets: str, extra: list[str]) -> dict:
    """Time each stage of ``samples`` samples on one in-process worker."""
    import torch
    from hydra.utils import instantiate

    from bagdata.build.job import plan_tasks
    from bagdata.build.worker import STAGES

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = compose([f"out_dir={tmp}", f"num_samples={samples + 2}", f"samples_per_shard={samples + 2}",
                       f"render.resolution={resolution}", "test_fraction=0.0", f"assets={assets}", *extra])
        tasks, _ = plan_tasks(cfg)
        worker = instantiate(cfg.worker)
        plans = [p for t in tasks for p in t.samples]
        seconds = dict.fromkeys(STAGES, 0.0)
        for p in plans[:2]:  # warm-up: bindings, GL programs
            worker.make_sample(p, dict(seconds))
        size, t0 = 0, time.perf_counter()
        encoded = []
        for p in plans[2:]:
            files = worker.make_sample(p, seconds)
            size += sum(len(v) for k, v in files.items() if k != "__key__")
            encoded.append(files)
        t1 = time.perf_counter()
        from bagdata.shards import write_shard

        write_shard(Path(tmp) / "train-000000.tar", encoded)
        seconds["write"] = time.perf_counter() - t1
        worker.close()
    n = len(plans) - 2
    return {"ms": {k: 1000 * v / n for k, v in seconds.items()}, "samples_per_s": n / (t1 - t0 + seconds["write"]),
            "bytes": size / n}


def end_to_end(resolution: int, samples: int, workers: int, assets: str, extra: list[str]) -> dict:
    """Run the whole job; samples/s with and without start-up."""
    from bagdata.build.job import run

    with tempfile.TemporaryDirectory() as tmp:
        cfg = compose([f"out_dir={tmp}", f"num_samples={samples}", f"samples_per_shard={max(1, samples // (4 * workers))}",
                       f"render.resolution={resolution}", f"num_workers={workers}", f"assets={assets}",
                       "preview.samples=0", *extra])
        t0 = time.perf_counter()
        summary = run(cfg)
        wall = time.perf_counter() - t0
        manifest = json.loads((Path(tmp) / "manifest.json").read_text())
    busy = sum(manifest["seconds_per_stage"].values()) / workers  # worker seconds spent on samples
    return {"samples": summary.samples_built, "wall_s": wall, "samples_per_s": summary.samples_built / wall,
            "steady_samples_per_s": summary.samples_built / busy if busy else float("nan"),
            "bytes": manifest["bytes_per_sample"]}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--resolutions", type=int, nargs="+", default=[320, 512])
    ap.add_argument("--samples", type=int, default=24, help="samples per measurement")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--assets", default="builtin")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="extra bag-build overrides, e.g. render.shading=lambert")
    args = ap.parse_args(argv)
    print(f"bench_build: {args.samples} samples, assets={args.assets}, {args.workers} workers, overrides {args.set} "
          "(machine may be shared)")
    print(f"{'res/view':>8} {'body':>7} {'retgt':>7} {'render':>7} {'encode':>7} {'write':>7}  {'1 worker':>9}"
          f"  {'job e2e':>8} {'job steady':>10} {'MB/sample':>9}")
    for res in args.resolutions:
        s = per_stage(res, args.samples, args.assets, args.set)
        e = end_to_end(res, args.samples, args.workers, args.assets, args.set)
        ms = s["ms"]
        print(f"{res:>8} {ms['body']:>6.0f}ms {ms['retarget']:>5.0f}ms {ms['render']:>5.0f}ms {ms['encode']:>5.0f}ms "
              f"{ms['write']:>5.0f}ms  {s['samples_per_s']:>6.2f}/s  {e['samples_per_s']:>6.2f}/s {e['steady_samples_per_s']:>8.2f}/s"
              f" {e['bytes'] / 1e6:>9.3f}", flush=True)
    print("stage columns: ms per sample on one worker; 1 worker: its samples/s; job e2e: whole bag-build run incl. "
          "start-up; job steady: samples / (worker busy seconds / workers)")


if __name__ == "__main__":
    sys.exit(main())
