"""The image decoders: every image the toolkit reads, from a shard or from a user, is opened here with
an explicit list of formats, so PIL runs no plugin outside it (an EPS file named ``rgb.png`` never
reaches the EPS plugin, which would call Ghostscript; a TIFF never reaches libtiff).

* :func:`decode_rgba_png` - a shard's ``rgb.png`` / ``cond.png``: PNG only, 8-bit RGBA only (the
  shard format, :mod:`bagdata.shards.format`); :func:`check_member_size` holds its size against
  the sample's ``meta.json``.
* :func:`decode_image` - a user's image (``bag-dress image=``, ``mask=``, view files, predictions):
  one of :data:`USER_IMAGE_FORMATS`, as uint8 RGBA.

A refused image is a ``ValueError`` saying what it is (:func:`sniff_format`, from its first bytes,
without opening it) and what was expected.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

#: Formats a shard member may have (PIL format names).
SHARD_IMAGE_FORMATS = ("PNG",)
#: Formats a user's image may have (PIL format names).
USER_IMAGE_FORMATS = ("PNG", "JPEG", "WEBP")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: First bytes of image formats a user is likely to hand over by mistake (only to name them in errors).
_MAGIC = ((PNG_SIGNATURE, "PNG"), (b"\xff\xd8\xff", "JPEG"), (b"II*\x00", "TIFF"), (b"MM\x00*", "TIFF"),
          (b"%!PS", "EPS"), (b"\xc5\xd0\xd3\xc6", "EPS"), (b"GIF8", "GIF"), (b"BM", "BMP"), (b"%PDF", "PDF"),
          (b"\x00\x00\x00\x0cjP  ", "JPEG 2000"), (b"\x00\x00\x01\x00", "ICO"), (b"8BPS", "PSD"))


def sniff_format(head: bytes) -> str:
    """A format name for the first bytes of a file (``head``, 16 or more) without decoding it: one of
    :data:`_MAGIC`'s, WebP, or ``"unknown"``."""
    head = bytes(head)
    if head[:4] == b"RIFF" and head[8:12] == b"WEBP":
        return "WEBP"
    return next((name for magic, name in _MAGIC if head.startswith(magic)), "unknown")


def _open(data: bytes, formats: Sequence[str]) -> Image.Image:
    """``Image.open`` restricted to ``formats``, after a first-bytes check that they can match."""
    found = sniff_format(data[:16])
    names = " / ".join(formats)
    if found not in formats:
        raise ValueError(f"{found} data" if found != "unknown" else f"{len(data)} bytes with no {names} signature")
    try:
        im = Image.open(io.BytesIO(data), formats=list(formats))
        im.load()
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as err:
        raise ValueError(f"a broken {found} ({type(err).__name__}: {err})") from None
    return im


def _grey16_to_rgba(im: Image.Image) -> np.ndarray:
    """A 16-bit (or 32-bit integer) grey image -> uint8 RGBA, scaled (never clipped to white)."""
    grey = np.asarray(im, dtype=np.float64)
    top = 65535.0 if im.mode != "I" or grey.max() > 255 else 255.0
    g = np.clip(np.round(grey / top * 255.0), 0, 255).astype(np.uint8)
    return np.dstack([g, g, g, np.full_like(g, 255)])


def decode_rgba_png(data: bytes) -> np.ndarray:
    """A shard member's bytes -> RGBA uint8 ``(H, W, 4)``: PNG only (nothing but PIL's PNG decoder
    runs) and 8-bit RGBA only, as the shard format stores it; a ValueError says what it is otherwise
    (a PNG without alpha would read as covered everywhere)."""
    try:
        im = _open(bytes(data), SHARD_IMAGE_FORMATS)
    except ValueError as err:
        raise ValueError(f"not a PNG ({err})") from None
    with im:
        if im.mode != "RGBA":
            raise ValueError(f"a PNG of mode {im.mode}, not the 8-bit RGBA PNG of the shard format "
                             f"(bagdata.shards.format)")
        return np.asarray(im).copy()


def check_member_size(rgba: np.ndarray, member: str, meta: dict) -> np.ndarray:
    """``rgba`` if its size is the one ``meta`` (a sample's ``meta.json``) gives ``member``: ``rgb.png``
    a square of 2 x ``resolution`` (the 2x2 tile), ``cond.png`` a square of ``cond_resolution``; a
    size ``meta`` does not state is only held square. ValueError saying the sizes otherwise."""
    key = {"rgb.png": "resolution", "cond.png": "cond_resolution"}.get(member)
    if key is None:
        raise ValueError(f"{member}: not an image member of the shard format")
    h, w = rgba.shape[:2]
    stated = meta.get(key) if isinstance(meta, dict) else None
    want = None if stated is None else (2 * int(stated) if member == "rgb.png" else int(stated))
    if want is not None and (h, w) != (want, want):
        raise ValueError(f"{w}x{h} px, but meta.json's {key}={stated} makes it {want}x{want}")
    if h != w:
        raise ValueError(f"{w}x{h} px, not square")
    return rgba


def decode_image(source: bytes | str | Path, what: str = "image",
                 formats: Sequence[str] = USER_IMAGE_FORMATS) -> np.ndarray:
    """A user's image (bytes or a path) -> uint8 ``(H, W, 4)`` RGBA (grey, palette and 16-bit grey
    converted), decoded only if it is one of ``formats``; ValueError naming ``what`` (and the file)."""
    if isinstance(source, (str, Path)):
        path = Path(source).expanduser()
        if not path.is_file():
            raise ValueError(f"{what} {path}: no such file")
        what, data = f"{what} {path}", path.read_bytes()
    else:
        data = bytes(source)
    try:
        with _open(data, formats) as im:
            if im.mode in ("I;16", "I;16B", "I;16L", "I"):
                return _grey16_to_rgba(im)
            return np.asarray(im.convert("RGBA")).copy()
    except ValueError as err:
        raise ValueError(f"{what}: not a readable image ({err}; expected {' / '.join(formats)})") from None
