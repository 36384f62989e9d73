"""CoPerception-UAVs toolkit: shared core (configs, schema, geometry, tokens, I/O, CLI).

This package never imports torch, mujoco, ``generator``, ``devkit`` or ``model``.
"""

__version__ = "0.1.0"
