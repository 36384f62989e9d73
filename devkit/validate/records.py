"""Checks of the table records: fields, tokens, references, chains, sample contents, values, splits.

Each check is a function of the loaded :class:`Tables` returning problem lines, each naming the
offending file and token. A check reads only the tables :data:`devkit.validate.report.CHECKS`
says it needs, so it is skipped, not run into cascades, when one of them is broken.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Callable, Iterable
from typing import Any

from devkit import layouts
from devkit.validate.tables import FIELDS, REFERENCES, Tables, label
from devkit.validate.values import (
    box_inside,
    chain_problems,
    field_problem,
    intrinsic_problem,
    path_problem,
    quaternion_problem,
    size_problem,
    translation_problem,
)

ValueCheck = Callable[[Any], str | None]

#: Per table: (field, check) of the values that must make geometric sense.
VALUE_CHECKS: dict[str, tuple[tuple[str, ValueCheck], ...]] = {
    "calibrated_sensor": (
        ("rotation", quaternion_problem),
        ("translation", translation_problem),
        ("camera_intrinsic", intrinsic_problem),
    ),
    "ego_pose": (("rotation", quaternion_problem), ("translation", translation_problem)),
    "sample_annotation": (
        ("rotation", quaternion_problem),
        ("translation", translation_problem),
        ("size", size_problem),
    ),
    "bev_map": (("rotation", quaternion_problem), ("translation", translation_problem)),
}
#: Tables whose records name a file under DATAROOT.
FILE_TABLES: tuple[str, ...] = ("sample_data", "bev_map", "map", "image_annotations")


def group_by(
    records: Iterable[dict[str, Any]], key: Callable[[dict[str, Any]], Any]
) -> dict[Any, list[dict[str, Any]]]:
    groups: dict[Any, list[dict[str, Any]]] = defaultdict(list)
    for r in records:
        groups[key(r)].append(r)
    return groups


def channel_of(t: Tables, sd: dict[str, Any]) -> str | None:
    """The sensor channel of a sample_data record, through its calibrated_sensor."""
    cs = t.get("calibrated_sensor", sd.get("calibrated_sensor_token"))
    sensor = t.get("sensor", (cs or {}).get("sensor_token"))
    return (sensor or {}).get("channel")


# --------------------------------------------------------------------------- per table
def check_fields(t: Tables) -> list[str]:
    """Every record carries the fields of its table (:data:`FIELDS`) with the right JSON type."""
    problems = []
    for table, fields in FIELDS.items():
        for i, rec in enumerate(t.records[table]):
            for key, kind in fields.items():
                why = "missing" if key not in rec else field_problem(rec[key], kind)
                if why:
                    problems.append(f"{table}.json: {label(rec, i)}: field {key!r} {why}")
    return problems


def check_unique_tokens(t: Tables) -> list[str]:
    """No token appears twice within a table."""
    problems = []
    for name, recs in t.records.items():
        if name == "image_annotations":
            continue
        for token, n in Counter(r["token"] for r in recs).items():
            if n > 1:
                problems.append(f"{name}.json: token {token} appears {n} times")
    return problems


def check_values(t: Tables) -> list[str]:
    """Unit quaternions, finite translations, camera matrices, positive sizes and image sizes."""
    problems = []
    for table, fields in VALUE_CHECKS.items():
        for rec in t.records[table]:
            for key, check in fields:
                why = check(rec.get(key))
                if why:
                    problems.append(f"{table}.json: {rec['token']}: {why}")
    for sd in t.records["sample_data"]:
        if not all(isinstance(sd.get(k), int) and sd[k] > 0 for k in ("width", "height")):
            problems.append(
                f"sample_data.json: {sd['token']}: width/height {sd.get('width')!r}x{sd.get('height')!r} not positive"
            )
    return problems


def check_paths(t: Tables) -> list[str]:
    """Every file name is relative to DATAROOT and stays inside it."""
    problems = []
    for table in FILE_TABLES:
        for i, rec in enumerate(t.records[table]):
            why = path_problem(rec.get("filename"))
            if why:
                problems.append(f"{table}.json: {label(rec, i)}: {why}")
    return problems


# --------------------------------------------------------------------------- across tables
def check_references(t: Tables) -> list[str]:
    """Every token link (:data:`REFERENCES`) names an existing record; every log has a map."""
    problems = []
    for table, key, target in REFERENCES:
        if target in t.broken:
            continue  # reported once, as missing or malformed
        for i, rec in enumerate(t.records[table]):
            values = rec.get(key)
            values = values if isinstance(values, list) and key.endswith("s") else [values]
            for value in values:
                if t.get(target, value) is None and not _unset_by_layout(t, key, value):
                    problems.append(
                        f"{table}.json: {label(rec, i)}: {key} {value!r} is not in {target}.json"
                    )
    if "map" not in t.broken:
        mapped = {tok for m in t.records["map"] for tok in m.get("log_tokens") or []}
        problems += [
            f"log.json: {r['token']}: no map record lists this log"
            for r in t.records["log"]
            if r["token"] not in mapped
        ]
    return problems


def _unset_by_layout(t: Tables, key: str, value: Any) -> bool:
    """UAV3D leaves ``visibility_token`` empty (read as all visible, :mod:`devkit.layouts`)."""
    return t.layout == layouts.UAV3D and key == "visibility_token" and value == ""


def check_sample_chains(t: Tables) -> list[str]:
    """Each scene's samples form one chain from its first to its last sample; counts agree."""
    problems = []
    samples = group_by(t.records["sample"], lambda r: r.get("scene_token"))
    for scene in t.records["scene"]:
        recs = samples.get(scene["token"], [])
        group = f"scene {scene.get('name', scene['token'])}"
        problems += chain_problems(
            "sample", recs, group, scene.get("first_sample_token"), scene.get("last_sample_token")
        )
        if scene.get("nbr_samples") != len(recs):
            problems.append(
                f"scene.json: {scene['token']}: nbr_samples {scene.get('nbr_samples')!r} but {len(recs)} samples"
            )
    return problems


def check_sample_data_chains(t: Tables) -> list[str]:
    """The sample_data of each (scene, channel) form one chain."""
    problems = []

    def scene_channel(sd: dict[str, Any]) -> tuple[str | None, str | None]:
        sample = t.get("sample", sd.get("sample_token"))
        scene = t.get("scene", (sample or {}).get("scene_token"))
        return (scene or {}).get("name"), channel_of(t, sd)

    for (scene, channel), recs in group_by(t.records["sample_data"], scene_channel).items():
        if scene is not None and channel is not None:
            problems += chain_problems("sample_data", recs, f"scene {scene} channel {channel}")
    return problems


def check_annotation_chains(t: Tables) -> list[str]:
    """Each instance's annotations form one chain; ``nbr_annotations`` agrees."""
    problems = []
    annotations = group_by(t.records["sample_annotation"], lambda r: r.get("instance_token"))
    for inst in t.records["instance"]:
        recs = annotations.get(inst["token"], [])
        first, last = inst.get("first_annotation_token"), inst.get("last_annotation_token")
        problems += chain_problems(
            "sample_annotation", recs, f"instance {inst['token']}", first, last
        )
        if inst.get("nbr_annotations") != len(recs):
            problems.append(
                f"instance.json: {inst['token']}: nbr_annotations {inst.get('nbr_annotations')!r} but {len(recs)} annotations"
            )
    return problems


def check_sample_contents(t: Tables) -> list[str]:
    """Each sample holds one key frame per sensor channel, all at the sample's timestamp; each
    sweep (``is_key_frame`` false) has its ego_pose at its own timestamp."""
    problems = []
    channels = {s.get("channel") for s in t.records["sensor"]}
    keyframes = [r for r in t.records["sample_data"] if r.get("is_key_frame") is not False]
    sweeps = [r for r in t.records["sample_data"] if r.get("is_key_frame") is False]
    off = [
        r["token"]
        for r in sweeps
        if (t.get("ego_pose", r.get("ego_pose_token")) or {}).get("timestamp") != r.get("timestamp")
    ]
    if off:
        problems.append(
            f"sample_data.json: {off[0]}: a sweep whose ego_pose's timestamp differs from its own ({len(off)} such)"
        )
    by_sample = group_by(keyframes, lambda r: r.get("sample_token"))
    for sample in t.records["sample"]:
        recs = by_sample.get(sample["token"], [])
        counts = Counter(channel_of(t, r) for r in recs)
        missing = sorted(str(c) for c in channels - set(counts))
        doubled = sorted(str(c) for c, n in counts.items() if n > 1)
        if missing or doubled:
            problems.append(
                f"sample.json: {sample['token']}: channels missing {missing}, repeated {doubled}"
            )
        late = [
            r["token"]
            for r in recs
            if r.get("timestamp") != sample.get("timestamp")
            or (t.get("ego_pose", r.get("ego_pose_token")) or {}).get("timestamp")
            != r.get("timestamp")
        ]
        if late:
            problems.append(
                f"sample_data.json: {late[0]}: timestamp or its ego_pose's differs from sample {sample['token']} ({len(late)} such)"
            )
    return problems


def check_image_annotations(t: Tables) -> list[str]:
    """2D records name their image, carry the box's category and stay inside the image."""
    problems = []
    for i, rec in enumerate(t.records["image_annotations"]):
        sd = t.get("sample_data", rec.get("sample_data_token"))
        if sd is None:
            continue  # a dangling reference, reported by check_references
        where = f"image_annotations.json: {label(rec, i)}"
        if sd.get("is_key_frame") is False:
            problems.append(f"{where}: annotates a sweep (sweeps carry no annotations)")
        if rec.get("filename") != sd.get("filename"):
            problems.append(
                f"{where}: filename {rec.get('filename')!r} is not {sd.get('filename')!r}"
            )
        ann = t.get("sample_annotation", rec.get("sample_annotation_token"))
        if ann is not None and rec.get("instance_token") != ann.get("instance_token"):
            problems.append(
                f"{where}: instance_token {rec.get('instance_token')!r} is not its annotation's"
            )
        inst = t.get("instance", (ann or {}).get("instance_token"))
        cat = t.get("category", (inst or {}).get("category_token"))
        if cat is not None and rec.get("category_name") != cat.get("name"):
            problems.append(
                f"{where}: category_name {rec.get('category_name')!r} is not {cat.get('name')!r}"
            )
        for key in ("bbox_corners", "tight_bbox"):
            box = rec.get(key)
            if box is not None and not box_inside(box, sd.get("width"), sd.get("height")):
                problems.append(
                    f"{where}: {key} {box!r} outside the {sd.get('width')}x{sd.get('height')} image"
                )
    return problems


def check_splits(t: Tables) -> list[str]:
    """splits.json names every scene exactly once, in the non-empty splits of its layout
    (:data:`devkit.layouts.SPLIT_KEYS`: ours ``couavs_train``..., an export ``train``...)."""
    if not t.splits:
        return []
    problems = []
    scenes = {s.get("name") for s in t.records["scene"]}
    seen: dict[str, list[str]] = defaultdict(list)
    splits = layouts.SPLIT_KEYS[t.layout]
    for split in splits:
        names = t.splits.get(split)
        if not isinstance(names, list):
            problems.append(f"splits.json: split {split!r} is not a list of scene names")
            continue
        if not names and len(scenes) >= len(splits):
            problems.append(f"splits.json: split {split!r} is empty")
        for name in names:
            seen[name].append(split)
    problems += [f"splits.json: unknown split {k!r}" for k in t.splits if k not in splits]
    problems += [f"splits.json: scene {n!r} is not in scene.json" for n in seen if n not in scenes]
    problems += [
        f"splits.json: scene {n!r} is in {len(s)} splits {s}" for n, s in seen.items() if len(s) > 1
    ]
    problems += [
        f"splits.json: scene {n!r} is in no split" for n in sorted(map(str, scenes - set(seen)))
    ]
    return problems
