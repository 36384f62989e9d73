"""The one owner of MuJoCo's GL backend (``MUJOCO_GL``) and of the process's OpenGL contexts.

mujoco picks its GL backend when it is first imported. This module sets ``MUJOCO_GL`` (headless
EGL unless the caller chose one) before it imports mujoco, and ``generator.render`` imports it
before any of its modules, so the backend never depends on which module a caller imports first.
"""

from __future__ import annotations

import logging
import os
import sys

log = logging.getLogger(__name__)

if "mujoco" in sys.modules and "MUJOCO_GL" not in os.environ:
    log.warning("mujoco was imported before generator.render: its GL backend is mujoco's default")
os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402

_CONTEXTS: dict[tuple[int, int], mujoco.GLContext] = {}


def context(width: int, height: int) -> mujoco.GLContext:
    """The process's OpenGL context for this image size, created once and reused by every
    renderer (creating and freeing one per flight leaks a few MiB each time in Mesa)."""
    if (width, height) not in _CONTEXTS:
        _CONTEXTS[width, height] = mujoco.GLContext(width, height)
    return _CONTEXTS[width, height]
