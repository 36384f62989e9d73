"""The one owner of MuJoCo's GL backend (``MUJOCO_GL``) and of the process's OpenGL contexts.

mujoco picks its GL backend when it is first imported. This module sets ``MUJOCO_GL`` (headless
EGL unless the caller chose one) before it imports mujoco, and ``generator.render`` imports it
before any of its modules, so the backend never depends on which module a caller imports first.
"""

from __future__ import annotations

import functools
import logging
import os
import sys

log = logging.getLogger(__name__)

if "mujoco" in sys.modules and "MUJOCO_GL" not in os.environ:
    log.warning("mujoco was imported before generator.render: its GL backend is mujoco's default")
os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402

#: ``MjrContext.readPixelFormat`` values: GL_RGB (3 bytes a pixel) and GL_RGBA (one 32-bit word).
READ_RGB, READ_RGBA = 0x1907, 0x1908

_CONTEXTS: dict[tuple[int, int], mujoco.GLContext] = {}


def context(width: int, height: int) -> mujoco.GLContext:
    """The process's OpenGL context for this image size, created once and reused by every
    renderer (creating and freeing one per flight leaks a few MiB each time in Mesa)."""
    if (width, height) not in _CONTEXTS:
        _CONTEXTS[width, height] = mujoco.GLContext(width, height)
    return _CONTEXTS[width, height]


def apply_fog(context: mujoco.MjrContext) -> None:
    """Set the current GL context's fog range to ``context``'s model.

    ``mjr_makeContext`` sets ``GL_FOG_START``/``GL_FOG_END`` once, as state of the whole GL
    context, and ``mjr_render`` restores only the fog colour; renderers share one GL context, so
    without this a renderer made later (a different model's fog range) changes every other live
    renderer's RGB. Call it with the context current, before each render that draws fog.
    """
    from OpenGL import GL

    GL.glFogi(GL.GL_FOG_MODE, GL.GL_LINEAR)
    GL.glFogf(GL.GL_FOG_START, context.fogStart)
    GL.glFogf(GL.GL_FOG_END, context.fogEnd)


@functools.cache
def renderer() -> str | None:
    """The OpenGL renderer and version strings of this process's GL backend (pixels depend on
    them), e.g. ``"llvmpipe (LLVM 15.0.6, 256 bits); 4.5 (Compatibility Profile) Mesa 22.3.6"``;
    ``None`` where no GL context can be made here."""
    from OpenGL import GL  # PyOpenGL, which mujoco's own GL backends use

    ctx = next(iter(_CONTEXTS.values()), None)  # renderers bind their own context before drawing
    temporary = None
    try:
        if ctx is None:
            ctx = temporary = mujoco.GLContext(1, 1)
        ctx.make_current()
        strings = [GL.glGetString(name) for name in (GL.GL_RENDERER, GL.GL_VERSION)]
    except Exception as e:  # no display, no EGL device, no driver: each backend fails its own way
        log.info("no OpenGL renderer string: %s", e)
        return None
    finally:
        if temporary is not None:
            temporary.free()
    return "; ".join(s.decode() for s in strings if s)
