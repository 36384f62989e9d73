"""Reading the dataset's pictures: one decoder, and the one check that a picture is complete.

libjpeg decodes a truncated JPEG with a warning that names no file and paints the missing rows
grey, so the last bytes of a picture are checked before it is decoded (a JPEG ends with its EOI
marker, a PNG with its IEND chunk). ``cpuav validate`` runs the same check without decoding.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from coperception_uavs.core.errors import DatasetError

#: The bytes a complete picture ends with, by format (the names PIL gives them).
IMAGE_ENDS = {"JPEG": b"\xff\xd9", "PNG": b"IEND\xaeB`\x82"}
#: How many bytes of a picture's end :func:`is_complete` needs.
TAIL_BYTES = max(len(end) for end in IMAGE_ENDS.values())
_SUFFIX_FORMATS = {".jpg": "JPEG", ".jpeg": "JPEG", ".png": "PNG"}


def is_complete(tail: bytes, image_format: str | None) -> bool:
    """Whether a picture of ``image_format`` ("JPEG", "PNG"; others always pass) whose last
    bytes are ``tail`` (at least :data:`TAIL_BYTES` of them) ends as a complete file does."""
    end = IMAGE_ENDS.get(image_format or "")
    return end is None or tail.endswith(end)


def read_image(path: str | Path, flags: int = cv2.IMREAD_COLOR) -> np.ndarray:
    """The picture at ``path`` as ``cv2.imdecode`` gives it for ``flags`` (BGR for colour).

    :raises DatasetError: naming the file, when it is missing, unreadable, truncated or does not
        decode.
    """
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as e:
        raise DatasetError(f"cannot read image {path} ({e.strerror or e})") from None
    image_format = _SUFFIX_FORMATS.get(Path(path).suffix.lower())
    if not is_complete(data[-TAIL_BYTES:].tobytes(), image_format):
        raise DatasetError(f"image {path} is truncated (no end-of-image marker)")
    image = cv2.imdecode(data, flags)
    if image is None:
        raise DatasetError(f"cannot decode image {path}")
    return image
