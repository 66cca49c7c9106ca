"""Benchmark of the dataset job: samples/s and bytes/sample, split into body, retarget, render, encode, write.

    python scripts/bench_build.py                       # 320 and 512 per view, built-in garments
    python scripts/bench_build.py --samples 100 --workers 2 --resolutions 320
    python scripts/bench_build.py --samples 100 --workers 2 --resolutions 320 --baseline 6dffe36

Part 1 runs one worker in this process (one torch thread, as in the job) and times each stage per
sample. Part 2 runs the whole ``bag-build`` job with ``--workers`` processes at each resolution and
reports end-to-end samples/s (start-up included: models, library, GL contexts, verification) and
the steady figure (samples / worker busy seconds per worker).

``--baseline REF`` measures another git revision in the same run: the revision is checked out with
``git worktree add`` into a temporary folder, and the same measurements run on it (its own
``bagdata`` through ``PYTHONPATH`` and its own ``conf/`` folder) in turns with the installed toolkit's
(the packaged configs), ``--rounds`` times
each; the best figure of each side is kept and each figure's ratio printed. Absolute figures on a
shared machine move by 1.5x from hour to hour: compare the ratios of one run. The two jobs build the
same plan, so their shards are compared too: the share of RGB pixels within 1/255, XYZ coverage and
the largest XYZ difference.

Goals (issue #26) are printed at the end: steady >= 12 samples/s with 2 workers at 320^2 per view,
end to end >= 10 samples/s on a 2,000-sample job (``--e2e-samples 2000`` measures it; otherwise the
figure of ``--samples`` and the projection start-up + 2000 / steady are shown), <= 0.35 MB per sample.
The GL renderer (``GL_RENDERER``) the workers ran on is printed: llvmpipe on CPU, the GPU's name
under EGL on a CUDA machine.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
GOAL_STEADY, GOAL_E2E, GOAL_E2E_SAMPLES, GOAL_MB = 12.0, 10.0, 2000, 0.35


def compose(overrides: list[str], repo: Path | None = None):
    """``build`` with ``overrides``: the packaged configs, or a baseline checkout's own ``conf/`` (``--baseline``)."""
    if repo is None:
        from bagdata.cli.app import compose_config

        return compose_config("build", overrides)
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    with initialize_config_dir(config_dir=str(repo / "conf"), version_base=None):
        return hydra_compose(config_name="build", overrides=overrides)


def gl_renderer_of(renderer) -> str:
    """The ``GL_RENDERER`` string of a RigRenderer's context (any revision: read through its context)."""
    if hasattr(renderer, "gl_renderer"):
        return renderer.gl_renderer()
    from OpenGL import GL

    platform = renderer._offscreen._platform
    platform.make_current()
    try:
        return GL.glGetString(GL.GL_RENDERER).decode()
    finally:
        platform.make_uncurrent()


def per_stage(resolution: int, samples: int, assets: str, extra: list[str], repo: Path | None) -> dict:
    """Time each stage of ``samples`` samples on one in-process worker."""
    import torch
    from hydra.utils import instantiate

    from bagdata.build.job import plan_tasks
    from bagdata.build.worker import STAGES

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = compose([f"out_dir={tmp}", f"num_samples={samples + 2}", f"samples_per_shard={samples + 2}",
                       f"render.resolution={resolution}", "test_fraction=0.0", f"assets={assets}", *extra], repo)
        tasks, _ = plan_tasks(cfg)
        worker = instantiate(cfg.worker)
        gl = gl_renderer_of(worker.renderer)
        plans = [p for t in tasks for p in t.samples]
        seconds = dict.fromkeys(STAGES, 0.0)
        for p in plans[:2]:  # warm-up: bindings, GL programs
            worker.make_sample(p, dict(seconds))
        size, t0, c0 = 0, time.perf_counter(), time.process_time()
        encoded = []
        for p in plans[2:]:
            files = worker.make_sample(p, seconds)
            size += sum(len(v) for k, v in files.items() if k != "__key__")
            encoded.append(files)
        t1, c1 = time.perf_counter(), time.process_time()
        from bagdata.shards import write_shard

        write_shard(Path(tmp) / "train-000000.tar", encoded)
        seconds["write"] = time.perf_counter() - t1
        worker.close()
    n = len(plans) - 2
    return {"ms": {k: 1000 * v / n for k, v in seconds.items()}, "samples_per_s": n / (t1 - t0 + seconds["write"]),
            "bytes": size / n, "gl_renderer": gl, "cpu_ms": 1000 * (c1 - c0) / n}


def end_to_end(resolution: int, samples: int, workers: int, assets: str, extra: list[str], repo: Path | None,
               out_dir: Path) -> dict:
    """Run the whole job into ``out_dir``; samples/s with and without start-up."""
    from bagdata.build.job import run

    cfg = compose([f"out_dir={out_dir}", f"num_samples={samples}",
                   f"samples_per_shard={max(1, samples // (4 * workers))}", f"render.resolution={resolution}",
                   f"num_workers={workers}", f"assets={assets}", "preview.samples=0", *extra], repo)
    t0 = time.perf_counter()
    summary = run(cfg)
    wall = time.perf_counter() - t0
    manifest = json.loads((out_dir / "manifest.json").read_text())
    busy = sum(manifest["seconds_per_stage"].values()) / workers  # worker seconds spent on samples
    return {"samples": summary.samples_built, "wall_s": wall, "samples_per_s": summary.samples_built / wall,
            "steady_samples_per_s": summary.samples_built / busy if busy else float("nan"),
            "startup_s": max(0.0, wall - busy), "bytes": manifest["bytes_per_sample"]}


def measure(args, repo: Path | None, keep: Path | None) -> dict:
    """Both parts at every resolution, in this process, on the ``bagdata`` importable here."""
    import bagdata

    out = {"bagdata": str(Path(bagdata.__file__).parent), "rows": {}}
    for res in args.resolutions:
        s = per_stage(res, args.samples, args.assets, args.set, repo)
        e2e_n = args.e2e_samples or args.samples
        with tempfile.TemporaryDirectory() as tmp:
            dest = (keep / f"r{res}") if keep is not None else Path(tmp)
            e = end_to_end(res, e2e_n, args.workers, args.assets, args.set, repo, dest)
        out["rows"][str(res)] = {"stage": s, "job": e}
    return out


def _figures(row: dict) -> dict:
    s, e = row["stage"], row["job"]
    return {"body": s["ms"]["body"], "retarget": s["ms"]["retarget"], "render": s["ms"]["render"],
            "encode": s["ms"]["encode"], "write": s["ms"]["write"], "1 worker": s["samples_per_s"],
            "cpu": s["cpu_ms"],
            "job e2e": e["samples_per_s"], "job steady": e["steady_samples_per_s"], "MB/sample": e["bytes"] / 1e6}


#: Figures where lower is better (times, bytes); the rest are rates.
_LOWER = ("body", "retarget", "render", "encode", "write", "cpu", "MB/sample")


def _best(runs: list[dict]) -> dict:
    """Per figure, the best of several rounds (the least disturbed by other load on the machine)."""
    keys = runs[0].keys()
    return {k: (min if k in _LOWER else max)(r[k] for r in runs) for k in keys}


def _fmt(f: dict) -> str:
    return (f"{f['body']:>6.0f}ms {f['retarget']:>6.0f}ms {f['render']:>6.0f}ms {f['encode']:>6.0f}ms "
            f"{f['write']:>5.0f}ms  {f['1 worker']:>6.2f}/s {f['cpu']:>6.0f}ms  {f['job e2e']:>6.2f}/s {f['job steady']:>8.2f}/s "
            f"{f['MB/sample']:>9.3f}")


def _ratio(new: dict, base: dict) -> str:
    """new/base for rates, base/new for times and bytes: > 1 is better everywhere."""
    r = {k: (base[k] / new[k] if k in _LOWER else new[k] / base[k]) if new[k] and base[k] else float("nan")
         for k in new}
    return (f"{r['body']:>7.2f}x {r['retarget']:>7.2f}x {r['render']:>7.2f}x {r['encode']:>7.2f}x "
            f"{r['write']:>6.2f}x  {r['1 worker']:>7.2f}x {r['cpu']:>7.2f}x  {r['job e2e']:>7.2f}x {r['job steady']:>9.2f}x "
            f"{r['MB/sample']:>9.2f}x")


def compare_shards(new_dir: Path, base_dir: Path) -> dict:
    """RGB within 1/255 and XYZ agreement between two builds of the same plan (same keys)."""
    import numpy as np
    from PIL import Image

    def members(d: Path) -> dict:
        out = {}
        for tar_path in sorted(d.glob("*.tar")):
            with tarfile.open(tar_path) as tar:
                for m in tar.getmembers():
                    if m.name.endswith(("rgb.png", "xyz.npz")):
                        out[m.name] = tar.extractfile(m).read()
        return out

    a, b = members(new_dir), members(base_dir)
    rgb_ok = rgb_all = xyz_cov_diff = xyz_cov = 0
    xyz_max = 0.0
    for name in sorted(set(a) & set(b)):
        if name.endswith("rgb.png"):
            x = np.asarray(Image.open(io.BytesIO(a[name]))).astype(np.int16)
            y = np.asarray(Image.open(io.BytesIO(b[name]))).astype(np.int16)
            rgb_ok += int((np.abs(x - y) <= 1).all(axis=-1).sum())
            rgb_all += x.shape[0] * x.shape[1]
        else:
            with np.load(io.BytesIO(a[name]), allow_pickle=False) as za, np.load(io.BytesIO(b[name]),
                                                                                  allow_pickle=False) as zb:
                x, y = za["xyz"].astype(np.int64), zb["xyz"].astype(np.int64)
            cx, cy = x[..., 3] > 0, y[..., 3] > 0
            xyz_cov_diff += int((cx != cy).sum())
            xyz_cov += int(cy.sum())
            both = cx & cy
            if both.any():
                xyz_max = max(xyz_max, float(np.abs(x[..., :3][both] - y[..., :3][both]).max() / 65535.0))
    return {"samples": len({n.split(".")[0] for n in set(a) & set(b)}), "rgb_within_1": rgb_ok / max(rgb_all, 1),
            "xyz_coverage_diff": xyz_cov_diff / max(xyz_cov, 1), "xyz_max_diff": xyz_max}


def _subprocess(args, repo: Path | None, keep: Path | None) -> dict:
    """:func:`measure` in a fresh interpreter whose ``bagdata`` and ``conf/`` are ``repo``'s (None: the installed
    toolkit's)."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "figures.json"
        cmd = [sys.executable, str(Path(__file__).resolve()), *(["--repo", str(repo)] if repo else []),
               "--json", str(out),
               "--samples", str(args.samples), "--workers", str(args.workers), "--assets", args.assets,
               "--resolutions", *map(str, args.resolutions)]
        if args.e2e_samples:
            cmd += ["--e2e-samples", str(args.e2e_samples)]
        if keep is not None:
            cmd += ["--keep", str(keep)]
        if args.set:
            cmd += ["--set", *args.set]
        env = dict(os.environ)
        if repo is not None:
            env["PYTHONPATH"] = os.pathsep.join([str(repo), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)
        subprocess.run(cmd, cwd=repo, env=env, check=True, stdout=subprocess.DEVNULL)
        return json.loads(out.read_text())


def _worktree(ref: str, where: Path) -> Path:
    path = where / "baseline"
    subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(path), ref], check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return path


def _goals(rows: dict, e2e_samples: int) -> None:
    row = rows.get("320")
    if row is None:
        print("goals: measured at 320^2 per view only (pass --resolutions 320)")
        return
    e = row["job"]
    steady, e2e, mb = e["steady_samples_per_s"], e["samples_per_s"], e["bytes"] / 1e6
    mark = lambda ok: "MET" if ok else "NOT MET"  # noqa: E731
    print(f"goal steady  >= {GOAL_STEADY:g}/s at 320^2, {row['workers']} workers: {steady:.2f}/s  "
          f"{mark(steady >= GOAL_STEADY)}")
    if e2e_samples >= GOAL_E2E_SAMPLES:
        print(f"goal end to end >= {GOAL_E2E:g}/s on {e2e_samples} samples: {e2e:.2f}/s  {mark(e2e >= GOAL_E2E)}")
    else:
        proj = GOAL_E2E_SAMPLES / (e["startup_s"] + GOAL_E2E_SAMPLES / steady)
        print(f"goal end to end >= {GOAL_E2E:g}/s on {GOAL_E2E_SAMPLES} samples: measured {e2e:.2f}/s on "
              f"{e2e_samples} samples (start-up {e['startup_s']:.1f} s); projected {proj:.2f}/s on "
              f"{GOAL_E2E_SAMPLES} (not measured: pass --e2e-samples {GOAL_E2E_SAMPLES})  "
              f"{mark(proj >= GOAL_E2E)} (projected)")
    print(f"goal bytes   <= {GOAL_MB:g} MB/sample: {mb:.3f}  {mark(mb <= GOAL_MB)}")


def _quiet_warp() -> None:
    """Warp's start-up and module-load lines and its native driver notice kept off this process's output (the
    table), as in every command; a baseline checkout without ``start_warp`` only raises the log threshold."""
    from bagdata.cli import app

    app.quiet_warp()
    if hasattr(app, "start_warp"):
        app.start_warp(report=False)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--resolutions", type=int, nargs="+", default=[320, 512])
    ap.add_argument("--samples", type=int, default=24, help="samples per measurement")
    ap.add_argument("--e2e-samples", type=int, default=0, help="samples of the end-to-end job (0: --samples)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--assets", default="builtin")
    ap.add_argument("--baseline", metavar="REF", default=None, help="git revision measured in the same run")
    ap.add_argument("--rounds", type=int, default=1, help="with --baseline: turns of each side (best kept)")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="extra bag-build overrides, e.g. render.shading=lambert")
    ap.add_argument("--repo", type=Path, default=None, help=argparse.SUPPRESS)  # internal: a baseline checkout
    ap.add_argument("--json", type=Path, default=None, help=argparse.SUPPRESS)  # internal: figures to this file
    ap.add_argument("--keep", type=Path, default=None, help=argparse.SUPPRESS)  # internal: keep the job's shards
    args = ap.parse_args(argv)
    _quiet_warp()
    if args.json is not None:  # a measuring subprocess
        result = measure(args, args.repo, args.keep)
        args.json.write_text(json.dumps(result))
        return
    e2e_n = args.e2e_samples or args.samples
    print(f"bench_build: {args.samples} samples per stage run, {e2e_n} per job, assets={args.assets}, "
          f"{args.workers} workers, overrides {args.set}, nproc {len(os.sched_getaffinity(0))}, "
          f"load average {os.getloadavg()[0]:.1f} (machine may be shared)", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        sides: dict[str, Path | None] = {"this": None}
        if args.baseline:
            sides[args.baseline] = _worktree(args.baseline, tmp)
        runs = {k: [] for k in sides}
        try:
            for r in range(args.rounds if args.baseline else 1):
                for name, repo in sides.items():
                    keep = tmp / f"shards-{'new' if name == 'this' else 'base'}-{r}"
                    t = time.perf_counter()
                    runs[name].append(_subprocess(args, repo, keep))
                    print(f"  round {r + 1}: {name} measured in {time.perf_counter() - t:.0f} s", flush=True)
            compared = {}
            if args.baseline:
                for res in args.resolutions:
                    compared[res] = compare_shards(tmp / "shards-new-0" / f"r{res}", tmp / "shards-base-0" / f"r{res}")
        finally:
            if args.baseline:
                subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(sides[args.baseline])],
                               check=False, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    print(f"GL renderer: {runs['this'][0]['rows'][str(args.resolutions[0])]['stage']['gl_renderer']}")
    head = (f"{'':>14} {'res':>4} {'body':>8} {'retarget':>8} {'render':>8} {'encode':>8} {'write':>7}  {'1 worker':>8} {'1w cpu':>8}"
            f"  {'job e2e':>8} {'job steady':>10} {'MB/sample':>9}")
    print(head)
    for res in args.resolutions:
        best = {name: _best([_figures(run["rows"][str(res)]) for run in rs]) for name, rs in runs.items()}
        for name, f in best.items():
            print(f"{name[:14]:>14} {res:>4} {_fmt(f)}")
        if args.baseline:
            print(f"{'ratio':>14} {res:>4} {_ratio(best['this'], best[args.baseline])}")
            c = compared[res]
            print(f"{'data':>14} {res:>4} same plan, {c['samples']} samples: RGB within 1/255 on "
                  f"{100 * c['rgb_within_1']:.3f} % of pixels; XYZ coverage differs on "
                  f"{100 * c['xyz_coverage_diff']:.4f} %"
                  f" of covered pixels, largest XYZ difference {c['xyz_max_diff']:.2e}")
    print("stage columns: ms per sample on one worker; 1 worker: its samples/s; 1w cpu: its CPU time per sample "
          "(all its threads, the renderer's too: the figure least moved by other load); job e2e: whole bag-build "
          "run incl. start-up; job steady: samples / (worker busy seconds / workers); ratio: > 1 is better")
    rows = {str(res): {**max(runs["this"], key=lambda r: r["rows"][str(res)]["job"]["steady_samples_per_s"])["rows"][
        str(res)], "workers": args.workers} for res in args.resolutions}
    _goals(rows, e2e_n)


if __name__ == "__main__":
    sys.exit(main())
