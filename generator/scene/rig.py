"""The per-UAV camera rig: channels, intrinsics and camera→body extrinsics (pure numpy)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coperception_uavs.core import geometry, schema
from coperception_uavs.core.config import RigConfig


@dataclass(frozen=True)
class Camera:
    """One rig camera. ``rotation`` is camera(OpenCV)→body; ``translation`` in the body frame."""

    direction: str
    width: int
    height: int
    intrinsic: np.ndarray  # <float: 3, 3>
    rotation: np.ndarray  # <float: 3, 3>
    translation: np.ndarray  # <float: 3>

    @property
    def cam_to_body(self) -> np.ndarray:
        return geometry.make_transform(self.rotation, self.translation)

    @property
    def quaternion(self) -> np.ndarray:
        return geometry.matrix_to_quat(self.rotation)

    @property
    def fovy_deg(self) -> float:
        """Vertical field of view, as MuJoCo's camera ``fovy`` takes it."""
        return float(np.degrees(2 * np.arctan(self.height / 2 / self.intrinsic[1, 1])))


#: Lens offsets from the body origin (metres): cameras sit slightly out from the airframe.
_LENS_OFFSET_M = 0.12


def build_rig(cfg: RigConfig) -> tuple[Camera, ...]:
    """The five cameras of one UAV, in :data:`schema.DIRECTIONS` order."""
    k = geometry.intrinsic_matrix(cfg.width, cfg.height, cfg.hfov_deg)
    cameras = []
    for direction in schema.DIRECTIONS:
        yaw, pitch = schema.RIG_MOUNTS[direction]
        rotation = geometry.camera_mount_rotation(yaw, pitch)
        optical_axis = rotation[:, 2]
        translation = np.array([0.0, 0.0, -0.05]) + _LENS_OFFSET_M * np.array(
            [*optical_axis[:2], 0.0]
        )
        translation = np.round(translation, 9) + 0.0  # drop float dust such as 7e-18
        cameras.append(Camera(direction, cfg.width, cfg.height, k, rotation, translation))
    return tuple(cameras)
