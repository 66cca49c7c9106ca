"""XYZ storage: bytes per sample and exactness of shard format 2 (uint16) against format 1 (float16).

    python scripts/bench_xyz.py                          # 8 samples at 320^2 per view, built-in garments
    python scripts/bench_xyz.py --samples 16 --resolution 512 --assets makehuman --set assets.dir=PATH

Builds test-split samples with one in-process worker (``bag-build``'s), then for each: the bytes of every
member (format 2 as written; format 1 re-encoded from the same tile as its writer did: float16, zip level 1),
and an independent ray cast of the sample's ``body.ply`` (trimesh, :mod:`bagdata.render.raycast`; canonical XYZ
interpolated barycentrically) against the stored tile: the share of covered pixels within 1e-4 of the box.
Bytes per sample are given for a train sample (cond, rgb, xyz, meta) and with the test extras (asset.ply,
body.ply) at the build's ``test_fraction``.
"""

from __future__ import annotations

import argparse
import io
import sys
import tempfile
import zipfile

import numpy as np

TOLERANCE = 1e-4


def format1_xyz(xyz: np.ndarray) -> bytes:
    """The ``xyz.npz`` a format-1 writer made of a tile: float16, deflate level 1."""
    npy = io.BytesIO()
    np.lib.format.write_array(npy, np.ascontiguousarray(xyz, dtype=np.float16), allow_pickle=False)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        info = zipfile.ZipInfo("xyz.npy", date_time=(1980, 1, 1, 0, 0, 0))
        info.compress_type = zipfile.ZIP_DEFLATED
        zf.writestr(info, npy.getvalue(), compresslevel=1)
    return buf.getvalue()


def within(stored: np.ndarray, body_ply: bytes, faces_canonical: np.ndarray, resolution: int) -> tuple[int, int]:
    """(pixels within TOLERANCE, covered pixels) of a stored xyz tile against a ray cast of the body."""
    import trimesh

    from bagdata import conventions as C
    from bagdata.render.raycast import cast_view

    body = trimesh.load(io.BytesIO(body_ply), file_type="ply", process=False)
    views = C.untile(stored)
    close = covered = 0
    for v in range(4):
        hits = cast_view(np.asarray(body.vertices), np.asarray(body.faces), v, resolution)
        want = hits.interpolate(np.asarray(body.faces), faces_canonical)
        both = hits.mask & (views[v][..., 3] > 0)
        close += int((np.abs(views[v][..., :3] - want).max(-1)[both] <= TOLERANCE).sum())
        covered += int(both.sum())
    return close, covered


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=int, default=8)
    ap.add_argument("--resolution", type=int, default=320, help="pixels per view")
    ap.add_argument("--assets", default="builtin")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="extra bag-build overrides")
    args = ap.parse_args(argv)
    import torch
    from hydra.utils import instantiate

    from bagdata import shards as S
    from bagdata.build.job import plan_tasks
    from bagdata.build.worker import STAGES

    torch.set_num_threads(1)
    from bagdata.cli.app import compose_config

    with tempfile.TemporaryDirectory() as tmp:
        default_fraction = float(compose_config("build").test_fraction)
        cfg = compose_config("build", [f"out_dir={tmp}", f"num_samples={args.samples}", "samples_per_body=1",
                                f"samples_per_shard={args.samples}", "test_fraction=0.99", f"assets={args.assets}",
                                f"render.resolution={args.resolution}", *args.set])
        tasks, _ = plan_tasks(cfg)
        worker = instantiate(cfg.worker)
        sizes: dict[str, list[int]] = {}
        agree = {1: [0, 0], 2: [0, 0]}
        try:
            for plan in [p for t in tasks for p in t.samples if p.split == "test"][: args.samples]:
                files = worker.make_sample(plan, dict.fromkeys(STAGES, 0.0))
                xyz = S.decode_xyz(files["xyz.npz"])
                old = format1_xyz(xyz)
                for k, v in files.items():
                    if k != "__key__":
                        sizes.setdefault(k, []).append(len(v))
                sizes.setdefault("xyz.npz (format 1)", []).append(len(old))
                for version, tile in ((2, xyz), (1, S.decode_xyz(old))):
                    c, n = within(tile, files["body.ply"], worker.canonical, args.resolution)
                    agree[version][0] += c
                    agree[version][1] += n
        finally:
            worker.close()
    mean = {k: float(np.mean(v)) for k, v in sizes.items()}
    print(f"bench_xyz: {len(sizes['meta.json'])} samples at {args.resolution}^2 per view, assets={args.assets} "
          f"{args.set}")
    for k, v in mean.items():
        print(f"  {k:22s} {v / 1e3:9.1f} kB")
    extras = mean["asset.ply"] + mean["body.ply"]
    for version, xyz_key in ((1, "xyz.npz (format 1)"), (2, "xyz.npz")):
        train = mean["cond.png"] + mean["rgb.png"] + mean["meta.json"] + mean[xyz_key]
        c, n = agree[version]
        print(f"format {version}: train sample {train / 1e6:.3f} MB, test sample {(train + extras) / 1e6:.3f} MB, "
              f"at test_fraction={default_fraction}: {(train + default_fraction * extras) / 1e6:.3f} MB per sample; "
              f"ray cast agreement within {TOLERANCE:g} of the box: {c / max(n, 1):.4%} of {n} covered pixels")


if __name__ == "__main__":
    sys.exit(main())
