"""Picture encoders round-trip exactly through the decoders users have (OpenCV, Pillow)."""

from __future__ import annotations

import io as _io

import cv2
import numpy as np
from PIL import Image

from coperception_uavs.core import schema
from generator.export import encode


def test_semantic_png_holds_class_ids_with_the_palette() -> None:
    ids = np.random.default_rng(0).integers(
        0, len(schema.SEMANTIC_CLASSES), (45, 80), dtype=np.uint8
    )
    image = Image.open(_io.BytesIO(encode.semantic_png(ids)))
    assert image.mode == "P"
    np.testing.assert_array_equal(np.asarray(image), ids)
    palette = image.getpalette()[: 3 * len(schema.SEMANTIC_CLASSES)]
    assert palette == [v for c in schema.SEMANTIC_CLASSES for v in c.color]


def test_palette_pngs_decode_to_their_class_colours_in_opencv() -> None:
    """OpenCV expands a palette PNG to colours: each pixel must show its class's colour."""
    rng = np.random.default_rng(3)
    for encoder, classes in (
        (encode.semantic_png, schema.SEMANTIC_CLASSES),
        (encode.bev_png, schema.BEV_CLASSES),
    ):
        ids = rng.choice([c.id for c in classes], (33, 50)).astype(np.uint8)
        colours = {c.id: c.color for c in classes}
        bgr = cv2.imdecode(np.frombuffer(encoder(ids), np.uint8), cv2.IMREAD_COLOR)
        expected = np.array([[colours[i] for i in row] for row in ids], dtype=np.uint8)
        np.testing.assert_array_equal(bgr[..., ::-1], expected)


def test_uint16_and_depth_pngs_round_trip() -> None:
    rng = np.random.default_rng(1)
    inst = rng.integers(0, 65535, (45, 80), dtype=np.uint16)
    back = cv2.imdecode(np.frombuffer(encode.uint16_png(inst), np.uint8), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(back, inst)
    depth = rng.uniform(0, 600, (45, 80)).astype(np.float32)
    depth[0, 0] = 0.0
    raw = cv2.imdecode(np.frombuffer(encode.depth_png(depth), np.uint8), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and raw[0, 0] == 0
    np.testing.assert_allclose(
        raw.astype(np.float32) * schema.DEPTH_UNIT_M, depth, atol=schema.DEPTH_UNIT_M / 2 + 1e-4
    )


def test_depth_beyond_the_16_bit_range_is_written_as_none() -> None:
    """655.35 m (65535 units) is the deepest depth held; deeper, negative or non-finite depths
    are 0 ("none", as schema.DEPTH_UNIT_M documents), never a saturated 65535."""
    depth = np.array(
        [
            [0.0, 0.01, 655.0, 655.35, 655.354],  # held (655.354 rounds to 65535)
            [655.356, 700.0, 1e6, np.inf, np.nan],  # beyond: 65536 units and more
            [-0.5, -np.inf, 123.456, 1e-3, 654.5],
        ],
        dtype=np.float32,
    )
    raw = cv2.imdecode(np.frombuffer(encode.depth_png(depth), np.uint8), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(
        raw, [[0, 1, 65500, 65535, 65535], [0, 0, 0, 0, 0], [0, 0, 12346, 0, 65450]]
    )
    assert schema.DEPTH_MAX_M == 655.35


def test_jpeg_is_deterministic_and_decodes_to_the_image() -> None:
    rgb = np.zeros((45, 80, 3), np.uint8)
    rgb[:, :40] = (200, 30, 30)
    data = encode.jpeg(rgb, 92)
    assert data == encode.jpeg(rgb, 92)
    back = cv2.cvtColor(
        cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB
    )
    assert np.abs(back.astype(int) - rgb).mean() < 3


def test_uint16_png_decodes_identically_in_pillow_and_opencv() -> None:
    values = np.random.default_rng(2).integers(0, 65535, (7, 13), dtype=np.uint16)
    for smooth in (False, True):
        data = encode.uint16_png(values, smooth=smooth)
        np.testing.assert_array_equal(
            cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED), values
        )
        np.testing.assert_array_equal(
            np.asarray(Image.open(_io.BytesIO(data))).astype(np.uint16), values
        )
