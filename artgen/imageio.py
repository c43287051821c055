"""Encoding of the per-view files to and from bytes: 8-bit PNG (Pillow), float EXR (OpenEXR).

Bytes in and out, so the same code writes view folders, tar shards and exports.
"""
from __future__ import annotations

import io

import numpy as np
import OpenEXR
from PIL import Image

#: zlib level for PNGs: 4 is within a few percent of 9 in size here and much faster.
PNG_LEVEL = 4


def encode_png(array: np.ndarray, level: int = PNG_LEVEL) -> bytes:
    """(H, W) uint8/uint16 or (H, W, 3|4) uint8 to PNG bytes."""
    array = np.ascontiguousarray(array)
    if array.dtype == np.uint16:
        image = Image.fromarray(array.astype(np.uint16), mode="I;16")
    elif array.dtype == np.uint8:
        image = Image.fromarray(array)
    else:
        raise TypeError(f"PNG needs uint8 or uint16 pixels, got {array.dtype}")
    out = io.BytesIO()
    image.save(out, format="PNG", compress_level=level)
    return out.getvalue()


def decode_png(data: bytes) -> np.ndarray:
    array = np.asarray(Image.open(io.BytesIO(data)))
    return array.astype(np.uint16) if array.dtype == np.int32 else array


def encode_exr(channels: dict[str, np.ndarray]) -> bytes:
    """Float32 (H, W) channels, ZIP-compressed scanline EXR (lossless)."""
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    data = {name: np.ascontiguousarray(a, dtype=np.float32) for name, a in channels.items()}
    out = io.BytesIO()
    OpenEXR.File(header, data).write(out)
    return out.getvalue()


def decode_exr(data: bytes) -> dict[str, np.ndarray]:
    exr = OpenEXR.File(io.BytesIO(data), separate_channels=True)
    return {name: np.asarray(ch.pixels) for name, ch in exr.channels().items()}


def read_exr(path: str) -> dict[str, np.ndarray]:
    exr = OpenEXR.File(str(path), separate_channels=True)
    return {name: np.asarray(ch.pixels) for name, ch in exr.channels().items()}
