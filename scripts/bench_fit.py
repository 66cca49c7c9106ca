"""Benchmark the Sim(3) silhouette fit (and the visual hull) on real MakeHuman garments.

For each trial the garment is perturbed by a random similarity (scale x[0.7, 1.3], rotation up to
30 degrees about a random axis, shift up to 10 % of the body height) and fitted back to the
silhouettes of the unperturbed garment (exact ray-cast coverage, anti-aliased). Prints the whole
error distribution, the pass rate against the goals and the seconds per fit, and writes a
before/after picture (target silhouettes vs the mesh's, per view) under --out.

    python scripts/bench_fit.py --trials 40
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
import trimesh
from hydra.utils import instantiate
from tqdm import tqdm

from bagdata import conventions as C
from bagdata.assets import resolve_path
from bagdata.cli.app import compose_config
from bagdata.geometry import axis_angle_to_matrix, rotation_angle_deg
from bagtrain.fit.targets import coverage_masks, silhouette_iou

BODY_HEIGHT = 1.7  # metres; the shift goal is 10 % of it
GOALS = {"rot_deg": 0.5, "scale_pct": 0.5, "shift_mm": 2.0}


def load_garment(folder: Path, names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Raw MakeHuman .obj files (decimetres, Y up, facing +Z) -> one mesh in metres, soles near y = 0."""
    parts = []
    for name in names:
        path = folder / "clothes" / name / f"{name}.obj"
        if not path.is_file():
            sys.exit(f"garment file {path} not found (check --makehuman-dir and --garments)")
        parts.append(trimesh.load(path, force="mesh", process=False))
    mesh = trimesh.util.concatenate(parts)
    vertices = np.asarray(mesh.vertices) * 0.1
    vertices[:, 1] -= vertices[:, 1].min()
    return vertices, np.asarray(mesh.faces)


def perturbation(rng: np.random.Generator, max_shift: float):
    scale = rng.uniform(0.7, 1.3)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = rng.uniform(0.0, 30.0)
    rot = axis_angle_to_matrix(torch.tensor(axis * np.deg2rad(angle))).numpy()
    shift = rng.normal(size=3)
    shift *= rng.uniform(0.0, max_shift) / np.linalg.norm(shift)
    return scale, rot, shift, angle


def overlay(target: np.ndarray, mesh: np.ndarray) -> np.ndarray:
    """RGB picture: target only red, mesh only blue, both grey, neither white."""
    img = np.ones(target.shape + (3,))
    img[target & ~mesh] = (0.85, 0.1, 0.1)
    img[mesh & ~target] = (0.1, 0.3, 0.9)
    img[mesh & target] = (0.55, 0.55, 0.55)
    return img


def save_picture(path: Path, target: np.ndarray, before: list, after: list, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 4, figsize=(13, 7))
    for v in range(4):
        for row, (mask, label) in enumerate(((before[v], "before"), (after[v], "after"))):
            ax = axes[row, v]
            ax.imshow(overlay(target[v], mask))
            iou = (target[v] & mask).sum() / max(1, (target[v] | mask).sum())
            ax.set_title(f"{C.VIEW_NAMES[v]} {label}: IoU {iou:.4f}", fontsize=9)
            ax.axis("off")
    fig.suptitle(f"{title}\nred: target only, blue: mesh only, grey: both")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--makehuman-dir", type=Path, default=None,
                        help="the MakeHuman assets (default: assets.dir of the packaged assets/makehuman config)")
    parser.add_argument("--garments", default="male_casualsuit01,shoes01", help="comma-separated; default ~20k faces")
    parser.add_argument("--trials", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--resolution", type=int, default=256, help="pixels per view")
    parser.add_argument("--supersample", type=int, default=4, help="target anti-aliasing (sub-pixels per axis)")
    parser.add_argument("--hull", action="store_true", help="also time the visual hull and check its IoU")
    parser.add_argument("--out", type=Path, default=Path("out"))
    parser.add_argument("overrides", nargs="*", help="Hydra overrides of conf/fit.yaml, e.g. fitter.seed=1")
    args = parser.parse_args(argv)

    cfg = compose_config("fit", args.overrides)
    fitter = instantiate(cfg.fitter)
    folder = args.makehuman_dir or resolve_path(compose_config("assets/makehuman").assets.dir)
    vertices, faces = load_garment(folder, args.garments.split(","))
    t0 = time.perf_counter()
    masks = coverage_masks(vertices, faces, args.resolution, args.supersample)
    print(f"garment {args.garments}: {len(faces)} faces; targets {args.resolution}^2 x4 "
          f"(x{args.supersample} supersampled) in {time.perf_counter() - t0:.1f} s")
    print(f"torch threads in the fit: {fitter.num_threads}; load average at start {os.getloadavg()}")
    centre = vertices.mean(0)
    rng = np.random.default_rng(args.seed)
    fitter.fit(vertices, faces, masks)  # warm-up (imports, BVH, allocator), not counted

    rows, first = [], None
    for i in tqdm(range(args.trials), desc="fits"):
        scale, rot, shift, angle = perturbation(rng, 0.1 * BODY_HEIGHT)
        perturbed = scale * (vertices - centre) @ rot.T + centre + shift
        cpu = time.process_time()
        res = fitter.fit(perturbed, faces, masks)
        cpu = time.process_time() - cpu
        back = res.apply(perturbed)
        rot_err = float(rotation_angle_deg(torch.tensor(res.rotation @ rot), torch.eye(3, dtype=torch.float64)))
        rows.append(dict(
            scale=scale, angle=angle, shift=np.linalg.norm(shift), rot_deg=rot_err,
            scale_pct=100 * abs(res.scale * scale - 1.0), shift_mm=1000 * np.linalg.norm(back.mean(0) - centre),
            rms_mm=1000 * np.sqrt(((back - vertices) ** 2).sum(1).mean()), iou=min(res.view_iou),
            seconds=res.seconds, cpu_seconds=cpu, yaw=res.yaw_init_deg,
        ))
        if first is None:
            first = (perturbed, back)

    print(f"\n{'trial':>5} {'s':>5} {'angle':>6} {'|d| m':>6} | {'rot deg':>8} {'scale %':>8} {'shift mm':>9} "
          f"{'rms mm':>7} {'min IoU':>8} {'sec':>5} {'cpu s':>5}")
    for i, r in enumerate(rows):
        print(f"{i:5d} {r['scale']:5.2f} {r['angle']:6.1f} {r['shift']:6.3f} | {r['rot_deg']:8.3f} "
              f"{r['scale_pct']:8.3f} {r['shift_mm']:9.2f} {r['rms_mm']:7.2f} {r['iou']:8.4f} {r['seconds']:5.2f} "
              f"{r['cpu_seconds']:5.2f}")
    print("\ndistribution     min      p50      p90      p95      max     goal")
    for key, goal in GOALS.items():
        vals = np.array([r[key] for r in rows])
        q = np.percentile(vals, [0, 50, 90, 95, 100])
        print(f"{key:10s} " + " ".join(f"{x:8.3f}" for x in q) + f" {goal:8.2f}")
    for key in ("rms_mm", "iou", "seconds", "cpu_seconds"):
        vals = np.array([r[key] for r in rows])
        print(f"{key:10s} " + " ".join(f"{x:8.3f}" for x in np.percentile(vals, [0, 50, 90, 95, 100])))
    ok = [all(r[k] <= g for k, g in GOALS.items()) for r in rows]
    print(f"\nall three goals met in {sum(ok)}/{len(ok)} trials ({100 * np.mean(ok):.1f} %; goal >= 95 %)")
    secs = np.array([r["seconds"] for r in rows])
    cpus = np.array([r["cpu_seconds"] for r in rows])
    print(f"seconds per fit (wall): median {np.median(secs):.2f}, mean {secs.mean():.2f}, max {secs.max():.2f}; "
          f"CPU seconds: median {np.median(cpus):.2f}, max {cpus.max():.2f} (goal <= 5 s on 2 cores; this machine "
          f"is shared, load average now {os.getloadavg()}: wall time includes waiting for a core)")

    args.out.mkdir(parents=True, exist_ok=True)
    perturbed, back = first
    target = masks > 0.5
    before = [cast_mask(perturbed, faces, v, args.resolution) for v in range(4)]
    after = [cast_mask(back, faces, v, args.resolution) for v in range(4)]
    picture = args.out / "bench_fit_before_after.png"
    save_picture(picture, target, before, after, f"Sim(3) fit, trial 0 ({args.garments}, {len(faces)} faces)")
    print(f"picture: {picture}")

    if args.hull:
        from bagtrain.recon.visual_hull import VisualHull

        views = np.ones((4, args.resolution, args.resolution, 4), dtype=np.float32)
        views[..., 3] = target
        t0 = time.perf_counter()
        hull = instantiate(cfg.recon)
        if not isinstance(hull, VisualHull):  # recon=... names another back-end: the configured hull's defaults
            hull = VisualHull()
        mesh = hull.reconstruct(views)
        iou = silhouette_iou(mesh.vertices, mesh.faces, target)
        print(f"visual hull: {len(mesh.faces)} faces in {time.perf_counter() - t0:.1f} s; "
              f"IoU per view {np.round(iou, 4).tolist()} (goal >= 0.99)")


def cast_mask(vertices, faces, view, resolution):
    from bagdata.render.raycast import cast_view

    return cast_view(vertices, faces, view, resolution).mask


if __name__ == "__main__":
    main()
