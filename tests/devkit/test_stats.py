"""devkit.stats: the pure maths by hand, and every number recounted from the raw JSON tables."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from devkit import stats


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
