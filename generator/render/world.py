"""Builds the MuJoCo world of one flight from the pure description (town, vehicles, rig).

The model is compiled once per flight; :meth:`World.set_state` then only moves mocap bodies
(vehicles and UAVs) and recomputes kinematics, so rendering a timestamp never recompiles.

Geom groups: static world (ground, solids) in :data:`STATIC_GROUP`, vehicles in
:data:`VEHICLE_GROUP`, UAV airframes in :data:`UAV_GROUP` (hidden from every rig camera).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from coperception_uavs.core import geometry, schema
from coperception_uavs.core.config import RenderConfig
from generator.scene import appearance
from generator.scene.appearance import FACADES, FlightLook, Lighting, Part
from generator.scene.rig import Camera
from generator.scene.town import Solid, Town
from generator.scene.traffic import Vehicle, VehicleStates
from generator.scene.vehicles import body_parts

STATIC_GROUP, VEHICLE_GROUP, UAV_GROUP = 0, 1, 3

#: Closest distance the cameras can see (metres); the far plane follows the town's size.
_ZNEAR_M = 0.1

_SHAPES = {
    "box": mujoco.mjtGeom.mjGEOM_BOX,
    "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
    "ellipsoid": mujoco.mjtGeom.mjGEOM_ELLIPSOID,
}

#: Colours of the vehicle finishes that are not paint (generator.scene.vehicles.BodyPart).
_FINISH_RGBA = {
    "glass": (0.08, 0.1, 0.13, 1.0),
    "tyre": (0.05, 0.05, 0.05, 1.0),
    "trim": (0.2, 0.2, 0.21, 1.0),
}


@dataclass(frozen=True)
class World:
    """A compiled flight world.

    ``geom_semantic`` <uint8: ngeom> and ``geom_instance`` <uint16: ngeom> map geom ids to
    semantic class / vehicle instance (0 = none); the ground geom's semantic comes from
    ``town.ground_classes`` per pixel, see :mod:`generator.render.renderer`.
    """

    model: mujoco.MjModel
    data: mujoco.MjData
    town: Town
    vehicles: tuple[Vehicle, ...]
    rig: tuple[Camera, ...]
    num_uavs: int
    geom_semantic: np.ndarray
    geom_instance: np.ndarray
    ground_geom: int
    vehicle_mocap: np.ndarray  # <int: V> mocap index of each vehicle body
    uav_mocap: np.ndarray  # <int: N> mocap index of each UAV body
    uav_geoms: np.ndarray  # <int: G> geom ids of all UAV airframes
    camera_names: tuple[str, ...]  # every rig channel, UAV-major, schema.DIRECTIONS order
    fog: bool  # the RGB pass draws the look's fog (never the segmentation pass)
    geom_alpha: np.ndarray  # <float32: G> compiled geom alphas (renderers' culling edits rgba)

    def camera(self, channel: str) -> Camera:
        """The rig camera behind ``channel``."""
        direction, _ = schema.parse_channel(channel)
        return self.rig[schema.DIRECTIONS.index(direction)]

    def set_state(
        self,
        vehicle_states: VehicleStates,
        uav_positions: np.ndarray,
        uav_quaternions: np.ndarray,
    ) -> None:
        """Move vehicles and UAVs; ``uav_positions`` <float: N, 3>, ``uav_quaternions`` <N, 4>."""
        uav_positions = np.asarray(uav_positions, dtype=float)
        uav_quaternions = np.asarray(uav_quaternions, dtype=float)
        if uav_positions.shape != (self.num_uavs, 3) or uav_quaternions.shape != (self.num_uavs, 4):
            raise ValueError(
                f"expected UAV poses [{self.num_uavs}, 3] and [{self.num_uavs}, 4], got "
                f"{uav_positions.shape} and {uav_quaternions.shape}"
            )
        if len(vehicle_states.yaw) != len(self.vehicles):
            raise ValueError(
                f"expected {len(self.vehicles)} vehicle states, got {len(vehicle_states.yaw)}"
            )
        if self.vehicles:
            self.data.mocap_pos[self.vehicle_mocap] = vehicle_states.centers(self.vehicles)
            self.data.mocap_quat[self.vehicle_mocap] = vehicle_states.quaternions()
        self.data.mocap_pos[self.uav_mocap] = uav_positions
        self.data.mocap_quat[self.uav_mocap] = uav_quaternions
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)


def build_world(
    town: Town,
    vehicles: Sequence[Vehicle],
    num_uavs: int,
    rig: Sequence[Camera],
    render_cfg: RenderConfig,
    look: FlightLook | None = None,
) -> World:
    """Compile the world of one flight: ground, solids, vehicles (mocap), UAVs with their cameras.

    ``look`` (generator.scene.appearance) gives light, weather, facades, roofs and vehicle bodies;
    ``None`` is :func:`~generator.scene.appearance.plain_look`.
    """
    if num_uavs < 1:
        raise ValueError(f"num_uavs must be >= 1, got {num_uavs}")
    look = appearance.plain_look(town, tuple(vehicles)) if look is None else look
    if len(look.bodies) != len(vehicles) or len(look.town.parts) != len(town.solids):
        raise ValueError("the look was made for another town or fleet")
    spec = mujoco.MjSpec()
    spec.modelname = f"town_{town.style}"
    _set_visual(spec, town, rig, render_cfg, look.lighting)
    semantic: dict[str, int] = {"ground": 0}
    instance: dict[str, int] = {}
    _add_ground(spec, town)
    _add_facade_materials(spec)
    for i, (solid, parts) in enumerate(zip(town.solids, look.town.parts, strict=True)):
        for name in _add_solid(spec, solid, parts, f"solid_{i}"):
            semantic[name] = solid.semantic
    for vehicle, body, paint in zip(vehicles, look.bodies, look.paints, strict=True):
        for name in _add_vehicle(spec, vehicle, body, paint):
            semantic[name] = schema.SEM[vehicle.category]
            instance[name] = vehicle.instance
    uav_geom_names = [name for k in range(num_uavs) for name in _add_uav(spec, k, rig)]
    model = spec.compile()
    data = mujoco.MjData(model)
    return World(
        model=model,
        data=data,
        town=town,
        vehicles=tuple(vehicles),
        rig=tuple(rig),
        num_uavs=num_uavs,
        geom_semantic=_lookup(model, semantic, np.uint8),
        geom_instance=_lookup(model, instance, np.uint16),
        ground_geom=model.geom("ground").id,
        vehicle_mocap=_mocap_ids(model, [f"vehicle_{v.instance}" for v in vehicles]),
        uav_mocap=_mocap_ids(model, [f"uav_{k}" for k in range(num_uavs)]),
        uav_geoms=np.array([model.geom(n).id for n in uav_geom_names], dtype=int),
        camera_names=tuple(
            schema.channel_name(cam.direction, k) for k in range(num_uavs) for cam in rig
        ),
        fog=look.lighting.fog_end_m > 0,
        geom_alpha=model.geom_rgba[:, 3].copy(),
    )


def _set_visual(
    spec: mujoco.MjSpec,
    town: Town,
    rig: Sequence[Camera],
    render_cfg: RenderConfig,
    lighting: Lighting,
) -> None:
    """Offscreen buffer, clipping planes, the look's sun, ambient light, sky gradient and fog."""
    spec.visual.global_.offwidth = max(cam.width for cam in rig)
    spec.visual.global_.offheight = max(cam.height for cam in rig)
    # Clip planes and fog are relative to stat.extent; fix the extent so they are absolute metres.
    spec.stat.extent = float(town.extent_m)
    spec.visual.map.znear = _ZNEAR_M / town.extent_m
    spec.visual.map.zfar = 3.0
    spec.visual.headlight.ambient = list(lighting.ambient_rgb)
    spec.visual.headlight.diffuse = list(lighting.headlight_rgb)
    spec.visual.headlight.specular = [0.0, 0.0, 0.0]
    spec.visual.quality.shadowsize = 8192 if render_cfg.shadows else 0
    spec.visual.quality.offsamples = render_cfg.msaa_samples
    spec.visual.map.fogstart = lighting.fog_start_m / town.extent_m
    spec.visual.map.fogend = max(lighting.fog_end_m, lighting.fog_start_m + 1.0) / town.extent_m
    spec.visual.rgba.fog = [*lighting.fog_rgb, 1.0]
    spec.visual.map.haze = lighting.haze
    spec.visual.rgba.haze = [*lighting.sky_horizon_rgb, 1.0]
    spec.add_texture(
        name="sky",
        type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        rgb1=list(lighting.sky_top_rgb),
        rgb2=list(lighting.sky_horizon_rgb),
        width=256,
        height=256,
    )
    sun_dir = np.asarray(lighting.sun_direction)
    spec.worldbody.add_light(
        name="sun",
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        pos=-sun_dir * town.extent_m,
        dir=sun_dir,
        diffuse=list(lighting.sun_rgb),
        specular=[0.05, 0.05, 0.05],
        castshadow=render_cfg.shadows,
    )


def _add_ground(spec: mujoco.MjSpec, town: Town) -> None:
    """One plane over the town, textured once with ``town.ground_rgb`` (row 0 = north edge)."""
    rows, cols, _ = town.ground_rgb.shape
    texture = spec.add_texture(
        name="ground", type=mujoco.mjtTexture.mjTEXTURE_2D, width=cols, height=rows, nchannel=3
    )
    texture.data = np.ascontiguousarray(town.ground_rgb, dtype=np.uint8).tobytes()
    material = spec.add_material(name="ground", specular=0.0, shininess=0.0, reflectance=0.0)
    material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "ground"
    half = town.extent_m / 2
    spec.worldbody.add_geom(
        name="ground",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[half, half, 1.0],
        material="ground",
        group=STATIC_GROUP,
        contype=0,
        conaffinity=0,
    )


def _add_facade_materials(spec: mujoco.MjSpec) -> None:
    """One texture and material per facade kind; ``texuniform`` repeats the tile every bay and
    floor in metres (MuJoCo repeats a uniform texture ``texrepeat`` times per half size)."""
    for kind, facade in FACADES.items():
        tile = appearance.facade_tile(facade)
        texture = spec.add_texture(
            name=f"facade_{kind}",
            type=mujoco.mjtTexture.mjTEXTURE_2D,
            width=tile.shape[1],
            height=tile.shape[0],
            nchannel=3,
        )
        texture.data = np.ascontiguousarray(tile).tobytes()
        material = spec.add_material(
            name=f"facade_{kind}",
            texrepeat=[2.0 / facade.bay_m, 2.0 / facade.floor_m],
            texuniform=True,
            specular=0.1,
            shininess=0.2,
            reflectance=0.0,
        )
        material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = f"facade_{kind}"


def _add_solid(
    spec: mujoco.MjSpec, solid: Solid, parts: tuple[Part, ...] | None, name: str
) -> list[str]:
    """The solid as one geom, or as its look's parts (``name_0``, ``name_1``, ...)."""
    common = {"group": STATIC_GROUP, "contype": 0, "conaffinity": 0}
    if parts is None:
        hx, hy, hz = (float(v) for v in solid.half_size)
        spec.worldbody.add_geom(
            name=name,
            type=_SHAPES[solid.shape],
            size=[hx, hz, 0.0] if solid.shape == "cylinder" else [hx, hy, hz],
            pos=[float(v) for v in solid.center],
            quat=geometry.yaw_quat(float(solid.yaw)),
            rgba=[float(v) for v in solid.rgba],
            **common,
        )
        return [name]
    names = []
    for j, part in enumerate(parts):
        names.append(f"{name}_{j}")
        spec.worldbody.add_geom(
            name=names[-1],
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[float(v) for v in part.half_size],
            pos=[float(v) for v in part.center],
            quat=geometry.yaw_quat(part.yaw),
            rgba=[float(v) for v in part.rgba],
            material=f"facade_{part.facade}" if part.facade else "",
            **common,
        )
    return names


def _add_vehicle(
    spec: mujoco.MjSpec,
    vehicle: Vehicle,
    body: str,
    paint: tuple[tuple[float, float, float], tuple[float, float, float]],
) -> list[str]:
    """Mocap body at the box centre (x along the length); parts fully inside the ``[w, l, h]`` box."""
    w, length, h = (float(v) for v in vehicle.size)
    mocap = spec.worldbody.add_body(name=f"vehicle_{vehicle.instance}", mocap=True)
    colours = {**_FINISH_RGBA, "paint": (*paint[0], 1.0), "cargo": (*paint[1], 1.0)}
    names = []
    for j, part in enumerate(body_parts(vehicle.type, body)):
        name = f"vehicle_{vehicle.instance}_{j}"
        mocap.add_geom(
            name=name,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=[part.center[0] * length, part.center[1] * w, part.center[2] * h],
            size=[part.size[0] * length / 2, part.size[1] * w / 2, part.size[2] * h / 2],
            rgba=[float(c) for c in colours[part.finish]],
            group=VEHICLE_GROUP,
            contype=0,
            conaffinity=0,
        )
        names.append(name)
    return names


def _add_uav(spec: mujoco.MjSpec, k: int, rig: Sequence[Camera]) -> list[str]:
    """UAV ``k``: mocap body, a small quadrotor airframe (hidden group) and its rig cameras."""
    body = spec.worldbody.add_body(name=f"uav_{k}", mocap=True)
    names = [f"uav_{k}_hub"]
    common = {"group": UAV_GROUP, "contype": 0, "conaffinity": 0, "rgba": [0.15, 0.15, 0.17, 1.0]}
    body.add_geom(name=names[0], type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.12, 0.12, 0.04], **common)
    for j, (x, y) in enumerate([(1, 1), (1, -1), (-1, -1), (-1, 1)]):
        names.append(f"uav_{k}_rotor_{j}")
        body.add_geom(
            name=names[-1],
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[0.1, 0.01],
            pos=[0.18 * x, 0.18 * y, 0.04],
            **common,
        )
    for cam in rig:
        body.add_camera(
            name=schema.channel_name(cam.direction, k),
            pos=[float(v) for v in cam.translation],
            quat=geometry.matrix_to_quat(geometry.mujoco_to_opencv_rotation(cam.rotation)),
            fovy=cam.fovy_deg,
        )
    return names


def _lookup(model: mujoco.MjModel, values: dict[str, int], dtype: type) -> np.ndarray:
    table = np.zeros(model.ngeom, dtype=dtype)
    for name, value in values.items():
        table[model.geom(name).id] = value
    return table


def _mocap_ids(model: mujoco.MjModel, body_names: Sequence[str]) -> np.ndarray:
    return np.array([model.body_mocapid[model.body(n).id] for n in body_names], dtype=int)
