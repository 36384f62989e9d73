"""MuJoCo: the compiled world of a flight and its offscreen renderer (reads ``generator.scene``).

:mod:`generator.render.gl` is imported first: it chooses the GL backend before mujoco loads.
"""

from generator.render import gl  # noqa: F401
