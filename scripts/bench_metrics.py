"""Benchmark of the evaluation metrics on this machine (prints figures; no asserts).

    python scripts/bench_metrics.py [--points 100000] [--repeats 3]

* P2S through the Warp BVH: 100k points each way between an anny body (skin) and a copy pushed
  1 cm outward along its normals, and between two dense spheres; trimesh's rtree-based
  ``closest_point`` on a subset as the reference it replaces (ratio per point).
* A full ``ShapeMetrics`` call (sampling + both directions + normals).
* PSNR / SSIM / shift-tolerant LPIPS on one 640^2 frame (four 320^2 views).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
import trimesh


def _best(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=100_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--reference-points", type=int, default=2_000)
    parser.add_argument("--threads", type=int, default=None,
                        help="torch intra-op threads for the image metrics (default: torch's own)")
    args = parser.parse_args()
    if args.threads is not None:
        torch.set_num_threads(args.threads)

    from hydra.utils import instantiate

    from bagdata.cli.app import compose_config
    from bagdata.metrics.image import ImageMetrics, psnr, split_views, ssim
    from bagdata.metrics.shape import MetricMesh, ShapeMetrics, SurfaceQuery, sample_surface

    cfg = compose_config("bodies")
    eval_cfg = compose_config("eval")
    model = instantiate(cfg.body.model)
    out = model.forward(torch.zeros(1, len(model.shape_labels)), torch.ones(1))
    faces = np.asarray(out.skin_faces)
    verts = out.vertices[0].numpy().astype(np.float64)
    used = np.unique(faces)
    remap = np.full(len(verts), -1)
    remap[used] = np.arange(len(used))
    body = MetricMesh(verts[used], remap[faces])
    vn = trimesh.Trimesh(body.vertices, body.faces, process=False).vertex_normals
    shell = MetricMesh(body.vertices + 0.01 * vn, body.faces)
    sphere_a = MetricMesh.from_trimesh(trimesh.creation.icosphere(subdivisions=6, radius=1.0))
    sphere_b = MetricMesh.from_trimesh(trimesh.creation.icosphere(subdivisions=6, radius=1.1))
    rng = np.random.default_rng(0)
    print("machine: 2 shared CPU cores (other developers' jobs were running); best of", args.repeats)
    for name, gt, pred in (("anny body vs 1 cm shell", body, shell), ("spheres r=1 / 1.1 m", sphere_a, sphere_b)):
        print(f"\n[{name}] faces: {len(gt.faces):,} / {len(pred.faces):,}")
        t_build = _best(lambda: SurfaceQuery(pred), args.repeats)
        q_pred, q_gt = SurfaceQuery(pred), SurfaceQuery(gt)
        gt_pts = sample_surface(gt.vertices, gt.faces, args.points, rng).points
        pred_pts = sample_surface(pred.vertices, pred.faces, args.points, rng).points
        q_pred.closest(gt_pts[:10])  # kernel load
        t_fwd = _best(lambda: q_pred.closest(gt_pts), args.repeats)
        t_bwd = _best(lambda: q_gt.closest(pred_pts), args.repeats)
        print(f"  BVH build: {t_build * 1e3:.1f} ms")
        print(f"  P2S {args.points:,} points GT->pred: {t_fwd:.3f} s; pred->GT: {t_bwd:.3f} s")
        m = args.reference_points
        tm = trimesh.Trimesh(pred.vertices, pred.faces, process=False)
        t = time.perf_counter()
        _, ref_dist, _ = trimesh.proximity.closest_point(tm, gt_pts[:m])
        t_ref = time.perf_counter() - t
        ours = q_pred.closest(gt_pts[:m]).distance
        print(f"  trimesh.proximity.closest_point on {m:,} points: {t_ref:.2f} s -> "
              f"{t_ref / m / (t_fwd / args.points):.0f}x slower per point; max |diff| {np.abs(ours - ref_dist).max():.2e} m")
        metrics = ShapeMetrics(num_points=args.points, seed=0)
        t_full = _best(lambda: metrics(pred, gt), 1)
        s = metrics(pred, gt)
        print(f"  ShapeMetrics({args.points:,}) end to end: {t_full:.2f} s; CD {s.cd_cm:.3f} cm, "
              f"P2S {s.p2s_cm:.3f} cm, NC {s.nc_pct:.2f} %")

    print(f"\n[images] one 640^2 frame (four 320^2 views), {torch.get_num_threads()} torch threads")
    g = torch.Generator().manual_seed(0)
    a = torch.rand(640, 640, 3, generator=g, dtype=torch.float64)
    b = (a + 0.05 * torch.randn(640, 640, 3, generator=g, dtype=torch.float64)).clamp(0, 1)
    va, vb = split_views(a), split_views(b)
    print(f"  PSNR: {_best(lambda: psnr(va, vb), args.repeats) * 1e3:.1f} ms")
    print(f"  SSIM: {_best(lambda: ssim(va, vb), args.repeats) * 1e3:.1f} ms")
    lpips = instantiate(eval_cfg.lpips)
    if lpips.available:
        print(f"  LPIPS ({lpips.variant}): {_best(lambda: lpips(va, vb), args.repeats):.2f} s")
    else:
        print(f"  {lpips.status}")
    image = ImageMetrics(lpips=lpips)
    print(f"  ImageMetrics (all three): {_best(lambda: image(a, b), 1):.2f} s")


if __name__ == "__main__":
    main()
