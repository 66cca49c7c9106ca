"""The webdataset shard format: the contract between ``bag-build``, the trainers and users.

A shard is a POSIX tar readable by stock ``webdataset`` with its default decoders. Each sample
is a group of members ``<key>.<ext>`` (the key has no dots):

============  ===================================================================================
member        content
============  ===================================================================================
cond.png      RGBA uint8 (H, W, 4): the single input image (front view of the asset(s)).
rgb.png       RGBA uint8 (2H, 2W, 4): the 2x2 tile of the asset(s) in the rig's view order
              (:func:`bagdata.conventions.tile`), white background, alpha = coverage.
xyz.npz       compressed npz holding one array ``xyz``: uint16 (2H, 2W, 4); ``value / 65535`` is the
              canonical XYZ on [0, 1] (:data:`~bagdata.conventions.CANONICAL_BOX`) in channels 0-2
              and body coverage in {0, 1} in channel 3 (format 1: float16 of the same values).
meta.json     :class:`SampleMeta` (body model, shape, pose lambda, assets, seeds, rig, box, format
              version and ``xyz_encoding``).
asset.ply     test split only: the rendered asset(s) in the world frame (metres).
body.ply      test split only: the posed body (skin faces) in the world frame (metres).
============  ===================================================================================

Read ``xyz.npz`` with :func:`decode_xyz` (formats 1 and 2 alike, float32 on [0, 1]); 16-bit integers
quantise the unit interval with a step of 1/65535 (1.5e-5 of the box, about 0.03 mm over 2 m),
where float16 has a spacing of 4.9e-4 near 1.

Shards are named ``{split}-{index:06d}.tar`` and written whole by :func:`write_shard` under a
temporary name, then renamed atomically, so a shard either exists complete or not at all. Every
byte is a function of the samples (fixed tar and zip timestamps), so a rerun writes identical files.

Encoding speed (issue #26): PNGs and ``xyz.npz`` are deflated by ISA-L (``isal``) at its level 1, several
times faster than zlib's level 1 at about the same size; PNG rows are all "Up"-filtered. Stock zlib
and PIL read both (the decoded pixels and arrays are what they encode). The deflate bytes are those of
the ISA-L build in use, which picks its code path by the CPU: reruns on one machine are byte-identical.
"""

from __future__ import annotations

import io
import json
import re
import struct
import tarfile
import zipfile
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
from isal import isal_zlib

from bagdata import conventions as C
from bagdata.io import atomic_path


#: Version of this format, stored in every sample's ``meta.json`` (what :func:`write_shard` writes).
FORMAT_VERSION = 2
#: Versions :func:`decode_xyz`, :meth:`SampleMeta.from_dict` and the reader accept.
READABLE_FORMAT_VERSIONS = (1, 2)
#: ``meta.json`` ``xyz_encoding`` of each format: how ``xyz.npz`` stores the values on [0, 1].
XYZ_ENCODINGS = {1: "float16", 2: "uint16/65535"}
#: Largest uint16 value: the stored integer of 1.0.
_XYZ_SCALE = 65535
SPLITS = ("train", "test")
#: Member extensions of every sample, and the extra ones of test samples.
SAMPLE_KEYS = ("cond.png", "rgb.png", "xyz.npz", "meta.json")
TEST_EXTRA_KEYS = ("asset.ply", "body.ply")
#: the sample-key rule of every kind of sample (no dots, no path separators)
KEY_RE = re.compile(r"^[A-Za-z0-9_-]+$")
_SHARD_RE = re.compile(r"^(train|test)-(\d{6})\.tar$")
_ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)


def rig_metadata(resolution: int) -> dict:
    """The rig of :mod:`bagdata.conventions` as stored in ``meta.json`` (resolution = pixels per view)."""
    return {
        "projection": "orthographic",
        "views": list(C.VIEW_NAMES),
        "azimuths_deg": list(C.VIEW_AZIMUTHS_DEG),
        "elevation_deg": C.VIEW_ELEVATION_DEG,
        "tile_positions": [list(p) for p in C.TILE_POSITIONS],
        "center": list(C.RIG_CENTER),
        "half_extent": C.RIG_HALF_EXTENT,
        "resolution": int(resolution),
    }


@dataclass(frozen=True)
class AssetRef:
    """One asset of a sample: its library id, category, layer depth and source, and how it sits on
    the body after retargeting (share of its vertices inside the body, deepest one in metres)."""

    id: str
    category: str
    layer: int
    source: str
    inside_fraction: float | None = None
    max_depth: float | None = None


@dataclass(frozen=True)
class SampleMeta:
    """Everything ``meta.json`` holds about one sample."""

    key: str
    split: str
    body_model: str
    shape_labels: tuple[str, ...]
    shape: tuple[float, ...]
    arm_lambda: float
    assets: tuple[AssetRef, ...]
    seeds: dict  # {"sample": int, "index": int, "body_index": int}: the plan's seed and indices
    resolution: int
    cond_resolution: int
    rig: dict = field(default_factory=dict)
    canonical_box: dict = field(default_factory=lambda: {"lo": list(C.CANONICAL_BOX.lo),
                                                         "hi": list(C.CANONICAL_BOX.hi)})
    units: str = C.UNITS
    format_version: int = FORMAT_VERSION
    xyz_encoding: str = XYZ_ENCODINGS[FORMAT_VERSION]

    def to_dict(self) -> dict:
        d = asdict(self)
        d["shape_labels"] = list(self.shape_labels)
        d["shape"] = list(self.shape)
        d["assets"] = [asdict(a) for a in self.assets]
        if not d["rig"]:
            d["rig"] = rig_metadata(self.resolution)
        return d

    @staticmethod
    def from_dict(d: dict) -> "SampleMeta":
        version = check_format_version(d.get("format_version"), "meta.json")
        return SampleMeta(
            key=d["key"], split=d["split"], body_model=d["body_model"],
            shape_labels=tuple(d["shape_labels"]), shape=tuple(float(x) for x in d["shape"]),
            arm_lambda=float(d["arm_lambda"]), assets=tuple(AssetRef(**a) for a in d["assets"]),
            seeds=dict(d["seeds"]), resolution=int(d["resolution"]), cond_resolution=int(d["cond_resolution"]),
            rig=dict(d["rig"]), canonical_box=dict(d["canonical_box"]), units=d["units"],
            format_version=version, xyz_encoding=str(d.get("xyz_encoding", XYZ_ENCODINGS[version])))


def check_format_version(version, where: str) -> int:
    """``version`` as an int if this code reads it (:data:`READABLE_FORMAT_VERSIONS`), else a ``ValueError``
    naming ``where``."""
    if isinstance(version, bool) or version not in READABLE_FORMAT_VERSIONS:
        raise ValueError(f"{where}: format_version {version!r} is not one this reader reads "
                         f"{READABLE_FORMAT_VERSIONS}")
    return int(version)


@dataclass(frozen=True, eq=False)
class Sample:
    """One rendered sample in memory.

    cond: (Hc, Wc, 4) uint8 RGBA; rgb: (2H, 2W, 4) uint8 RGBA tile; xyz: (2H, 2W, 4) float
    (canonical XYZ in [0, 1] + coverage); asset_ply / body_ply: PLY bytes (test split) or None.
    """

    meta: SampleMeta
    cond: np.ndarray
    rgb: np.ndarray
    xyz: np.ndarray
    asset_ply: bytes | None = None
    body_ply: bytes | None = None

    @property
    def key(self) -> str:
        return self.meta.key


def shard_name(split: str, index: int) -> str:
    """File name of shard ``index`` of a split: ``train-000003.tar``."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    if not 0 <= int(index) < 10**6:
        raise ValueError(f"shard index must be in [0, 1e6), got {index!r}")
    return f"{split}-{int(index):06d}.tar"


def list_shards(out_dir: str | Path, split: str) -> list[Path]:
    """Complete shards of a split in ``out_dir``, sorted by index (temporary files are ignored)."""
    out = []
    for p in sorted(Path(out_dir).glob(f"{split}-*.tar")):
        m = _SHARD_RE.match(p.name)
        if m and m.group(1) == split:
            out.append(p)
    return out


#: ISA-L's deflate level of every member (its fastest level with Huffman and match coding).
DEFLATE_LEVEL = 1
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_FILTER_UP = 2


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of an ``(H, W, 4)`` uint8 RGBA image (8 bits, no interlace, one IDAT chunk).

    Every row is "Up"-filtered (each byte minus the one above it, mod 256) and the filtered rows are
    deflated by ISA-L at :data:`DEFLATE_LEVEL`: any PNG reader decodes the image as given.
    """
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 4:
        raise ValueError(f"expected (H, W, 4) uint8 RGBA, got {image.dtype} {image.shape}")
    h, w, _ = image.shape
    rows = np.ascontiguousarray(image).reshape(h, 4 * w)
    raw = np.empty((h, 4 * w + 1), dtype=np.uint8)
    raw[:, 0] = _PNG_FILTER_UP
    raw[0, 1:] = rows[0]  # the row above the first counts as zeros
    np.subtract(rows[1:], rows[:-1], out=raw[1:, 1:])  # uint8 arithmetic wraps mod 256, as the filter does
    header = struct.pack(">IIBBBBB", w, h, 8, 6, 0, 0, 0)  # 8-bit RGBA, deflate, adaptive filtering, no interlace
    return b"".join((_PNG_SIGNATURE, _png_chunk(b"IHDR", header),
                     _png_chunk(b"IDAT", isal_zlib.compress(raw, DEFLATE_LEVEL)), _png_chunk(b"IEND", b"")))


def quantize_xyz(xyz: np.ndarray) -> np.ndarray:
    """Format-2 storage of an xyz tile: ``(2H, 2W, 4)`` float on [0, 1] -> uint16 ``round(value * 65535)``."""
    if xyz.ndim != 3 or xyz.shape[2] != 4:
        raise ValueError(f"xyz must be (2H, 2W, 4), got {xyz.shape}")
    x = np.asarray(xyz)
    if x.dtype not in (np.float32, np.float64):
        x = x.astype(np.float64)
    if not np.isfinite(x).all():
        raise ValueError("xyz holds non-finite values")
    lo, hi = x.min(), x.max()
    if lo < 0.0 or hi > 1.0:
        raise ValueError(f"xyz values must lie in [0, 1], got {lo}..{hi}")
    scaled = x.astype(np.float64)  # exact: a float32 times 65535 needs 40 of float64's 53 bits
    scaled *= _XYZ_SCALE
    return np.rint(scaled, out=scaled).astype(np.uint16)


def encode_xyz(xyz: np.ndarray) -> bytes:
    """Compressed npz bytes holding one uint16 array ``xyz`` (format 2; fixed zip timestamps: deterministic)."""
    arr = np.ascontiguousarray(quantize_xyz(xyz))
    npy = io.BytesIO()
    np.lib.format.write_array(npy, arr, allow_pickle=False)
    data = npy.getvalue()
    return zip_one_deflated("xyz.npy", data, isal_zlib.compress(data, DEFLATE_LEVEL, wbits=-15))


def zip_one_deflated(name: str, data: bytes, deflated: bytes) -> bytes:
    """A zip archive of one member ``name`` whose raw deflate stream (of ``data``) is ``deflated``: the bytes
    :mod:`zipfile` writes for it (``ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))``, ``ZIP_DEFLATED``,
    unix mode 0600, no extra fields), with the compressor chosen by the caller."""
    fname = name.encode("ascii")
    crc = zlib.crc32(data)
    year, month, day = _ZIP_EPOCH[:3]
    dos_date, dos_time = (year - 1980) << 9 | month << 5 | day, 0
    fields = (zipfile.ZIP_DEFLATED, dos_time, dos_date, crc, len(deflated), len(data), len(fname), 0)
    local = struct.pack("<4s2B4HL2L2H", b"PK\x03\x04", 20, 0, 0, *fields) + fname
    central = struct.pack("<4s4B4HL2L5H2L", b"PK\x01\x02", 20, 3, 20, 0, 0, *fields, 0, 0, 0, 0o600 << 16,
                          0) + fname
    end = struct.pack("<4s4H2LH", b"PK\x05\x06", 0, 0, 1, 1, len(central), len(local) + len(deflated), 0)
    return local + deflated + central + end


def encode_sample(sample: Sample, xyz_npz: bytes | None = None) -> dict[str, bytes]:
    """Member bytes of one sample, keyed by extension (``cond.png`` ...); validates the key and split.

    xyz_npz: :func:`encode_xyz` of ``sample.xyz`` where the caller has it already (samples of one
    body share their XYZ tile, so ``bag-build``'s worker encodes it once per body), else None.
    """
    key = sample.meta.key
    if not KEY_RE.match(key):
        raise ValueError(f"sample key {key!r} must be non-empty [A-Za-z0-9_-] (no dots)")
    if sample.meta.split not in SPLITS:
        raise ValueError(f"sample {key}: split must be one of {SPLITS}, got {sample.meta.split!r}")
    if sample.meta.format_version != FORMAT_VERSION or sample.meta.xyz_encoding != XYZ_ENCODINGS[FORMAT_VERSION]:
        raise ValueError(f"sample {key}: meta says format {sample.meta.format_version} ({sample.meta.xyz_encoding}); "
                         f"this writer writes format {FORMAT_VERSION} ({XYZ_ENCODINGS[FORMAT_VERSION]})")
    h2, w2 = sample.rgb.shape[:2]
    if sample.xyz.shape[:2] != (h2, w2) or h2 != 2 * sample.meta.resolution or w2 != h2:
        raise ValueError(f"sample {key}: rgb {sample.rgb.shape} / xyz {sample.xyz.shape} must both be "
                         f"(2R, 2R, 4) for resolution R={sample.meta.resolution}")
    files = {
        "cond.png": encode_png(sample.cond),
        "rgb.png": encode_png(sample.rgb),
        "xyz.npz": encode_xyz(sample.xyz) if xyz_npz is None else bytes(xyz_npz),
        "meta.json": json.dumps(sample.meta.to_dict(), sort_keys=True).encode(),
    }
    if sample.meta.split == "test":
        if sample.asset_ply is None or sample.body_ply is None:
            raise ValueError(f"test sample {key} needs asset_ply and body_ply")
        files["asset.ply"] = sample.asset_ply
        files["body.ply"] = sample.body_ply
    return files


def write_shard(path: str | Path, samples: Iterable[Sample | dict[str, bytes]],
                before_rename: Callable[[int], None] | None = None) -> int:
    """Write one whole shard atomically; returns the number of samples written.

    ``samples``: :class:`Sample` objects or already-encoded ``{"__key__": ..., ext: bytes}`` dicts.
    The tar is written to a temporary sibling and renamed onto ``path`` only when complete
    (:func:`bagdata.io.atomic_path`), so a killed writer never leaves a partial ``.tar``.
    ``before_rename(num_samples)`` runs between the two (e.g. to write a log that must exist
    whenever the shard does). Duplicate keys raise ``ValueError``.
    """
    path = Path(path)
    if not _SHARD_RE.match(path.name):
        raise ValueError(f"shard file name {path.name!r} must look like train-000000.tar")
    seen: set[str] = set()
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh, tarfile.open(fileobj=fh, mode="w", format=tarfile.USTAR_FORMAT) as tar:
            for s in samples:
                if isinstance(s, Sample):
                    key, files = s.key, encode_sample(s)
                else:
                    files = dict(s)
                    key = files.pop("__key__")
                if key in seen:
                    raise ValueError(f"duplicate sample key {key!r} in shard {path.name}")
                seen.add(key)
                for ext in sorted(files):
                    _add_member(tar, f"{key}.{ext}", files[ext])
            tar.close()
        if before_rename is not None:
            before_rename(len(seen))
    return len(seen)


def remove_stale_temporaries(out_dir: str | Path) -> list[Path]:
    """Delete ``*.tar.tmp-*`` files left by killed writers; returns what was removed."""
    removed = []
    for p in Path(out_dir).glob("*.tar.tmp-*"):
        p.unlink(missing_ok=True)
        removed.append(p)
    return removed


def _add_member(tar: tarfile.TarFile, name: str, data: bytes) -> None:
    info = tarfile.TarInfo(name)
    info.size = len(data)
    info.mtime = 0
    info.mode = 0o644
    info.uid = info.gid = 0
    info.uname = info.gname = ""
    tar.addfile(info, io.BytesIO(data))


def check_xyz_header(data: bytes) -> tuple[tuple[int, ...], np.dtype]:
    """The ``xyz`` array's shape and dtype read from an ``xyz.npz``'s npy header, checked before it is inflated.

    A stranger's member could declare (and its zip inflate to) any size: the header must give a
    (2H, 2W, 4) uint16 or float16 array of at most twice :data:`bagdata.checks.MAX_RESOLUTION` per
    side, and the zip entry's size must match it. Raises ``ValueError`` otherwise.
    """
    from bagdata.checks import MAX_RESOLUTION

    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        names = zf.namelist()
        if "xyz.npy" not in names:
            raise ValueError(f"xyz.npz holds {[n.removesuffix('.npy') for n in names]}, not an array 'xyz'")
        info = zf.getinfo("xyz.npy")
        with zf.open(info) as f:
            major, _ = np.lib.format.read_magic(f)
            read_header = {1: np.lib.format.read_array_header_1_0, 2: np.lib.format.read_array_header_2_0}.get(major)
            if read_header is None:
                raise ValueError(f"xyz.npz: npy format version {major} is not supported")
            shape, fortran, dtype = read_header(f)
            header_bytes = f.tell()
    if len(shape) != 3 or shape[2] != 4:
        raise ValueError(f"xyz.npz: xyz must be (2H, 2W, 4), got {shape}")
    if dtype not in (np.dtype(np.uint16), np.dtype(np.float16)):
        raise ValueError(f"xyz.npz: xyz dtype {dtype} is neither uint16 (format 2) nor float16 (format 1)")
    if max(shape[:2]) > 2 * MAX_RESOLUTION:
        raise ValueError(f"xyz.npz: xyz {shape} is larger than a 2x2 frame of {MAX_RESOLUTION} px views")
    if info.file_size != header_bytes + int(np.prod(shape)) * dtype.itemsize:
        raise ValueError(f"xyz.npz: the entry holds {info.file_size} bytes, not the {shape} {dtype} array its header declares")
    return tuple(shape), dtype


def decode_xyz(data) -> np.ndarray:
    """An ``xyz.npz`` member of format 1 or 2 -> float32 ``(2H, 2W, 4)`` on [0, 1].

    data: the member's bytes (or the mapping stock webdataset's ``npz`` decoder returns).
    Format 2 stores uint16 (divided by 65535 here), format 1 float16 (cast). Never unpickles;
    raises ``ValueError`` for a member without an ``xyz`` array, another dtype or shape, or
    values outside [0, 1].
    """
    if isinstance(data, (bytes, bytearray, memoryview)):
        data = bytes(data)
        if not data.startswith(b"PK\x03\x04"):
            raise ValueError(f"xyz.npz is not a readable npz (no zip header; {len(data)} bytes)")
        try:
            check_xyz_header(data)  # shape and dtype from the header, before anything is inflated
            with np.load(io.BytesIO(data), allow_pickle=False) as z:
                arr = z["xyz"]
        except (OSError, zipfile.BadZipFile, EOFError, KeyError) as e:
            raise ValueError(f"xyz.npz is not a readable npz ({type(e).__name__}: {e})") from None
    else:
        try:
            arr = np.asarray(data["xyz"])
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"xyz.npz holds no array 'xyz' ({type(e).__name__}: {e})") from None
    if arr.ndim != 3 or arr.shape[2] != 4:
        raise ValueError(f"xyz.npz: xyz must be (2H, 2W, 4), got {arr.shape}")
    if arr.dtype == np.uint16:
        return arr.astype(np.float32) / np.float32(_XYZ_SCALE)
    if arr.dtype == np.float16:
        out = arr.astype(np.float32)
        if not np.isfinite(out).all() or out.min() < 0.0 or out.max() > 1.0:
            raise ValueError("xyz.npz: float16 xyz holds values outside [0, 1]")
        return out
    raise ValueError(f"xyz.npz: xyz dtype {arr.dtype} is neither uint16 (format 2) nor float16 (format 1)")
