"""bag-eval with bad predictions: it scores what it can and lists the rest with the reason (odd size,
a whole frame saved as a front view, empty and NaN meshes); 16-bit PNGs are read right; a key with a
path in it is refused before it names a file."""

from __future__ import annotations

import csv
import io
import json
import struct
import zlib

import numpy as np
import pytest
import trimesh
from PIL import Image

from bagdata.cli.evaluate import run
from bagdata.conventions import tile
from bagdata.metrics.evaluator import PredictionFolder, load_image, read_test_split
from bagdata.shards import write_shard
from conftest import compose

RES = 32


def png16(arr: np.ndarray) -> bytes:
    """A 16-bit PNG written by hand (grey, grey+alpha, RGB or RGBA): an encoder independent of PIL."""
    h, w = arr.shape[:2]
    c = 1 if arr.ndim == 2 else arr.shape[2]
    raw = b"".join(b"\x00" + np.ascontiguousarray(arr[y]).astype(">u2").tobytes() for y in range(h))

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", w, h, 16, {1: 0, 2: 4, 3: 2, 4: 6}[c], 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b"")


def _png(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(a).save(buf, format="PNG")
    return buf.getvalue()


@pytest.mark.parametrize("channels", [1, 3, 4])
def test_16_bit_pngs_read_at_8_bits(tmp_path, channels):
    rng = np.random.default_rng(channels)
    k = rng.integers(0, 256, (5, 7) if channels == 1 else (5, 7, channels)).astype(np.uint16)
    path = tmp_path / "x.png"
    path.write_bytes(png16(k * 257))  # the 16-bit value of each 8-bit level
    got = load_image(path)
    want = np.repeat(k[..., None], 3, axis=2) if channels == 1 else k
    assert got.dtype == np.uint8 and np.array_equal(got, want)


def _views(rng):
    yy, xx = np.mgrid[:RES, :RES]
    views = np.zeros((4, RES, RES, 4), dtype=np.uint8)
    for v in range(4):
        disc = (yy - rng.uniform(10, 22)) ** 2 + (xx - rng.uniform(10, 22)) ** 2 < rng.uniform(6, 10) ** 2
        views[v][disc, :3] = rng.integers(0, 255, 3, dtype=np.uint8)
        views[v][disc, 3] = 255
    return views


def _sphere(i):
    return trimesh.creation.icosphere(subdivisions=2, radius=0.3).apply_translation([0.0, 1.0 + 0.05 * i, 0.0])


@pytest.fixture(scope="module")
def split(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval_bad")
    rng = np.random.default_rng(0)
    samples, frames = [], {}
    for i in range(4):
        key = f"s{i:03d}"
        frames[key] = frame = tile(_views(rng))
        samples.append({"__key__": key, "rgb.png": _png(frame), "asset.ply": _sphere(i).export(file_type="ply"),
                        "body.ply": _sphere(i).export(file_type="ply"),
                        "meta.json": json.dumps({"key": key, "format_version": 2}).encode()})
    write_shard(root / "test-000000.tar", samples)
    preds = root / "preds"
    preds.mkdir()
    (preds / "s000.png").write_bytes(_png(frames["s000"]))                    # good
    (preds / "s000.ply").write_bytes(_sphere(0).export(file_type="ply"))      # good
    (preds / "s001.png").write_bytes(_png(np.zeros((2 * RES, 2 * RES + 1, 3), np.uint8)))  # odd width
    (preds / "s001.ply").write_bytes(b"")                                     # empty file
    (preds / "s002.front.png").write_bytes(_png(frames["s002"]))              # a whole frame as front view
    nan = _sphere(2)
    nan.vertices[0] = np.nan
    (preds / "s002.ply").write_bytes(nan.export(file_type="ply"))             # NaN vertex
    (preds / "s003.png").write_bytes(png16(frames["s003"].astype(np.uint16) * 257))  # 16-bit RGBA of the truth
    (preds / "s003.obj").write_text("# no faces\nv 0 0 0\n")                  # empty mesh
    return root, preds


def test_bad_predictions_are_listed_not_fatal(split, tmp_path):
    root, preds = split
    cfg = compose("eval", [f"shards={root}/test-000000.tar", f"predictions={preds}", f"out_dir={tmp_path}",
                           "lpips=alex_shift_tolerant", "evaluator.shape.num_points=2000", "num_threads=1",
                           "evaluator.alignment=null"])
    out = run(cfg)
    rows = list(csv.DictReader(open(out.unscorable)))
    got = {(r["key"], r["file"].rsplit("/", 1)[-1]): r["reason"] for r in rows}
    assert set(got) == {("s001", "s001.png"), ("s001", "s001.ply"), ("s002", "s002.front.png"),
                        ("s002", "s002.ply"), ("s003", "s003.obj")}, got
    assert "even, equal sides, got 65x64" in got[("s001", "s001.png")]
    assert "empty file" in got[("s001", "s001.ply")]
    assert "whole 2x2 frame's size, not one view's (32x32)" in got[("s002", "s002.front.png")]
    assert "finite" in got[("s002", "s002.ply")]
    assert "not a scorable mesh" in got[("s003", "s003.obj")]
    metrics = {(r["method"], r["key"]): r for r in csv.DictReader(open(out.csv))}
    # the good prediction and the 16-bit one (the same pixels) score as exact copies
    for key in ("s000", "s003"):
        assert float(metrics[("preds", key)]["psnr_all"]) == float("inf"), metrics[("preds", key)]
    assert "Not scored" in out.table.read_text()


@pytest.mark.parametrize("key", ["../outside", "/etc/passwd", "a/b"])
def test_a_key_with_a_path_is_refused(tmp_path, key):
    with pytest.raises(ValueError, match="not a plain name"):
        PredictionFolder("m", tmp_path).image(key)
    with pytest.raises(ValueError, match="not a plain name"):
        PredictionFolder("m", tmp_path).mesh(key)
    (tmp_path / "test-000000.tar").unlink(missing_ok=True)
    import tarfile

    with tarfile.open(tmp_path / "test-000000.tar", "w", format=tarfile.USTAR_FORMAT) as tar:
        data = _png(np.zeros((8, 8, 4), np.uint8))
        info = tarfile.TarInfo(f"{key}.rgb.png")
        info.size = len(data)
        tar.addfile(info, io.BytesIO(data))
    with pytest.raises(ValueError, match=r"test-000000.tar holds a bad sample .*not a plain name"):
        list(read_test_split(str(tmp_path / "test-000000.tar")))
