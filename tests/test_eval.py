"""bag-eval on a tiny test split written in the shard format: CSV, Markdown tables and plots."""

from __future__ import annotations

import csv
import io
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image

from bagdata.cli.evaluate import run
from bagdata.conventions import tile
from bagdata.shards import resolve_shard_urls
from bagdata.metrics.report import read_csv
from bagdata.shards import write_shard
from conftest import REPO, compose

RES = 32  # pixels per view: enough for SSIM's 11x11 window and the shift-tolerant AlexNet
KEYS = ("s000", "s001", "s002")


def _png(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG")
    return buf.getvalue()


def _ply(mesh: trimesh.Trimesh) -> bytes:
    return mesh.export(file_type="ply")


def _views(rng: np.random.Generator) -> np.ndarray:
    """Four RGBA views (4, RES, RES, 4) uint8: a coloured disc on transparent background."""
    yy, xx = np.mgrid[:RES, :RES]
    views = np.zeros((4, RES, RES, 4), dtype=np.uint8)
    for v in range(4):
        cy, cx, r = rng.uniform(10, 22), rng.uniform(10, 22), rng.uniform(6, 10)
        disc = (yy - cy) ** 2 + (xx - cx) ** 2 < r * r
        views[v][disc, :3] = rng.integers(0, 255, 3, dtype=np.uint8)
        views[v][disc, 3] = 255
    return views


def _asset(i: int) -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=3, radius=0.3).apply_translation([0.0, 1.0 + 0.05 * i, 0.0])


@pytest.fixture(scope="module")
def split(tmp_path_factory):
    """Two test shards (2 + 1 samples) and two prediction folders: exact copies and perturbed ones."""
    root = tmp_path_factory.mktemp("eval")
    rng = np.random.default_rng(0)
    exact, noisy = root / "exact", root / "noisy"
    exact.mkdir()
    noisy.mkdir()
    samples, frames = [], {}
    for i, key in enumerate(KEYS):
        frame = tile(_views(rng))
        frames[key] = frame
        asset = _asset(i)
        body = trimesh.creation.icosphere(subdivisions=3, radius=0.25).apply_translation([0.0, 1.0 + 0.05 * i, 0.0])
        xyz = np.zeros((2 * RES, 2 * RES, 4), dtype=np.float16)
        buf = io.BytesIO()
        np.savez_compressed(buf, xyz=xyz)
        meta = {"key": key, "split": "test", "resolution": RES, "format_version": 1}
        samples.append({"__key__": key, "cond.png": _png(frame[:RES, :RES]), "rgb.png": _png(frame),
                        "xyz.npz": buf.getvalue(), "meta.json": json.dumps(meta).encode(),
                        "asset.ply": _ply(asset), "body.ply": _ply(body)})
        (exact / f"{key}.png").write_bytes(_png(frame))
        (exact / f"{key}.ply").write_bytes(_ply(asset))
        noise = rng.integers(-20, 21, size=frame.shape[:2] + (3,))
        white = frame[..., :3] * (frame[..., 3:] / 255.0) + 255 * (1 - frame[..., 3:] / 255.0)
        pred = np.clip(np.round(white) + noise, 0, 255).astype(np.uint8)
        if key == "s000":
            (noisy / f"{key}.png").write_bytes(_png(pred))
            scaled = asset.copy().apply_translation(-asset.centroid).apply_scale(1.1).apply_translation(asset.centroid)
            scaled.export(noisy / f"{key}.obj")
        elif key == "s001":
            (noisy / f"{key}.front.png").write_bytes(_png(pred[:RES, :RES]))
        frames[key + "_pred"] = pred
    write_shard(root / "test-000000.tar", samples[:2])
    write_shard(root / "test-000001.tar", samples[2:])
    return root, frames


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_bag_eval_writes_csv_table_and_plots(split):
    root, frames = split
    out = root / "out"
    cfg = compose("eval", [f"shards='{root}/test-{{000000..000001}}.tar'",
                           f"predictions={{exact:'{root / 'exact'}',noisy:'{root / 'noisy'}'}}",
                           f"out_dir={out}", "evaluator.shape.num_points=4000",
                           f"num_threads={torch.get_num_threads() + 1}"])
    threads = torch.get_num_threads()
    outputs = run(cfg)
    assert torch.get_num_threads() == threads  # num_threads holds for the run only
    rows = _rows(outputs.csv)
    assert [(r["method"], r["key"]) for r in rows] == (
        [("exact", k) for k in KEYS] + [("noisy", k) for k in KEYS] + [("ground truth", k) for k in KEYS])
    assert {r.pop("lpips_variant") for r in rows} == {"alex_shift_tolerant"}
    by = {(r["method"], r["key"]): {k: (float(v) if k not in ("method", "key") else v) for k, v in r.items()}
          for r in rows}
    for key in KEYS:
        e = by[("exact", key)]
        assert math.isinf(e["psnr_front"]) and math.isinf(e["psnr_all"])
        assert e["ssim_all"] == pytest.approx(1.0) and e["lpips_all"] == pytest.approx(0.0, abs=1e-6)
        assert e["cd_cm"] < 1e-3 and e["nc_pct"] == pytest.approx(100.0, abs=1e-3)
        assert e["inside_pct"] == 0.0 and by[("ground truth", key)]["inside_pct"] == 0.0
    # hand-computed PSNR of the perturbed front view against the composited ground truth
    gt = frames["s000"].astype(np.float64) / 255
    gt_rgb = gt[..., :3] * gt[..., 3:] + (1 - gt[..., 3:])
    pred = frames["s000_pred"].astype(np.float64) / 255
    mse = np.mean((pred[:RES, :RES] - gt_rgb[:RES, :RES]) ** 2)
    n0 = by[("noisy", "s000")]
    assert n0["psnr_front"] == pytest.approx(10 * math.log10(1 / mse), rel=1e-5)
    assert n0["lpips_front"] > 0 and n0["ssim_front"] < 1
    assert n0["cd_cm"] == pytest.approx(3.0, abs=0.15)  # a 0.3 m sphere scaled by 1.1
    n1 = by[("noisy", "s001")]
    assert np.isfinite(n1["psnr_front"]) and math.isnan(n1["psnr_all"]) and math.isnan(n1["cd_cm"])
    assert all(math.isnan(v) for k, v in by[("noisy", "s002")].items() if k not in ("method", "key"))
    back = read_csv(outputs.csv)  # round trip
    assert [(r.method, r.key) for r in back] == [(r["method"], r["key"]) for r in rows]
    assert back[3].psnr_front == pytest.approx(n0["psnr_front"])

    table = outputs.table.read_text()
    for text in ("Table 1", "Table 2", "| exact |", "| noisy |", "x100, i.e. in cm", "CD (cm)",
                 "LPIPS variant alex_shift_tolerant", "PSNR ↑ Front", "Body alignment", "4,000 points"):
        assert text in table, text
    names = {p.name for p in outputs.plots}
    assert {"hist_psnr_front.png", "hist_ssim_all.png", "hist_cd_cm.png", "hist_inside_pct.png"} <= names
    for p in outputs.plots:
        with Image.open(p) as im:
            assert im.size[0] > 100


def test_bag_eval_console_script_without_lpips_weights(split):
    root, _ = split
    out = root / "cli"
    env = dict(os.environ, HF_HUB_OFFLINE="1")
    proc = subprocess.run(
        [sys.executable, "-m", "bagdata.cli.evaluate", f"shards={root}/test-000000.tar",
         f"predictions={root / 'exact'}", f"out_dir={out}", "lpips=alex", "evaluator.shape.num_points=2000",
         "num_threads=1"],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    table = (out / "table.md").read_text()
    assert "LPIPS not computed: no weights for variant alex" in table
    rows = _rows(out / "metrics.csv")
    assert {r["method"] for r in rows} == {"exact", "ground truth"} and len(rows) == 4
    assert all(r["lpips_front"] == "nan" and r["lpips_variant"] == "not computed" for r in rows)
    # the exact copies score PSNR = inf everywhere: no finite value, so no PSNR histogram
    assert (out / "plots" / "hist_ssim_front.png").is_file()
    assert not (out / "plots" / "hist_psnr_front.png").exists()


def test_bad_inputs_are_named(split, tmp_path):
    root, _ = split
    with pytest.raises(ValueError, match="matches no file"):
        resolve_shard_urls(str(tmp_path / "none-*.tar"), split="test")
    both = [str(root / "test-000000.tar"), str(root / "test-000001.tar")]
    assert resolve_shard_urls("::".join(both), split="test") == both == resolve_shard_urls(str(root), split="test")
    cfg = compose("eval", [f"shards={root}/test-000000.tar", f"predictions={tmp_path / 'absent'}",
                           f"out_dir={tmp_path / 'o'}"])
    with pytest.raises(ValueError, match="does not exist"):
        run(cfg)
    with pytest.raises(ValueError, match="no predictions given"):
        run(compose("eval", [f"shards={root}/test-000000.tar", f"out_dir={tmp_path / 'o'}"]))
    with pytest.raises(ValueError, match="no test shards"):
        run(compose("eval", [f"predictions={root / 'exact'}", f"out_dir={tmp_path / 'o'}"]))
