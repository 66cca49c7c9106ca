"""The shard members' encoders (issue #26: ISA-L deflate, "Up"-filtered PNG rows, a one-member zip written
directly) against independent oracles: PIL's and zlib's decoders, :mod:`zipfile`'s own bytes, numpy's
npz reader and a naive float64 quantisation."""

from __future__ import annotations

import io
import struct
import zipfile
import zlib

import numpy as np
import pytest
from PIL import Image

from bagdata.decoders import decode_rgba_png
from bagdata.shards import format as F


def _images():
    rng = np.random.default_rng(26)
    noise = rng.integers(0, 256, (37, 53, 4), dtype=np.uint8)  # every byte value, odd sizes
    flat = np.zeros((64, 64, 4), np.uint8)
    flat[..., :3] = 255  # a white, fully transparent background ...
    flat[20:40, 10:50] = (200, 30, 90, 255)  # ... with an opaque patch and a soft edge
    flat[19, 10:50] = (120, 18, 54, 128)
    one_row = rng.integers(0, 256, (1, 7, 4), dtype=np.uint8)
    return [noise, flat, one_row]


@pytest.mark.parametrize("image", _images(), ids=["noise", "patch", "one-row"])
def test_png_decodes_to_the_image_it_encodes(image):
    data = F.encode_png(image)
    assert data.startswith(b"\x89PNG\r\n\x1a\n")
    with Image.open(io.BytesIO(data)) as im:
        assert im.format == "PNG" and im.mode == "RGBA" and im.size == image.shape[1::-1]
        im.verify()  # chunk CRCs
    assert np.array_equal(np.asarray(Image.open(io.BytesIO(data))), image)
    assert np.array_equal(decode_rgba_png(data), image)  # the shards' own PNG decoder


def test_png_rows_are_up_filtered_and_zlib_inflates_them():
    image = _images()[0]
    data = F.encode_png(image)
    length, kind = struct.unpack(">I4s", data[33:41])  # the chunk after the signature and IHDR
    assert kind == b"IDAT"
    raw = np.frombuffer(zlib.decompress(data[41:41 + length]), np.uint8).reshape(image.shape[0], -1)
    assert (raw[:, 0] == 2).all()
    rows = image.reshape(image.shape[0], -1).astype(np.int64)
    expect = np.concatenate([rows[:1], rows[1:] - rows[:-1]]) % 256  # naive Up filter
    assert np.array_equal(raw[:, 1:], expect)


def test_png_refuses_what_is_not_rgba_uint8():
    with pytest.raises(ValueError, match="RGBA"):
        F.encode_png(np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(ValueError, match="RGBA"):
        F.encode_png(np.zeros((4, 4, 4), np.float32))


def test_one_member_zip_is_what_zipfile_writes():
    data = np.random.default_rng(3).integers(0, 50, 9000, dtype=np.uint16).tobytes()
    ref = io.BytesIO()
    with zipfile.ZipFile(ref, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        info = zipfile.ZipInfo("xyz.npy", date_time=(1980, 1, 1, 0, 0, 0))
        info.compress_type = zipfile.ZIP_DEFLATED
        zf.writestr(info, data, compresslevel=1)
    deflate = zlib.compressobj(1, zlib.DEFLATED, -15)  # zipfile's own compressor at that level
    assert F.zip_one_deflated("xyz.npy", data, deflate.compress(data) + deflate.flush()) == ref.getvalue()


def test_xyz_npz_holds_the_quantised_tile():
    rng = np.random.default_rng(5)
    xyz = rng.random((16, 16, 4)).astype(np.float32)
    xyz[..., 3] = rng.random((16, 16)) < 0.5
    xyz[0, 0, :3] = (0.0, 1.0, 0.5)
    naive = np.rint(xyz.astype(np.float64) * 65535.0).astype(np.uint16)
    assert np.array_equal(F.quantize_xyz(xyz), naive)
    assert np.array_equal(F.quantize_xyz(xyz.astype(np.float64)), naive)
    member = F.encode_xyz(xyz)
    with zipfile.ZipFile(io.BytesIO(member)) as zf:
        assert zf.testzip() is None and zf.namelist() == ["xyz.npy"]
    with np.load(io.BytesIO(member), allow_pickle=False) as z:
        assert z["xyz"].dtype == np.uint16 and np.array_equal(z["xyz"], naive)
    assert np.array_equal(F.decode_xyz(member), naive.astype(np.float32) / np.float32(65535))
    assert F.encode_xyz(xyz) == member  # deterministic
