"""Contact sheets of built shards: one row per sample, ``cond | rgb tile | xyz tile``, labelled."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from bagdata import conventions as C
from bagdata import shards as S
from bagdata.decoders import decode_rgba_png
from bagdata.io import atomic_path


def xyz_picture(xyz: np.ndarray) -> np.ndarray:
    """(H, W, 4) canonical XYZ + coverage -> (H, W, 3) uint8: XYZ as colour, uncovered white."""
    rgb = np.clip(np.asarray(xyz[..., :3], dtype=np.float32), 0, 1) * 255
    rgb[xyz[..., 3] < 0.5] = np.asarray(C.BACKGROUND_RGB, np.float32) * 255
    return np.round(rgb).astype(np.uint8)


def sample_row(files: dict[str, bytes], height: int) -> np.ndarray:
    """One sheet row (height, ~2.5*height, 3) uint8 from a sample's member bytes."""
    cond, rgb = decode_rgba_png(files["cond.png"]), decode_rgba_png(files["rgb.png"])
    panels = [C.composite_on_background(cond), C.composite_on_background(rgb)]
    if "xyz.npz" in files:  # object samples (bag-build task=objects) have no xyz tile
        panels.append(xyz_picture(S.decode_xyz(files["xyz.npz"])))
    sizes = [(height // 2, height // 2), (height, height), (height, height)][: len(panels)]
    ims = [np.asarray(Image.fromarray(p).resize(s, Image.NEAREST if i == 2 else Image.BILINEAR))
           for i, (p, s) in enumerate(zip(panels, sizes))]
    cond_col = np.full((height, height // 2, 3), np.round(np.asarray(C.BACKGROUND_RGB) * 255), np.uint8)
    cond_col[: height // 2] = ims[0]
    sep = np.full((height, 4, 3), 200, np.uint8)
    return np.concatenate([cond_col, sep, ims[1]] + ([sep, ims[2]] if len(ims) > 2 else []), axis=1)


def contact_sheet(shard_paths: list[Path], num_samples: int, height: int, title: str) -> Image.Image | None:
    """A sheet of the first ``num_samples`` samples of the shards (None if there are none)."""
    rows, labels = [], []
    for path in shard_paths:
        for files in S.read_shard(path):
            if len(rows) >= num_samples:
                break
            meta = json.loads(files["meta.json"])
            rows.append(sample_row(files, height))
            if meta.get("kind") == "object":
                labels.append(f"{meta['key']}  object {meta['object_id']} ({meta['file_format']})")
                continue
            labels.append(f"{meta['key']}  {meta['body_model']} lam={meta['arm_lambda']:.2f}  "
                          + " + ".join(a["id"] for a in meta["assets"]))
        if len(rows) >= num_samples:
            break
    if not rows:
        return None
    font = ImageFont.load_default(size=12)
    title_lines = title.split("\n")
    label_h, top = 16, 6 + 15 * len(title_lines)
    w = max(rows[0].shape[1], 420)
    sheet = Image.new("RGB", (w, top + len(rows) * (height + label_h)), "white")
    draw = ImageDraw.Draw(sheet)
    for k, line in enumerate(title_lines):
        draw.text((4, 4 + 15 * k), line, fill="black", font=font)
    for i, (row, label) in enumerate(zip(rows, labels)):
        y = top + i * (height + label_h)
        draw.text((4, y + 1), label, fill="black", font=font)
        sheet.paste(Image.fromarray(row), (0, y + label_h))
    return sheet


def write_previews(out_dir: str | Path, num_samples: int, height: int) -> list[Path]:
    """``preview/{train,test}.png`` from the shards in ``out_dir``; returns the files written."""
    out_dir = Path(out_dir)
    written = []
    for split in S.SPLITS:
        sheet = contact_sheet(S.list_shards(out_dir, split), num_samples, height,
                              f"{split}: cond | rgb 2x2 | xyz 2x2 (canonical XYZ as colour; "
                              "object shards have none)\n"
                              "tiles: front left / back right")
        if sheet is not None:
            (out_dir / "preview").mkdir(exist_ok=True)
            path = out_dir / "preview" / f"{split}.png"
            with atomic_path(path) as tmp:  # array jobs may write the sheets at the same time
                sheet.save(tmp, format="PNG")
            written.append(path)
    return written
