"""Byte encoders of the dataset's pictures (deterministic; OpenCV and Pillow release the GIL)."""

from __future__ import annotations

import io as _io
import struct
import zlib

import cv2
import numpy as np
from PIL import Image

from coperception_uavs import schema

_SEMANTIC_PALETTE = schema.semantic_palette()
_BEV_PALETTE = [0] * 768
for _c in schema.BEV_CLASSES:
    _BEV_PALETTE[3 * _c.id : 3 * _c.id + 3] = _c.color
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_FILTER_NONE, _FILTER_UP = 0, 2


def jpeg(rgb: np.ndarray, quality: int) -> bytes:
    """JPEG of an RGB image <uint8: H, W, 3>."""
    ok, buf = cv2.imencode(
        ".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality]
    )
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()


def _palette_png(ids: np.ndarray, palette: list[int]) -> bytes:
    ids = np.ascontiguousarray(ids, dtype=np.uint8)
    image = Image.frombytes("P", (ids.shape[1], ids.shape[0]), ids.tobytes())
    image.putpalette(palette)
    out = _io.BytesIO()
    image.save(out, format="PNG", compress_level=1)
    return out.getvalue()


def semantic_png(ids: np.ndarray) -> bytes:
    """Palette PNG of semantic class ids <uint8: H, W> (the value of a pixel is its class id)."""
    return _palette_png(ids, _SEMANTIC_PALETTE)


def bev_png(ids: np.ndarray) -> bytes:
    """Palette PNG of BEV class ids <uint8: H, W>."""
    return _palette_png(ids, _BEV_PALETTE)


def uint16_png(values: np.ndarray, predict_up: bool = False) -> bytes:
    """16-bit greyscale PNG of <uint16: H, W> (instance ids; depth via :func:`depth_png`).

    Written directly (zlib level 1, one fixed row filter) because libpng's adaptive filter
    search makes OpenCV's 16-bit encoder 3–5× slower; any PNG decoder reads the result.
    ``predict_up`` selects the PNG "Up" filter, which suits smooth images such as depth.
    """
    height, width = values.shape
    raw = np.ascontiguousarray(values, dtype=">u2").view(np.uint8).reshape(height, 2 * width)
    rows = np.empty((height, 2 * width + 1), dtype=np.uint8)
    rows[:, 0] = _FILTER_UP if predict_up else _FILTER_NONE
    rows[:, 1:] = raw
    if predict_up:
        np.subtract(raw[1:], raw[:-1], out=rows[1:, 1:])  # uint8 arithmetic wraps, as PNG wants
    header = struct.pack(">IIBBBBB", width, height, 16, 0, 0, 0, 0)  # 16-bit greyscale
    return (
        _PNG_SIGNATURE
        + _png_chunk(b"IHDR", header)
        + _png_chunk(b"IDAT", zlib.compress(rows.tobytes(), 1))
        + _png_chunk(b"IEND", b"")
    )


def _png_chunk(tag: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + tag + body + struct.pack(">I", zlib.crc32(tag + body))


def depth_png(depth_m: np.ndarray) -> bytes:
    """Depth <float32: H, W> in metres as 16-bit PNG in units of schema.DEPTH_UNIT_M.

    0 = none: no surface (depth 0), or a depth the 16 bits cannot hold (beyond
    schema.DEPTH_MAX_M, negative, not finite), which is written as 0 rather than saturated.
    """
    scaled = np.rint(np.asarray(depth_m, dtype=np.float64) / schema.DEPTH_UNIT_M)
    held = np.isfinite(scaled) & (scaled >= 0) & (scaled <= 65535)
    return uint16_png(np.where(held, scaled, 0).astype(np.uint16), predict_up=True)
