"""Tests of devkit/dataset.py on the session's tiny generated dataset."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from nuscenes.utils.geometry_utils import BoxVisibility

from coperception_uavs.core import geometry, schema
from coperception_uavs.core.errors import DatasetError
from devkit.dataset import CoUAVs, load_depth, load_image, load_instance, load_semantic


@pytest.fixture(scope="module")
def db(tiny_dataset: Path) -> CoUAVs:
    return CoUAVs(tiny_dataset)


def _first_sample(db: CoUAVs) -> str:
    return db.samples(db.flights[0].name)[0]


def _all_samples(db: CoUAVs) -> list[str]:
    return [t for f in db.flights for t in db.samples(f.name)]


def test_finds_the_version(db: CoUAVs, tiny_dataset: Path) -> None:
    (version,) = [p.parent.name for p in tiny_dataset.glob("*/scene.json")]
    assert db.version == version
    assert CoUAVs(tiny_dataset, version=version).version == version
    assert len(db.nusc.sample) == sum(f.nbr_samples for f in db.flights)


def test_not_a_dataset_raises(tmp_path: Path, tiny_dataset: Path) -> None:
    with pytest.raises(DatasetError, match="not a dataset: no version folder"):
        CoUAVs(tmp_path)
    with pytest.raises(DatasetError, match="not a dataset: .* is not a directory"):
        CoUAVs(tmp_path / "missing")
    with pytest.raises(DatasetError, match="v9.9-none holds no nuScenes table"):
        CoUAVs(tiny_dataset, version="v9.9-none")
    (tmp_path / "only-samples").mkdir()
    (tmp_path / "only-samples" / "sample.json").write_text("[]")
    with pytest.raises(DatasetError, match="no scene.json"):
        CoUAVs(tmp_path)


def test_two_versions_need_version_everywhere(tiny_copy: Path) -> None:
    """Every reader of a dataset takes ``version``; without it the error says how to pass one."""
    from devkit import stats, validate, visualize
    from devkit.torch_dataset import CollabDetectionDataset

    (version,) = [p.parent.name for p in tiny_copy.glob("*/scene.json")]
    second = tiny_copy / "v1.0-second"
    second.mkdir()
    for table in (tiny_copy / version).glob("*.json"):
        (second / table.name).write_bytes(table.read_bytes())
    db = CoUAVs(tiny_copy, version)
    readers = {  # reader, what it gives for the second version
        "CoUAVs": (lambda **kw: CoUAVs(tiny_copy, **kw).version, "v1.0-second"),
        "CollabDetectionDataset": (
            lambda **kw: len(CollabDetectionDataset(tiny_copy, None, **kw)),
            len(db.nusc.sample),
        ),
        "stats": (lambda **kw: stats.compute(tiny_copy, **kw)["version"], "v1.0-second"),
        "validate": (lambda **kw: validate.validate(tiny_copy, **kw).version, "v1.0-second"),
        "visualize": (lambda **kw: visualize.first_scene(tiny_copy, **kw), db.flights[0].name),
    }
    for name, (read, expected) in readers.items():
        with pytest.raises(DatasetError, match=r"several versions .*--version \(or version=\)"):
            read()
        assert read(version="v1.0-second") == expected, name
    assert CoUAVs(tiny_copy, version="v1.0-second").table_root == second.resolve()


def test_flights_parse_their_description(db: CoUAVs) -> None:
    assert len(db.flights) == 3
    for flight in db.flights:
        assert flight.town in schema.TOWN_STYLES
        assert flight.formation in schema.FORMATIONS
        assert flight.shape in (*schema.FORMATION_SHAPES, "none")
        assert flight.altitude_m > 0
        assert db.flight(flight.name) == flight


def test_splits_cover_every_scene_once(db: CoUAVs) -> None:
    names = [f.name for f in db.flights]
    listed = [s for split in ("train", "val", "test") for s in db.split(split)]
    assert sorted(listed) == sorted(names)
    for split in ("train", "val", "test"):
        assert all(db.split_of(s) == split for s in db.split(split))
    with pytest.raises(DatasetError, match="no split"):
        db.split("nope")


def test_the_devkits_get_scenes_of_split_resolves_our_splits(db: CoUAVs) -> None:
    """nuscenes-devkit reads splits.json for names that are not its predefined nuScenes splits;
    the file's names are such names, and ``CoUAVs.split`` takes both spellings."""
    from nuscenes.utils.splits import create_splits_scenes, get_scenes_of_split

    predefined = create_splits_scenes()
    ours = {s["name"] for s in db.nusc.scene}
    listed = []
    for split, file_name in schema.SPLIT_FILE_NAMES.items():
        assert file_name not in predefined
        scenes = get_scenes_of_split(file_name, db.nusc)
        assert scenes == db.split(split) == db.split(file_name)
        assert scenes, split  # 3 flights: one in each split
        listed += scenes
    assert sorted(listed) == sorted(ours)
    raw = json.loads((db.table_root / "splits.json").read_text())
    assert list(raw) == list(schema.SPLIT_FILE_NAMES.values())
    assert not set(get_scenes_of_split("train", db.nusc)) & ours  # the devkit's own 700 scenes


def test_samples_in_time_order(db: CoUAVs) -> None:
    for flight in db.flights:
        tokens = db.samples(flight.name)
        assert len(tokens) == flight.nbr_samples
        stamps = [db.nusc.get("sample", t)["timestamp"] for t in tokens]
        assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)


def test_agents_and_cameras(db: CoUAVs, tiny_dataset: Path) -> None:
    agents = db.agents(_first_sample(db))
    assert [a.uav for a in agents] == [0, 1]
    for agent in agents:
        assert agent.ego_to_global.shape == (4, 4) and agent.ego_to_global.dtype == np.float64
        assert tuple(agent.cameras) == schema.DIRECTIONS
        for direction, view in agent.cameras.items():
            assert view.channel == schema.channel_name(direction, agent.uav)
            assert view.image_path.is_file() and view.image_path.is_relative_to(
                tiny_dataset.resolve()
            )
            assert view.semantic_path.is_file() and view.instance_path.is_file()
            assert view.depth_path.is_file()
            assert view.intrinsic.shape == (3, 3)
            assert (view.width, view.height) == (400, 225)
            np.testing.assert_allclose(
                view.cam_to_global, agent.ego_to_global @ view.cam_to_ego, atol=1e-9
            )


def test_camera_global_round_trip(db: CoUAVs) -> None:
    rng = np.random.default_rng(0)
    points = rng.uniform(-50, 50, size=(100, 3))
    for agent in db.agents(_first_sample(db)):
        for view in agent.cameras.values():
            world = geometry.transform_points(view.cam_to_global, points)
            back = geometry.transform_points(geometry.invert_transform(view.cam_to_global), world)
            np.testing.assert_allclose(back, points, atol=1e-6)
            r = view.cam_to_global[:3, :3]
            np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-9)


def test_camera_boxes_agree_with_devkit(db: CoUAVs) -> None:
    token = _first_sample(db)
    agent = db.agents(token)[1]
    for direction, view in agent.cameras.items():
        _, expected, _ = db.nusc.get_sample_data(
            view.sample_data_token, box_vis_level=BoxVisibility.NONE
        )
        ours = db.boxes(token, frame="camera", agent=agent.uav, direction=direction)
        assert [b.token for b in ours] == [b.token for b in expected]
        for a, b in zip(ours, expected, strict=True):
            np.testing.assert_allclose(a.center, b.center, atol=1e-6)
            np.testing.assert_allclose(a.rotation_matrix, b.rotation_matrix, atol=1e-9)


def test_ego_boxes_map_back_to_global(db: CoUAVs) -> None:
    token = _first_sample(db)
    world = db.boxes(token)
    assert world, "the tiny dataset should annotate vehicles"
    for agent in db.agents(token):
        ego = db.boxes(token, frame="ego", agent=agent.uav)
        centres = geometry.transform_points(agent.ego_to_global, np.array([b.center for b in ego]))
        np.testing.assert_allclose(centres, [b.center for b in world], atol=1e-6)
    for box in world:
        assert box.name in schema.CATEGORIES
        assert box.visibility_token in schema.VISIBILITY_BINS
        assert db.nusc.get("sample_annotation", box.token)["instance_token"] == box.instance_token
    with pytest.raises(ValueError, match="needs agent"):
        db.boxes(token, frame="ego")


def test_bev_map(db: CoUAVs) -> None:
    token = _first_sample(db)
    size = db.bev_table["size_px"]
    for agent in db.agents(token):
        bev = db.bev_map(token, agent.uav)
        assert bev.classes.shape == (size, size) and bev.classes.dtype == np.uint8
        assert int(bev.classes.max()) < len(schema.BEV_CLASSES)
        assert bev.resolution_m == db.bev_table["resolution_m"]
        # gravity-aligned frame of the UAV: its heading, on the ground below it
        ego, frame = agent.ego_to_global, bev.bev_to_global
        np.testing.assert_allclose(frame[:2, 3], ego[:2, 3], atol=1e-6)
        assert abs(frame[2, 3]) < 1e-9
        np.testing.assert_allclose(frame[:3, 2], [0, 0, 1], atol=1e-9)
        heading = np.arctan2(ego[1, 0], ego[0, 0])
        assert abs(geometry.wrap_angle(np.arctan2(frame[1, 0], frame[0, 0]) - heading)) < 1e-6
    with pytest.raises(DatasetError, match="no BEV map"):
        db.bev_map(token, 99)


def test_pictures_load(db: CoUAVs) -> None:
    view = db.agents(_first_sample(db))[0].cameras["FRONT"]
    image = load_image(view.image_path)
    assert image.shape == (view.height, view.width, 3) and image.dtype == np.uint8
    semantic = load_semantic(view.semantic_path)
    assert semantic.shape == image.shape[:2] and int(semantic.max()) < len(schema.SEMANTIC_CLASSES)
    instance = load_instance(view.instance_path)
    assert instance.shape == image.shape[:2] and instance.dtype == np.uint16
    depth = load_depth(view.depth_path)
    assert depth.dtype == np.float32 and depth.min() >= 0
    with pytest.raises(DatasetError, match="cannot read"):
        load_image(view.image_path.with_name("missing.jpg"))


def test_image_annotations(db: CoUAVs) -> None:
    records = [
        (view.sample_data_token, db.image_annotations(view.sample_data_token))
        for token in _all_samples(db)
        for agent in db.agents(token)
        for view in agent.cameras.values()
    ]
    assert sum(len(r) for _, r in records) == len(db.nusc.image_annotations)
    for sd_token, recs in records:
        assert all(r["sample_data_token"] == sd_token for r in recs)


@pytest.mark.parametrize("bad", ["../outside.jpg", "/etc/hostname", "samples/../../x.jpg"])
def test_filenames_outside_dataroot_rejected(tiny_copy: Path, bad: str) -> None:
    db = CoUAVs(tiny_copy)
    path = db.table_root / "sample_data.json"
    records = json.loads(path.read_text())
    records[0]["filename"] = bad
    path.write_text(json.dumps(records))
    db = CoUAVs(tiny_copy)
    with pytest.raises(DatasetError, match="escapes the dataset root"):
        db.agents(records[0]["sample_token"])


def test_symlinks_inside_dataroot_are_followed(tiny_copy: Path) -> None:
    store = tiny_copy / "store"
    store.mkdir()
    (tiny_copy / "samples").rename(store / "samples")
    (tiny_copy / "samples").symlink_to(store / "samples")
    db = CoUAVs(tiny_copy)
    view = db.agents(_first_sample(db))[0].cameras["FRONT"]
    assert view.image_path.is_relative_to(store.resolve())
    assert load_image(view.image_path).shape == (view.height, view.width, 3)


@pytest.mark.parametrize("kind", ["image", "depth", "samples folder", "BEV map", "town map"])
def test_symlinks_out_of_dataroot_are_refused(tiny_copy: Path, tmp_path: Path, kind: str) -> None:
    db = CoUAVs(tiny_copy)
    token = _first_sample(db)
    view = db.agents(token)[0].cameras["FRONT"]
    links = {
        "image": view.image_path,
        "depth": view.depth_path,
        "samples folder": tiny_copy / "samples",
        "BEV map": db.resolve(db._bev_index[(token, 0)]["filename"]),
        "town map": db.resolve(db.nusc.map[0]["filename"]),
    }
    link = links[kind]
    target = tmp_path / "other-disk" / link.name
    target.parent.mkdir()
    link.rename(target)
    link.symlink_to(target)
    db = CoUAVs(tiny_copy)
    with pytest.raises(DatasetError, match="escapes the dataset root"):
        if kind == "BEV map":
            db.bev_map(token, 0)
        elif kind == "town map":
            db.resolve(db.nusc.map[0]["filename"])
        else:
            db.agents(token)


# --------------------------------------------------------------------------- per-camera boxes
def _image_records(root: Path) -> list[dict]:
    (version_dir,) = [p.parent for p in root.glob("*/scene.json")]
    return json.loads((version_dir / "image_annotations.json").read_text())


def test_visible_boxes_are_the_camera_s_image_annotations(db: CoUAVs, tiny_dataset: Path) -> None:
    records = _image_records(tiny_dataset)
    token = _first_sample(db)
    agent = db.agents(token)[0]
    for view in agent.cameras.values():
        sd = view.sample_data_token
        _, devkit_boxes, _ = db.nusc.get_sample_data(sd, box_vis_level=BoxVisibility.NONE)
        by_token = {b.token: b for b in devkit_boxes}
        for threshold in (0.0, 0.5):
            expected = [
                r["sample_annotation_token"]
                for r in records
                if r["sample_data_token"] == sd and r["visible_fraction"] >= threshold
            ]
            ours = db.visible_boxes(sd, threshold)
            assert [b.token for b in ours] == expected
            for box in ours:  # the same camera-frame box as the devkit's
                np.testing.assert_allclose(box.center, by_token[box.token].center, atol=1e-6)
                assert box.visible_fraction >= threshold and box.visible_pixels >= 1
    front = agent.cameras["FRONT"].sample_data_token
    world = {b.token: b for b in db.boxes(token)}
    for box in db.visible_boxes(front, frame="global"):
        np.testing.assert_allclose(box.center, world[box.token].center, atol=1e-9)
    ego = {b.token: b for b in db.boxes(token, frame="ego", agent=agent.uav)}
    for box in db.visible_boxes(front, frame="ego"):
        np.testing.assert_allclose(box.center, ego[box.token].center, atol=1e-9)
    with pytest.raises(ValueError, match="min_visible_fraction"):
        db.visible_boxes(front, 1.5)
    with pytest.raises(DatasetError, match="no sample_data"):
        db.visible_boxes("0" * 32)


def test_get_sample_data_draws_boxes_the_camera_does_not_see(db: CoUAVs) -> None:
    """The reason for :meth:`CoUAVs.visible_boxes`: the devkit keeps boxes by projection only."""
    drawn = hidden = 0
    for token in _all_samples(db):
        for agent in db.agents(token):
            for view in agent.cameras.values():
                sd = view.sample_data_token
                _, boxes, _ = db.nusc.get_sample_data(sd, box_vis_level=BoxVisibility.ANY)
                seen = {b.token for b in db.visible_boxes(sd)}
                assert seen <= {b.token for b in db.boxes(token)}
                drawn += len(boxes)
                hidden += sum(b.token not in seen for b in boxes)
    assert drawn > 0 and 0 < hidden < drawn
