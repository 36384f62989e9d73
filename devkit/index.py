"""Opening a dataset version: the devkit's tables, our extension tables, record indexes, paths.

:class:`DatasetIndex` is the loading half of :class:`devkit.dataset.CoUAVs` (the query half builds
on it). It opens ``DATAROOT/<version>`` with ``nuscenes.nuscenes.NuScenes`` (exposed as ``.nusc``;
its table loading is never re-implemented), reads the extension tables lazily, and resolves every
file name a record holds to a path that provably lies inside DATAROOT.
"""

from __future__ import annotations

import json
import logging
from functools import cached_property
from pathlib import Path
from typing import Any

from nuscenes.nuscenes import NuScenes
from nuscenes.utils.color_map import get_colormap

from coperception_uavs.core import schema
from coperception_uavs.core.errors import DatasetError
from devkit import layouts
from devkit.version_folder import find_version_dir

log = logging.getLogger(__name__)

SPLITS_FILE, UAV_FILE, BEV_FILE = "splits.json", "uav.json", "bev_map.json"
SEMANTIC_FILE, GENERATION_FILE = "semantic.json", "generation.json"
_PROJECT_SPLITS = {file: name for name, file in schema.SPLIT_FILE_NAMES.items()}


def project_split(name: str) -> str:
    """A split's name in splits.json (``couavs_train``) as the project names it (``train``);
    any other name unchanged."""
    return _PROJECT_SPLITS.get(name, name)


def devkit_colormap() -> dict[str, tuple[int, int, int]]:
    """The devkit's colormap plus our categories (semantic palette colour) where it lacks them."""
    colors = {c.name: c.color for c in schema.SEMANTIC_CLASSES}
    colormap = get_colormap()
    for category in schema.CATEGORIES:
        colormap.setdefault(category, colors.get(category, (128, 128, 128)))
    return colormap


class DatasetIndex:
    """``DatasetIndex(dataroot, version=None)``: one dataset version, opened and indexed.

    :param version: the version folder (``v1.0-tiny``); needed only when DATAROOT holds several.
    :param layout: one of :data:`devkit.layouts.LAYOUT_NAMES` (ours, the public CoPerception-UAVs
        release, UAV3D); None = detected. Poses are converted to our frames once, here.
    :raises DatasetError: not a dataset, several versions and none named, tables that do not load.
    """

    def __init__(
        self,
        dataroot: str | Path,
        version: str | None = None,
        verbose: bool = False,
        layout: str | None = None,
    ):
        self.dataroot = Path(dataroot).resolve()
        self.table_root = find_version_dir(self.dataroot, version)
        self.version = self.table_root.name
        if not (self.table_root / "scene.json").is_file():
            raise DatasetError(f"{self.table_root} is not a dataset version (no scene.json)")
        try:
            self.nusc = NuScenes(
                self.version, str(self.dataroot), verbose=False, colormap=devkit_colormap()
            )
        except (OSError, ValueError, KeyError, IndexError, AssertionError) as e:
            raise DatasetError(f"{self.table_root}: the nuScenes tables do not load: {e}") from e
        channels = {s["channel"] for s in self.nusc.sensor}
        self.layout = layouts.resolve(self.table_root, channels, layout)
        layouts.convert_to_ours(self.nusc, self.layout)
        #: Features whose extension table this version lacks (:data:`devkit.layouts.EXTENSIONS`).
        self.unavailable = layouts.unavailable(self.table_root)
        log.info(
            "%s: layout %s (%s)", self.table_root, self.layout, "named" if layout else "detected"
        )
        self._scenes = {s["name"]: s for s in self.nusc.scene}
        if verbose:
            log.info(
                "%s: %d flights, %d samples",
                self.table_root,
                len(self._scenes),
                len(self.nusc.sample),
            )

    # ----------------------------------------------------------------- paths
    def resolve(self, filename: str) -> Path:
        """Absolute path of a record's ``filename``, refused unless it lies inside DATAROOT.

        Symbolic links and ``..`` are resolved first, so neither an absolute name, nor ``..``, nor
        a link inside the dataset can make the devkit API open a file elsewhere.

        :raises DatasetError: the resolved path lies outside DATAROOT.
        """
        path = (self.dataroot / filename).resolve()
        if not path.is_relative_to(self.dataroot):
            raise DatasetError(
                f"file name {filename!r} escapes the dataset root {self.dataroot} (to {path})"
            )
        return path

    # ----------------------------------------------------------------- records
    def _get(self, table: str, token: str) -> dict[str, Any]:
        try:
            return self.nusc.get(table, token)
        except KeyError:
            raise DatasetError(f"no {table} record {token!r} in {self.table_root}") from None

    def _scene(self, scene_name: str) -> dict[str, Any]:
        try:
            return self._scenes[scene_name]
        except KeyError:
            raise DatasetError(f"no scene {scene_name!r} in {self.table_root}") from None

    # ----------------------------------------------------------------- extension tables
    def _read_extension(self, name: str) -> Any:
        path = self.table_root / name
        if not path.is_file():
            raise DatasetError(f"{path} is missing: this {self.layout} dataset has no {name}")
        try:
            return json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as e:
            raise DatasetError(f"{path}: cannot read extension table: {e}") from e

    @cached_property
    def splits(self) -> dict[str, list[str]]:
        """``{"train": [scene names], "val": [...], "test": [...]}``: splits.json under the
        project's split names (the file's ``couavs_train`` is ``train``, ...; see
        :data:`coperception_uavs.core.schema.SPLIT_FILE_NAMES`)."""
        if self.layout == layouts.UAV3D and not (self.table_root / SPLITS_FILE).is_file():
            return layouts.derived_splits(self._scenes)
        raw = self._read_extension(SPLITS_FILE)
        if not isinstance(raw, dict):
            raise DatasetError(f"{self.table_root / SPLITS_FILE}: not an object of split names")
        return {project_split(k): v for k, v in raw.items()}

    @cached_property
    def uav_table(self) -> dict[str, Any]:
        """uav.json: ``{uavs: [{id, channels, bev_channel}], rig: [{direction, ...}]}``."""
        return self._read_extension(UAV_FILE)

    @cached_property
    def bev_table(self) -> dict[str, Any]:
        """bev_map.json: ``{resolution_m, range_m, size_px, classes, frame, maps: [...]}``."""
        return self._read_extension(BEV_FILE)

    @cached_property
    def semantic_classes(self) -> list[dict[str, Any]]:
        """semantic.json: ``[{id, name, color}]`` of the ``_seg.png`` class ids."""
        return self._read_extension(SEMANTIC_FILE)

    @cached_property
    def generation(self) -> dict[str, Any]:
        """generation.json: the config, seed, package versions and flight plan."""
        return self._read_extension(GENERATION_FILE)

    @cached_property
    def _bev_index(self) -> dict[tuple[str, int], dict[str, Any]]:
        return {(m["sample_token"], int(m["uav"])): m for m in self.bev_table["maps"]}

    @cached_property
    def _image_annotation_index(self) -> dict[str, list[dict[str, Any]]]:
        records = getattr(self.nusc, "image_annotations", None)
        if records is None:
            raise DatasetError(
                f"{self.table_root} has no image_annotations.json (this {self.layout} dataset "
                "lacks per-camera 2D boxes)"
            )
        index: dict[str, list[dict[str, Any]]] = {}
        for rec in records:
            index.setdefault(rec["sample_data_token"], []).append(rec)
        return index
