"""The registry of town styles: what makes downtown, suburb and industrial towns differ.

Its own module so that :mod:`generator.scene.town` and :mod:`generator.scene.blocks` both read it
without importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TownStyle:
    """Parameters of one town style (ranges are uniform ``(low, high)``)."""

    block_m: tuple[float, float]  # spacing of road centre lines
    lanes_per_dir: tuple[int, ...]  # drawn uniformly per road
    curb_parking_prob: float  # per road: parking strips on both sides
    sidewalk_m: float
    parcel_m: tuple[float, float]  # parcel side lengths
    setback_m: tuple[float, float]  # building to parcel edge
    height_m: tuple[float, float]  # main building heights
    mid_height_m: tuple[float, float]  # second building kind, drawn with ``mid_prob``
    mid_prob: float
    footprint_fill: tuple[float, float]  # footprint side / available side
    wing_prob: float  # two-box (L-shaped) buildings
    green_prob: float  # parcel kept as a garden / park
    lot_prob: float  # parcel turned into a parking lot
    park_trees_per_100m2: float
    yard_trees_per_100m2: float
    lamp_spacing_m: float
    barrier_prob: float  # per road side and segment: a low concrete wall on the sidewalk
    paved_blocks: bool  # block ground is paving (sidewalk) rather than terrain
    building_rgb: tuple[tuple[float, float, float], ...]
    terrain_rgb: tuple[int, int, int]
    tower_blocks_per_km2: float = 0.0  # blocks whose parcels hold towers (see blocks.tower_blocks)
    tower_m: tuple[float, float] = (40.0, 80.0)  # tower heights, skewed towards the low end
    tower_prob: float = 0.0  # a building of a tower block is a tower
    #: Driving vehicles per km of lane, relative to ``traffic.vehicles_per_km_lane``: an
    #: industrial grid has few, wide crossings, each fed by twice as many lanes.
    traffic_scale: float = 1.0
    #: Appearance (generator/scene/appearance.py): facade kinds of ordinary buildings and of
    #: towers, roof colours, the chance that a roof of at least 12 × 12 m carries plant rooms.
    facades: tuple[str, ...] = ("office",)
    tower_facades: tuple[str, ...] = ("curtain",)
    roof_rgb: tuple[tuple[float, float, float], ...] = ((0.42, 0.42, 0.42),)
    plant_room_prob: float = 0.5


TOWN_STYLES: dict[str, TownStyle] = {
    "downtown": TownStyle(
        block_m=(60.0, 95.0),
        lanes_per_dir=(1, 1, 2),
        curb_parking_prob=0.7,
        sidewalk_m=4.0,
        parcel_m=(18.0, 36.0),
        setback_m=(0.5, 2.0),
        height_m=(15.0, 30.0),
        mid_height_m=(15.0, 22.0),
        mid_prob=0.3,
        footprint_fill=(0.85, 1.0),
        wing_prob=0.2,
        green_prob=0.06,
        lot_prob=0.05,
        park_trees_per_100m2=1.0,
        yard_trees_per_100m2=0.0,
        lamp_spacing_m=25.0,
        barrier_prob=0.1,
        paved_blocks=True,
        building_rgb=(
            (0.45, 0.52, 0.60),
            (0.62, 0.62, 0.60),
            (0.55, 0.35, 0.28),
            (0.75, 0.68, 0.55),
            (0.30, 0.34, 0.40),
            (0.82, 0.82, 0.80),
        ),
        terrain_rgb=(92, 128, 64),
        tower_blocks_per_km2=12.0,
        tower_prob=0.7,
        facades=("office", "office", "residential", "curtain"),
        tower_facades=("curtain", "office"),
        roof_rgb=((0.40, 0.40, 0.41), (0.52, 0.51, 0.49), (0.30, 0.31, 0.33)),
        plant_room_prob=0.7,
    ),
    "suburb": TownStyle(
        block_m=(65.0, 100.0),
        lanes_per_dir=(1,),
        curb_parking_prob=0.4,
        sidewalk_m=3.0,
        parcel_m=(14.0, 22.0),
        setback_m=(2.5, 5.0),
        height_m=(4.0, 10.0),
        mid_height_m=(4.0, 7.0),
        mid_prob=0.5,
        footprint_fill=(0.55, 0.8),
        wing_prob=0.4,
        green_prob=0.12,
        lot_prob=0.03,
        park_trees_per_100m2=1.2,
        yard_trees_per_100m2=0.8,
        lamp_spacing_m=35.0,
        barrier_prob=0.0,
        paved_blocks=False,
        building_rgb=(
            (0.92, 0.90, 0.84),
            (0.80, 0.70, 0.55),
            (0.70, 0.40, 0.32),
            (0.62, 0.72, 0.78),
            (0.85, 0.80, 0.62),
            (0.60, 0.62, 0.55),
        ),
        terrain_rgb=(86, 125, 60),
        facades=("residential",),
        roof_rgb=((0.45, 0.22, 0.18), (0.30, 0.30, 0.32), (0.52, 0.33, 0.25), (0.36, 0.27, 0.22)),
        plant_room_prob=0.05,
    ),
    "industrial": TownStyle(
        block_m=(85.0, 140.0),
        lanes_per_dir=(2,),
        curb_parking_prob=0.15,
        sidewalk_m=3.0,
        parcel_m=(30.0, 60.0),
        setback_m=(2.0, 5.0),
        height_m=(8.0, 15.0),
        mid_height_m=(15.0, 30.0),
        mid_prob=0.2,
        footprint_fill=(0.7, 0.95),
        wing_prob=0.15,
        green_prob=0.04,
        lot_prob=0.03,
        park_trees_per_100m2=0.8,
        yard_trees_per_100m2=0.05,
        lamp_spacing_m=30.0,
        barrier_prob=0.4,
        paved_blocks=False,
        building_rgb=(
            (0.70, 0.72, 0.74),
            (0.55, 0.58, 0.60),
            (0.62, 0.55, 0.45),
            (0.40, 0.48, 0.55),
            (0.78, 0.76, 0.70),
            (0.50, 0.30, 0.25),
        ),
        terrain_rgb=(140, 138, 96),
        traffic_scale=0.8,
        facades=("industrial", "industrial", "office"),
        roof_rgb=((0.55, 0.56, 0.57), (0.45, 0.46, 0.48), (0.62, 0.60, 0.55)),
        plant_room_prob=0.5,
    ),
}
