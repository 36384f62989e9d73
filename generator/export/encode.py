"""Byte encoders of the dataset's pictures (deterministic; every encoder releases the GIL).

The PNGs are written here chunk by chunk, with one fixed row filter per picture kind and deflate at
level 1. libpng's adaptive filter search (OpenCV) and Pillow take several times as long over the
same pixels, and encoding shares the cores with a software renderer. Any PNG decoder reads the
result.

Two deflaters, each where it is the faster (paper flight 0, 25 cameras of one sample, 800×450):
- Depth, smooth: the "Sub" filter (a pixel less its left neighbour) and libdeflate (the
  ``deflate`` package, pinned: its output is a pure function of the input, the level and the
  libdeflate version). 2.6 ms and 132 kB per camera, against 5.0 ms and 143 kB with zlib, and
  6.0 ms and 166 kB with zlib after the "Up" filter used before.
- Semantic and instance ids, long runs of one value: no filter and zlib, which is faster there
  (instance ids 1.1 ms against libdeflate's 2.2 ms).

ISA-L's deflate (the ``isal`` package), faster still, was used until it was seen to be
nondeterministic: the same rows gave two different (both valid) deflate streams in two
processes, so a killed and resumed generation was not byte-identical to an uninterrupted one
(its level buffer is allocated uninitialised per call, and its hash table may start from what
the heap held).
"""

from __future__ import annotations

import struct
import zlib

import cv2
import deflate
import numpy as np

from coperception_uavs.core import schema

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_FILTER_NONE, _FILTER_SUB = 0, 1
_GREYSCALE, _PALETTE = 0, 3  # PNG colour types
_DEFLATE_LEVEL = 1
_PER_DEPTH_UNIT = np.float32(1 / schema.DEPTH_UNIT_M)
_SEMANTIC_PALETTE = bytes(schema.palette(schema.SEMANTIC_CLASSES))  # PLTE chunk bodies
_BEV_PALETTE = bytes(schema.palette(schema.BEV_CLASSES))


def versions() -> str:
    """The encoding libraries and their versions, which fix the bytes of the pictures."""
    return (
        f"opencv {cv2.__version__}, zlib {zlib.ZLIB_RUNTIME_VERSION}, "
        f"deflate (libdeflate) {deflate.__version__}"
    )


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


def uint16_png(values: np.ndarray, smooth: bool = False) -> bytes:
    """16-bit greyscale PNG of <uint16: H, W> (instance ids; depth via :func:`depth_png`).

    ``smooth`` selects the PNG "Sub" filter and libdeflate, which suit smooth images such as
    depth (see the module's notes).
    """
    height, width = values.shape
    raw = np.ascontiguousarray(values, dtype=">u2").view(np.uint8).reshape(height, 2 * width)
    rows = np.empty((height, 2 * width + 1), dtype=np.uint8)
    rows[:, 0] = _FILTER_SUB if smooth else _FILTER_NONE
    rows[:, 1:] = raw
    if not smooth:
        return _png(width, height, 16, _GREYSCALE, zlib.compress(rows, _DEFLATE_LEVEL))
    # Sub: each byte less the byte of the pixel to its left (2 bytes a pixel; uint8 arithmetic
    # wraps, as PNG wants); a row's first pixel stays as it is.
    np.subtract(raw[:, 2:], raw[:, :-2], out=rows[:, 3:])
    return _png(width, height, 16, _GREYSCALE, deflate.zlib_compress(rows, _DEFLATE_LEVEL))


def depth_png(depth_m: np.ndarray) -> bytes:
    """Depth <float32: H, W> in metres as 16-bit PNG in units of schema.DEPTH_UNIT_M.

    0 = none: no surface (depth 0), or a depth the 16 bits cannot hold (beyond
    schema.DEPTH_MAX_M, negative, not finite), which is written as 0 rather than saturated.
    """
    scaled = np.asarray(depth_m, dtype=np.float32) * _PER_DEPTH_UNIT
    np.rint(scaled, out=scaled)
    scaled[~((scaled >= 0) & (scaled <= 65535))] = 0  # NaN fails both tests
    return uint16_png(scaled.astype(np.uint16), smooth=True)


def _palette_png(ids: np.ndarray, palette: bytes) -> bytes:
    height, width = ids.shape
    rows = np.empty((height, width + 1), dtype=np.uint8)
    rows[:, 0] = _FILTER_NONE
    rows[:, 1:] = ids
    return _png(width, height, 8, _PALETTE, zlib.compress(rows, _DEFLATE_LEVEL), palette)


def _png(
    width: int,
    height: int,
    bit_depth: int,
    colour_type: int,
    idat: bytes,
    palette: bytes | None = None,
) -> bytes:
    """A PNG of one zlib stream ``idat`` of the filtered scanlines."""
    header = struct.pack(">IIBBBBB", width, height, bit_depth, colour_type, 0, 0, 0)
    plte = _png_chunk(b"PLTE", palette) if palette is not None else b""
    return (
        _PNG_SIGNATURE
        + _png_chunk(b"IHDR", header)
        + plte
        + _png_chunk(b"IDAT", idat)
        + _png_chunk(b"IEND", b"")
    )


def _png_chunk(tag: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + tag + body + struct.pack(">I", zlib.crc32(tag + body))
