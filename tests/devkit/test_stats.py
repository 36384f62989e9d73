"""devkit.stats: the pure maths by hand, and every number recounted from the raw JSON tables."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from devkit import stats
from devkit.dataset import Flight


def test_summarise_by_hand():
    s = stats.summarise([1, 2, 3, 10])
    assert s == {
        "n": 4,
        "mean": 4.0,
        "std": pytest.approx(np.sqrt(12.5)),
        "min": 1.0,
        "max": 10.0,
        "median": 2.5,
    }
    assert stats.summarise([])["n"] == 0


def test_count_by_orders_given_keys_first_with_zeros():
    assert stats.count_by(["b", "a", "b", "z"], order=["b", "c"]) == {
        "b": 2,
        "c": 0,
        "a": 1,
        "z": 1,
    }


def test_box_size_stats():
    out = stats.box_size_stats(
        [("car", [1.0, 4.0, 1.5]), ("car", [3.0, 6.0, 1.5]), ("bus", [2.5, 12.0, 3.0])]
    )
    assert (
        out["car"]["w"]["mean"] == 2.0
        and out["car"]["l"]["max"] == 6.0
        and out["car"]["h"]["std"] == 0.0
    )
    assert out["bus"]["l"]["n"] == 1


def _raw(root: Path) -> dict[str, list]:
    (version_dir,) = [p for p in root.iterdir() if (p / "scene.json").is_file()]
    names = (
        "scene",
        "sample",
        "sample_data",
        "sample_annotation",
        "instance",
        "category",
        "visibility",
        "log",
    )
    tables = {n: json.loads((version_dir / f"{n}.json").read_text()) for n in names}
    tables["image_annotations"] = json.loads((version_dir / "image_annotations.json").read_text())
    return tables


@pytest.fixture(scope="module")
def computed(tiny_dataset: Path) -> dict:
    return stats.compute(tiny_dataset)


def test_totals_match_the_tables(tiny_dataset: Path, computed: dict):
    raw = _raw(tiny_dataset)
    assert computed["flights"] == len(raw["scene"]) == 3
    assert computed["samples"] == len(raw["sample"]) == 9
    assert computed["images"] == len(raw["sample_data"])
    assert computed["boxes"] == len(raw["sample_annotation"]) > 0
    assert computed["instances"] == len(raw["instance"])
    assert computed["image_boxes"] == len(raw["image_annotations"])


def test_categories_and_visibility_match_the_tables(tiny_dataset: Path, computed: dict):
    raw = _raw(tiny_dataset)
    category = {c["token"]: c["name"] for c in raw["category"]}
    inst_cat = {i["token"]: category[i["category_token"]] for i in raw["instance"]}
    per_cat = Counter(inst_cat[a["instance_token"]] for a in raw["sample_annotation"])
    assert {k: v for k, v in computed["boxes_per_category"].items() if v} == dict(per_cat)
    level = {v["token"]: v["level"] for v in raw["visibility"]}
    per_vis = Counter(level[a["visibility_token"]] for a in raw["sample_annotation"])
    assert {k: v for k, v in computed["visibility"].items() if v} == dict(per_vis)
    assert list(computed["visibility"]) == [v["level"] for v in raw["visibility"]]


def test_breakdowns_match_the_tables(tiny_dataset: Path, computed: dict):
    raw = _raw(tiny_dataset)
    town_of_log = {log["token"]: log["location"] for log in raw["log"]}
    scene_keys = {}
    for s in raw["scene"]:
        fields = dict(item.split("=") for item in s["description"].split())
        alt = f"{float(fields['altitude']):g}"
        scene_keys[s["token"]] = {
            "by_town": town_of_log[s["log_token"]],
            "by_formation": fields["formation"],
            "by_altitude": alt,
        }
    scene_of_sample = {s["token"]: s["scene_token"] for s in raw["sample"]}
    for group in ("by_town", "by_formation", "by_altitude"):
        expected: dict[str, Counter] = {}
        for s in raw["scene"]:
            expected.setdefault(scene_keys[s["token"]][group], Counter())["flights"] += 1
        for table, column in (
            ("sample", "samples"),
            ("sample_data", "images"),
            ("sample_annotation", "boxes"),
        ):
            for r in raw[table]:
                scene = (
                    r["scene_token"] if table == "sample" else scene_of_sample[r["sample_token"]]
                )
                expected[scene_keys[scene][group]][column] += 1
        assert computed[group] == {
            k: {c: v[c] for c in ("flights", "samples", "images", "boxes")}
            for k, v in expected.items()
        }


def test_boxes_per_image_and_sizes_match_the_tables(tiny_dataset: Path, computed: dict):
    raw = _raw(tiny_dataset)
    per_image = Counter(r["sample_data_token"] for r in raw["image_annotations"])
    counts = np.array([per_image.get(sd["token"], 0) for sd in raw["sample_data"]])
    bpi = computed["boxes_per_image"]
    assert bpi["mean"] == pytest.approx(counts.mean())
    assert bpi["median"] == pytest.approx(np.median(counts))
    assert bpi["max"] == counts.max()
    category = {c["token"]: c["name"] for c in raw["category"]}
    inst_cat = {i["token"]: category[i["category_token"]] for i in raw["instance"]}
    for name in set(inst_cat.values()):
        sizes = np.array(
            [a["size"] for a in raw["sample_annotation"] if inst_cat[a["instance_token"]] == name]
        )
        for i, axis in enumerate("wlh"):
            s = computed["box_size"][name][axis]
            assert s["n"] == len(sizes)
            assert s["mean"] == pytest.approx(sizes[:, i].mean())
            assert s["std"] == pytest.approx(sizes[:, i].std())
            assert (s["min"], s["max"]) == (
                pytest.approx(sizes[:, i].min()),
                pytest.approx(sizes[:, i].max()),
            )


def test_renderings(computed: dict):
    assert json.loads(stats.to_json(computed)) == computed
    table = stats.format_table(computed)
    for word in ("flights", "vehicle.car", "v80-100", "downtown", "discipline", "median"):
        assert word in table


# --------------------------------------------------------------------------- new parts by hand
def test_motion_shares_by_hand():
    boxes = [("b", "vehicle.moving"), ("a", "vehicle.parked"), ("b", "vehicle.parked")]
    boxes += [("b", "vehicle.stopped"), ("b", "vehicle.parked"), ("a", None)]
    out = stats.motion_shares(boxes)
    assert list(out) == ["a", "b", "all"]
    assert out["a"] == {"boxes": 2, "moving": 0.0, "stopped": 0.0, "parked": 0.5}
    assert out["b"] == {"boxes": 4, "moving": 0.25, "stopped": 0.25, "parked": 0.5}
    assert out["all"] == {"boxes": 6, "moving": 1 / 6, "stopped": 1 / 6, "parked": 0.5}
    assert stats.motion_shares([]) == {}


def test_collaboration_counts_by_hand():
    inside = np.array([True, True, True, True, False])
    pixels = np.array(  # [V=5, A=3]: the best camera of each agent
        [[20, 0, 0], [19, 30, 0], [0, 0, 19], [5, 0, 25], [0, 99, 99]]
    )
    assert stats.collaboration_counts(inside, pixels, 0, 20) == {
        "vehicles": 4,
        "ego_sees": 1,
        "neighbours_only": 2,
        "nobody": 1,
    }
    assert stats.collaboration_counts(inside, pixels, 2, 20) == {
        "vehicles": 4,
        "ego_sees": 1,
        "neighbours_only": 2,
        "nobody": 1,
    }
    assert stats.collaboration_counts(inside, pixels, 1, 1) == {
        "vehicles": 4,
        "ego_sees": 1,
        "neighbours_only": 3,
        "nobody": 0,
    }
    alone = stats.collaboration_counts(inside, pixels[:, :1], 0, 20)  # no neighbour: no potential
    assert (alone["neighbours_only"], alone["nobody"]) == (0, 3)
    row = stats.potential_row({"vehicles": 8, "ego_sees": 5, "neighbours_only": 2, "nobody": 1}, 3)
    assert row == {
        "egos": 3,
        "vehicles": 8,
        "ego_sees": 5,
        "neighbours_only": 2,
        "nobody": 1,
        "share": 0.25,
    }
    assert stats.potential_row({}, 0)["share"] == 0.0


@pytest.mark.parametrize(
    "min_pixels, square_m",
    [
        (0, 96.0),
        (True, 96.0),
        (2.5, 96.0),
        (20, 0.0),
        (20, float("nan")),
        (20, float("inf")),
        (20, -1.0),
        (20, "96"),
    ],
)
def test_bad_options_are_refused(min_pixels, square_m):
    with pytest.raises(ValueError):
        stats.check_options(min_pixels, square_m)


class _Tables:
    """The few devkit calls :func:`stats.collaboration_potential` makes, over hand-made records."""

    def __init__(self, samples, records, image_annotations):
        self.sample, self._records, self._image = samples, records, image_annotations

    @property
    def nusc(self):
        return self

    def get(self, table: str, token: str) -> dict:
        return self._records[table][token]

    def image_annotations(self, sample_data_token: str) -> list[dict]:
        return [r for r in self._image if r["sample_data_token"] == sample_data_token]


def test_collaboration_potential_on_a_hand_built_sample():
    """UAV 0 at the origin heading +x, UAV 1 at (100, 0) heading +y (yaw 90°); 40 m squares.

    Vehicle a (10, 5): in UAV 0's square only (UAV 1 frame: (5, 90)); 25 px in UAV 0's BOTTOM.
    Vehicle b (90, 15): in UAV 1's square only (UAV 1 frame: (15, 10)); UAV 0 sees it (30 px).
    Vehicle c (-15, -19): in UAV 0's square; UAV 0 shows 19 px, UAV 1 25 px -> neighbours only.
    Vehicle d (110, -19): UAV 1 frame (-19, -10), inside; nobody sees it with 20 px.
    """
    half_turn = [np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)]  # yaw 90° as [w, x, y, z]
    poses = {
        "p0": {"translation": [0, 0, 40], "rotation": [1, 0, 0, 0]},
        "p1": {"translation": [100, 0, 40], "rotation": half_turn},
    }
    data = {"CAM_BOTTOM_id_0": "s0b", "CAM_FRONT_id_0": "s0f", "CAM_BOTTOM_id_1": "s1b"}
    sample_data = {
        "s0b": {"ego_pose_token": "p0"},
        "s0f": {"ego_pose_token": "p0"},
        "s1b": {"ego_pose_token": "p1"},
    }
    xy = {"a": (10, 5), "b": (90, 15), "c": (-15, -19), "d": (110, -19)}
    anns = {k: {"translation": [x, y, 1.0]} for k, (x, y) in xy.items()}
    seen = [
        ("a", "s0b", 25),
        ("b", "s0f", 30),
        ("c", "s0b", 19),
        ("c", "s0f", 3),
        ("c", "s1b", 25),
        ("d", "s1b", 19),
        ("d", "s0f", 12),
    ]
    image = [
        {"sample_annotation_token": a, "sample_data_token": sd, "visible_pixels": px}
        for a, sd, px in seen
    ]
    sample = {"token": "t", "anns": list(xy), "data": data}
    ds = _Tables(
        [sample], {"ego_pose": poses, "sample_data": sample_data, "sample_annotation": anns}, image
    )
    flight = Flight("f", "f", "l", 1, "downtown", "discipline", "line", 40.0)
    out = stats.collaboration_potential(ds, {"t": flight}, min_pixels=20, square_m=40.0)
    # UAV 0: a, c inside -> a ego, c neighbours only. UAV 1: b, d inside -> b neighbours, d nobody.
    expected = {
        "egos": 2,
        "vehicles": 4,
        "ego_sees": 1,
        "neighbours_only": 2,
        "nobody": 1,
        "share": 0.5,
    }
    assert out["all"] == expected
    assert out["cells"] == [
        {"town": "downtown", "altitude_m": 40.0, "formation": "discipline"} | expected
    ]
    assert (out["min_pixels"], out["square_m"]) == (20, 40.0)


# --------------------------------------------------------------------------- new parts vs raw JSON
def _scene_fields(raw: dict) -> dict[str, dict]:
    town_of_log = {log["token"]: log["location"] for log in raw["log"]}
    out = {}
    for s in raw["scene"]:
        fields = dict(item.split("=") for item in s["description"].split())
        out[s["token"]] = fields | {"town": town_of_log[s["log_token"]], "name": s["name"]}
    return out


def test_split_breakdown_matches_the_tables(tiny_dataset: Path, computed: dict):
    from devkit.dataset import CoUAVs

    raw = _raw(tiny_dataset)
    ds = CoUAVs(tiny_dataset)  # the devkit-facing split names may change; train/val/test stay
    split_of = {name: s for s in stats.SPLITS for name in ds.split(s)}
    scenes = _scene_fields(raw)
    scene_of_sample = {s["token"]: s["scene_token"] for s in raw["sample"]}
    expected = {s: Counter() for s in stats.SPLITS}
    for s in raw["scene"]:
        expected[split_of[s["name"]]]["flights"] += 1
    for s in raw["sample"]:
        expected[split_of[scenes[s["scene_token"]]["name"]]]["samples"] += 1
    for table, column in (("sample_data", "images"), ("sample_annotation", "boxes")):
        for r in raw[table]:
            expected[split_of[scenes[scene_of_sample[r["sample_token"]]]["name"]]][column] += 1
    columns = ("flights", "samples", "images", "boxes")
    assert computed["by_split"] == {s: {c: expected[s][c] for c in columns} for s in stats.SPLITS}
    assert [v["flights"] for v in computed["by_split"].values()] == [1, 1, 1]


def test_motion_shares_match_the_tables(tiny_dataset: Path, computed: dict):
    raw = _raw(tiny_dataset)
    name = {a["token"]: a["name"] for a in json.loads(_version_dir(tiny_dataset, "attribute"))}
    scenes = _scene_fields(raw)
    scene_of_sample = {s["token"]: s["scene_token"] for s in raw["sample"]}
    per_town: dict[str, Counter] = {}
    for a in raw["sample_annotation"]:
        (motion,) = [name[t] for t in a["attribute_tokens"]]
        town = scenes[scene_of_sample[a["sample_token"]]]["town"]
        for key in (town, "all"):
            per_town.setdefault(key, Counter())[motion.removeprefix("vehicle.")] += 1
    assert set(computed["motion_by_town"]) == set(per_town) == {"downtown", "suburb", "all"}
    for town, counts in per_town.items():
        row = computed["motion_by_town"][town]
        assert row["boxes"] == sum(counts.values())
        for m in ("moving", "stopped", "parked"):
            assert row[m] == pytest.approx(counts[m] / row["boxes"])
    assert computed["motion_by_town"]["all"]["boxes"] == len(raw["sample_annotation"])


def _version_dir(root: Path, table: str) -> str:
    (version_dir,) = [p for p in root.iterdir() if (p / "scene.json").is_file()]
    return (version_dir / f"{table}.json").read_text()


def _expected_potential(
    root: Path, min_pixels: int, square_m: float, width_m: float = 0.0
) -> dict[tuple, Counter]:
    """Recount from the raw tables, with shapely rectangles (``square_m`` along the UAV's x,
    ``width_m`` along its y; 0 = a square) and pyquaternion yaws as the oracles."""
    half_x, half_y = square_m / 2, (width_m or square_m) / 2
    from pyquaternion import Quaternion
    from shapely import affinity
    from shapely.geometry import Point, box

    raw = _raw(root)
    sample_data = {sd["token"]: sd for sd in raw["sample_data"]}
    poses = {p["token"]: p for p in json.loads(_version_dir(root, "ego_pose"))}
    anns = {a["token"]: a for a in raw["sample_annotation"]}
    scenes = _scene_fields(raw)
    sensors = {x["token"]: x["channel"] for x in json.loads(_version_dir(root, "sensor"))}
    calib = {c["token"]: c for c in json.loads(_version_dir(root, "calibrated_sensor"))}
    channel = {
        t: sensors[calib[sd["calibrated_sensor_token"]]["sensor_token"]]
        for t, sd in sample_data.items()
    }
    uav_of = {t: int(ch.rsplit("_", 1)[1]) for t, ch in channel.items()}
    pose_of = {
        (sd["sample_token"], uav_of[t]): poses[sd["ego_pose_token"]]
        for t, sd in sample_data.items()
        if channel[t].startswith("CAM_BOTTOM")
    }
    best: Counter = Counter()  # (annotation, uav) -> most visible pixels in one camera
    for rec in raw["image_annotations"]:
        uav = uav_of[rec["sample_data_token"]]
        key = (rec["sample_annotation_token"], uav)
        best[key] = max(best[key], rec["visible_pixels"])
    cells: dict[tuple, Counter] = {}
    for s in raw["sample"]:
        f = scenes[s["scene_token"]]
        cell = cells.setdefault((f["town"], float(f["altitude"]), f["formation"]), Counter())
        tokens = [a["token"] for a in raw["sample_annotation"] if a["sample_token"] == s["token"]]
        uavs = sorted({u for (token, u) in pose_of if token == s["token"]})
        for ego in uavs:
            pose = pose_of[(s["token"], ego)]
            yaw = Quaternion(pose["rotation"]).yaw_pitch_roll[0]
            square = box(-half_x, -half_y, half_x, half_y)
            square = affinity.rotate(square, yaw, origin=(0, 0), use_radians=True)
            square = affinity.translate(square, *pose["translation"][:2])
            cell["egos"] += 1
            for t in tokens:
                if not square.contains(Point(anns[t]["translation"][:2])):
                    continue
                ego_sees = best[(t, ego)] >= min_pixels
                others = any(best[(t, u)] >= min_pixels for u in uavs if u != ego)
                cell["vehicles"] += 1
                cell["ego_sees" if ego_sees else "neighbours_only" if others else "nobody"] += 1
    return cells


@pytest.mark.parametrize(
    "min_pixels, square_m, width_m",
    [(20, 96.0, 0.0), (1, 60.0, 0.0), (200, 192.0, 0.0), (20, 60.0, 150.0), (20, 150.0, 60.0)],
)
def test_collaboration_potential_matches_an_independent_recount(
    tiny_dataset: Path, computed: dict, min_pixels: int, square_m: float, width_m: float
):
    out = (
        computed["collaboration"]
        if (min_pixels, square_m, width_m) == (20, 96.0, 0.0)
        else stats.compute(tiny_dataset, min_pixels=min_pixels, square_m=square_m, width_m=width_m)[
            "collaboration"
        ]
    )
    expected = _expected_potential(tiny_dataset, min_pixels, square_m, width_m)
    got = {(c["town"], c["altitude_m"], c["formation"]): c for c in out["cells"]}
    assert set(got) == set(expected)
    for key, counts in expected.items():
        row = got[key]
        for k in ("egos", "vehicles", "ego_sees", "neighbours_only", "nobody"):
            assert row[k] == counts[k], (key, k)
        assert row["share"] == pytest.approx(counts["neighbours_only"] / counts["vehicles"])
    assert out["all"]["vehicles"] == sum(c["vehicles"] for c in expected.values()) > 0
    assert (out["min_pixels"], out["square_m"]) == (min_pixels, square_m)
    assert out["width_m"] == (width_m or square_m)


def test_new_tables_are_rendered(computed: dict):
    table = stats.format_table(computed)
    for word in (
        "split",
        "train",
        "test",
        "moving",
        "parked",
        "collaboration potential",
        "neighbours only",
        "96 m square",
        ">= 20 px",
    ):
        assert word in table, word
