"""What export reads of a flight's scene: small protocols instead of the scene's classes.

:mod:`generator.scene` records satisfy them (``Vehicle``, ``VehicleStates``, ``Solid``, ``Town``);
so does any stand-in with the same attributes, which is how the tests build tiny worlds.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np


class VehicleRecord(Protocol):
    """A vehicle of the flight (``generator.scene.vehicles.Vehicle``)."""

    @property
    def instance(self) -> int: ...

    @property
    def size(self) -> tuple[float, float, float]:
        """[w, l, h] metres."""
        ...


class VehiclePoses(Protocol):
    """The vehicles' poses at one time (``generator.scene.traffic.VehicleStates``)."""

    @property
    def xy(self) -> np.ndarray:
        """<float: V, 2> global centres."""
        ...

    @property
    def yaw(self) -> np.ndarray:
        """<float: V> headings."""
        ...


class SolidRecord(Protocol):
    """A static primitive of the town (``generator.scene.blocks.Solid``)."""

    @property
    def semantic(self) -> int: ...

    @property
    def shape(self) -> str: ...

    @property
    def center(self) -> np.ndarray: ...

    @property
    def half_size(self) -> np.ndarray: ...

    @property
    def yaw(self) -> float: ...


class TownGround(Protocol):
    """The town's ground raster and solids (``generator.scene.town.Town``)."""

    @property
    def extent_m(self) -> float: ...

    @property
    def m_per_px(self) -> float: ...

    @property
    def ground_classes(self) -> np.ndarray:
        """<uint8: P, P> semantic ids, ``north_up`` (row 0 north, column 0 west)."""
        ...

    @property
    def solids(self) -> Sequence[SolidRecord]: ...
