"""Byte encoders of the dataset's pictures (deterministic; every encoder releases the GIL).

The PNGs are written here chunk by chunk, with one fixed row filter and zlib's deflate at level 1.
libpng's adaptive filter search (OpenCV) and Pillow take several times as long over the same
pixels, and encoding shares the cores with a software renderer. Any PNG decoder reads the result.

ISA-L's deflate (the ``isal`` package), 3–5× faster, was used until it was seen to be
nondeterministic: the same rows gave two different (both valid) deflate streams in two
processes, so a killed and resumed generation was not byte-identical to an uninterrupted one
(its level buffer is allocated uninitialised per call, and its hash table may start from what
the heap held). At 800×450 zlib costs about 4 ms more per camera (depth 3.9 against 1.1 ms,
instance ids 1.1 against 0.2 ms), on the helper threads.
"""

from __future__ import annotations

import struct
import zlib

import cv2
import numpy as np

from coperception_uavs import schema

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_FILTER_NONE, _FILTER_UP = 0, 2
_GREYSCALE, _PALETTE = 0, 3  # PNG colour types
_DEFLATE_LEVEL = 1
_PER_DEPTH_UNIT = np.float32(1 / schema.DEPTH_UNIT_M)
_SEMANTIC_PALETTE = bytes(schema.palette(schema.SEMANTIC_CLASSES))  # PLTE chunk bodies
_BEV_PALETTE = bytes(schema.palette(schema.BEV_CLASSES))


def versions() -> str:
    """The encoding libraries and their versions, which fix the bytes of the pictures."""
    return f"opencv {cv2.__version__}, zlib {zlib.ZLIB_RUNTIME_VERSION}"


def jpeg(rgb: np.ndarray, quality: int) -> bytes:
    """JPEG of an RGB image <uint8: H, W, 3>."""
    ok, buf = cv2.imencode(
        ".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality]
    )
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()


def semantic_png(ids: np.ndarray) -> bytes:
    """Palette PNG of semantic class ids <uint8: H, W> (the value of a pixel is its class id)."""
    return _palette_png(ids, _SEMANTIC_PALETTE)


def bev_png(ids: np.ndarray) -> bytes:
    """Palette PNG of BEV class ids <uint8: H, W>."""
    return _palette_png(ids, _BEV_PALETTE)


def uint16_png(values: np.ndarray, predict_up: bool = False) -> bytes:
    """16-bit greyscale PNG of <uint16: H, W> (instance ids; depth via :func:`depth_png`).

    ``predict_up`` selects the PNG "Up" filter, which suits smooth images such as depth.
    """
    height, width = values.shape
    raw = np.ascontiguousarray(values, dtype=">u2").view(np.uint8).reshape(height, 2 * width)
    rows = np.empty((height, 2 * width + 1), dtype=np.uint8)
    rows[:, 0] = _FILTER_UP if predict_up else _FILTER_NONE
    rows[:, 1:] = raw
    if predict_up:
        np.subtract(raw[1:], raw[:-1], out=rows[1:, 1:])  # uint8 arithmetic wraps, as PNG wants
    return _png(width, height, 16, _GREYSCALE, rows)


def depth_png(depth_m: np.ndarray) -> bytes:
    """Depth <float32: H, W> in metres as 16-bit PNG in units of schema.DEPTH_UNIT_M.

    0 = none: no surface (depth 0), or a depth the 16 bits cannot hold (beyond
    schema.DEPTH_MAX_M, negative, not finite), which is written as 0 rather than saturated.
    """
    scaled = np.asarray(depth_m, dtype=np.float32) * _PER_DEPTH_UNIT
    np.rint(scaled, out=scaled)
    scaled[~((scaled >= 0) & (scaled <= 65535))] = 0  # NaN fails both tests
    return uint16_png(scaled.astype(np.uint16), predict_up=True)


def _palette_png(ids: np.ndarray, palette: bytes) -> bytes:
    height, width = ids.shape
    rows = np.empty((height, width + 1), dtype=np.uint8)
    rows[:, 0] = _FILTER_NONE
    rows[:, 1:] = ids
    return _png(width, height, 8, _PALETTE, rows, palette)


def _png(
    width: int, height: int, bit_depth: int, colour_type: int, rows: np.ndarray,
    palette: bytes | None = None,
) -> bytes:  # fmt: skip
    """A PNG of filtered scanlines ``rows`` <uint8: H, 1 + W * bytes per pixel>."""
    header = struct.pack(">IIBBBBB", width, height, bit_depth, colour_type, 0, 0, 0)
    plte = _png_chunk(b"PLTE", palette) if palette is not None else b""
    return (
        _PNG_SIGNATURE
        + _png_chunk(b"IHDR", header)
        + plte
        + _png_chunk(b"IDAT", zlib.compress(rows, _DEFLATE_LEVEL))
        + _png_chunk(b"IEND", b"")
    )


def _png_chunk(tag: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + tag + body + struct.pack(">I", zlib.crc32(tag + body))
