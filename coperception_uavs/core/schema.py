"""Names and ids shared by the writing and reading sides: channels, rig, categories, classes.

Everything here is data; the one place where these conventions are defined.
"""

from __future__ import annotations

from dataclasses import dataclass


# --------------------------------------------------------------------------- camera rig
@dataclass(frozen=True)
class CameraMount:
    """One camera of the rig: its direction name (the ``<DIR>`` of ``CAM_<DIR>_id_<k>``) and its
    mounting, yaw about body z and pitch, in degrees. Yaw 0 = body +x (forward), +90 = body +y
    (left); pitch < 0 looks down."""

    direction: str
    yaw_deg: float
    pitch_deg: float


#: The CoPerception-UAVs rig, in channel order: the one place a camera is declared
#: (docs/architecture.md, "How to add a camera"). The generator mounts and renders these, the
#: writer names their channels, the readers parse them, and the encoder takes one view each.
RIG: tuple[CameraMount, ...] = (
    CameraMount("BOTTOM", 0.0, -90.0),
    CameraMount("FRONT", 0.0, -45.0),
    CameraMount("BACK", 180.0, -45.0),
    CameraMount("LEFT", 90.0, -45.0),
    CameraMount("RIGHT", -90.0, -45.0),
)
#: The rig's directions, in channel order.
DIRECTIONS: tuple[str, ...] = tuple(mount.direction for mount in RIG)
#: (yaw, pitch) in degrees per direction.
RIG_MOUNTS: dict[str, tuple[float, float]] = {m.direction: (m.yaw_deg, m.pitch_deg) for m in RIG}

DEFAULT_WIDTH, DEFAULT_HEIGHT, DEFAULT_HFOV_DEG = 800, 450, 90.0


def channel_name(direction: str, uav: int) -> str:
    """nuScenes channel of camera ``direction`` on UAV ``uav``: ``CAM_FRONT_id_2``."""
    return f"CAM_{direction}_id_{uav}"


def parse_channel(channel: str) -> tuple[str, int]:
    """Inverse of :func:`channel_name`: ``CAM_FRONT_id_2`` -> ``("FRONT", 2)``."""
    prefix, direction, tag, uav = channel.split("_")
    if prefix != "CAM" or tag != "id" or direction not in DIRECTIONS:
        raise ValueError(f"not a rig channel: {channel!r}")
    return direction, int(uav)


def bev_channel(uav: int) -> str:
    return f"BEV_id_{uav}"


# --------------------------------------------------------------------------- tables
#: The 13 tables of a nuScenes version folder, in the devkit's loading order (the writer writes
#: them, the readers and the validator read them).
NUSCENES_TABLES: tuple[str, ...] = (
    "category",
    "attribute",
    "visibility",
    "instance",
    "sensor",
    "calibrated_sensor",
    "ego_pose",
    "log",
    "scene",
    "sample",
    "sample_data",
    "sample_annotation",
    "map",
)


# --------------------------------------------------------------------------- vehicles
@dataclass(frozen=True)
class VehicleType:
    """A vehicle kind: nuScenes category and nominal size ``[w, l, h]`` in metres."""

    name: str
    category: str
    size: tuple[float, float, float]
    size_jitter: float  # relative, uniform ±


VEHICLE_TYPES: dict[str, VehicleType] = {
    "car": VehicleType("car", "vehicle.car", (1.8, 4.5, 1.5), 0.08),
    "van": VehicleType("van", "vehicle.car", (2.0, 5.2, 2.1), 0.05),
    "truck": VehicleType("truck", "vehicle.truck", (2.5, 8.0, 3.4), 0.10),
    "bus": VehicleType("bus", "vehicle.bus.rigid", (2.5, 12.0, 3.2), 0.04),
}

#: nuScenes categories used by the dataset, with their descriptions (category.json).
CATEGORIES: dict[str, str] = {
    "vehicle.car": "Passenger car, van or SUV.",
    "vehicle.truck": "Vehicle primarily designed to haul cargo.",
    "vehicle.bus.rigid": "Rigid bus.",
}

ATTRIBUTES: dict[str, str] = {
    "vehicle.moving": "Vehicle is moving.",
    "vehicle.stopped": "Vehicle, with a driver/rider in/on it, is currently stationary but has an intent to move.",
    "vehicle.parked": "Vehicle is stationary (usually for longer duration) with no immediate intent to move.",
}

#: nuScenes visibility bins: token -> (level, description, lower, upper) of the visible fraction.
VISIBILITY_BINS: dict[str, tuple[str, float, float]] = {
    "1": ("v0-40", 0.0, 0.4),
    "2": ("v40-60", 0.4, 0.6),
    "3": ("v60-80", 0.6, 0.8),
    "4": ("v80-100", 0.8, 1.0 + 1e-9),
}


def visibility_token(fraction: float) -> str:
    """nuScenes visibility bin token for a visible fraction in [0, 1]."""
    for token, (_, lo, hi) in VISIBILITY_BINS.items():
        if lo <= fraction < hi:
            return token
    raise ValueError(f"visible fraction outside [0, 1]: {fraction}")


#: Detection classes of the bundled detector, in heatmap channel order.
DETECTION_CLASSES: tuple[str, ...] = ("vehicle.car", "vehicle.truck", "vehicle.bus.rigid")
#: The default detection grid of the readers and the model: a UAV-aligned rectangle of
#: ``RANGE_M`` forward (x, rows) by ``WIDTH_M`` lateral (y, columns; 0 = square) at this many
#: metres per cell (``devkit.torch_dataset``, ``model.config.GridConfig``).
#: 192 m × 352 m at 2 m (96 × 176 cells): the paper's perception range at the CPU's cell size,
#: chosen by measurement (docs/model.md, "The BEV grid"); its corners lie 200.5 m from the UAV.
DETECTION_GRID_RANGE_M, DETECTION_GRID_M_PER_CELL = 192.0, 2.0
DETECTION_GRID_WIDTH_M = 352.0


# --------------------------------------------------------------------------- semantics
@dataclass(frozen=True)
class SemanticClass:
    id: int
    name: str
    color: tuple[int, int, int]


#: Colours after the Cityscapes convention (roadway, sidewalk, building), changed where classes
#: looked alike: every pair lies at least 20 ΔE (CIELAB, 1994) apart (tests/test_palettes.py),
#: the vehicles in colours of their own (blue car, cyan truck, orange bus).
SEMANTIC_CLASSES: tuple[SemanticClass, ...] = (
    SemanticClass(0, "unlabeled", (0, 0, 0)),
    SemanticClass(1, "terrain", (150, 205, 150)),
    SemanticClass(2, "roadway", (128, 64, 128)),
    SemanticClass(3, "lane_marking", (255, 255, 255)),
    SemanticClass(4, "sidewalk", (244, 35, 232)),
    SemanticClass(5, "parking", (250, 170, 160)),
    SemanticClass(6, "building", (70, 70, 70)),
    SemanticClass(7, "vegetation", (40, 120, 30)),
    SemanticClass(8, "barrier", (150, 100, 60)),
    SemanticClass(9, "prop", (235, 215, 0)),
    SemanticClass(10, "vehicle.car", (30, 110, 255)),
    SemanticClass(11, "vehicle.truck", (0, 210, 220)),
    SemanticClass(12, "vehicle.bus.rigid", (255, 120, 0)),
)
SEM: dict[str, int] = {c.name: c.id for c in SEMANTIC_CLASSES}
VEHICLE_SEMANTIC_IDS: frozenset[int] = frozenset(SEM[c] for c in CATEGORIES)


def palette(classes: tuple[SemanticClass, ...]) -> list[int]:
    """Flat 768-entry RGB palette for palette PNGs of class ids (black where no class)."""
    flat = [0] * 768
    for c in classes:
        flat[3 * c.id : 3 * c.id + 3] = c.color
    return flat


#: BEV semantic map classes (generator/bev.py) and the semantic classes each one gathers.
BEV_CLASSES: tuple[SemanticClass, ...] = (
    SemanticClass(0, "others", (0, 0, 0)),
    SemanticClass(1, "terrain", (150, 205, 150)),
    SemanticClass(2, "roadway", (128, 64, 128)),
    SemanticClass(3, "sidewalk", (244, 35, 232)),
    SemanticClass(4, "building", (70, 70, 70)),
    SemanticClass(5, "vegetation", (40, 120, 30)),
    SemanticClass(6, "vehicle", (30, 110, 255)),
)
BEV: dict[str, int] = {c.name: c.id for c in BEV_CLASSES}

SEMANTIC_TO_BEV: dict[int, int] = {
    SEM["unlabeled"]: BEV["others"],
    SEM["terrain"]: BEV["terrain"],
    SEM["roadway"]: BEV["roadway"],
    SEM["lane_marking"]: BEV["roadway"],
    SEM["parking"]: BEV["roadway"],
    SEM["sidewalk"]: BEV["sidewalk"],
    SEM["building"]: BEV["building"],
    SEM["vegetation"]: BEV["vegetation"],
    SEM["barrier"]: BEV["others"],
    SEM["prop"]: BEV["others"],
    **{sid: BEV["vehicle"] for sid in VEHICLE_SEMANTIC_IDS},
}

#: Unit of the ``_depth.png`` sidecars: uint16 value = depth along the optical axis / DEPTH_UNIT_M,
#: rounded; 0 means no surface (sky) or a depth beyond :data:`DEPTH_MAX_M` (never a saturated
#: 65535 passed off as a measurement).
DEPTH_UNIT_M = 0.01
#: The deepest depth a sidecar holds: 65535 units, 655.35 m.
DEPTH_MAX_M = 65535 * DEPTH_UNIT_M

# --------------------------------------------------------------------------- splits
#: The dataset's splits: the project's names -> the names in ``splits.json``. nuscenes-devkit's
#: ``get_scenes_of_split(name, nusc)`` reads ``DATAROOT/<version>/splits.json`` only for names that
#: are not its predefined nuScenes splits (``train``, ``val``, ``test``, ``mini_train``, ...), so
#: the file's names carry a prefix; the project's API takes either.
SPLIT_FILE_NAMES: dict[str, str] = {
    "train": "couavs_train",
    "val": "couavs_val",
    "test": "couavs_test",
}

# --------------------------------------------------------------------------- registries' names
#: Names of the registered town styles (generator/town.py keeps the implementations).
TOWN_STYLES: tuple[str, ...] = ("downtown", "suburb", "industrial")
#: Swarm formation modes and discipline-formation shapes (generator/swarm.py).
FORMATIONS: tuple[str, ...] = ("discipline", "dynamic")
FORMATION_SHAPES: tuple[str, ...] = ("line_abreast", "column", "wedge", "cross", "circle")
#: Appearance presets (generator/scene/appearance.py holds their ranges): ``random`` draws one of
#: the four weather presets per flight; ``plain`` is the one fixed daylight of earlier versions.
APPEARANCE_PRESETS: tuple[str, ...] = ("clear", "overcast", "hazy", "dusk", "random", "plain")
