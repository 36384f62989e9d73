"""Tests of devkit/rerun_view.py: the written .rrd read back with Rerun's own reader."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from coperception_uavs.core import geometry
from devkit import rerun_view
from devkit.dataset import CoUAVs

rr = pytest.importorskip("rerun", reason="the viewer extra (rerun-sdk) is not installed")
import rerun.dataframe  # noqa: E402


def _prediction(token: str, box, ego: int, shift: float, score: float) -> dict:
    return {
        "sample_token": token,
        "translation": (np.asarray(box.center) + [shift, 0.0, 0.0]).tolist(),
        "size": box.wlh.tolist(),
        "rotation": box.orientation.elements.tolist(),
        "velocity": [0.0, 0.0],
        "detection_name": box.name,
        "detection_score": score,
        "attribute_name": "vehicle.moving",
        "ego": ego,
    }


@pytest.fixture(scope="module")
def recording(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory):
    """(dataset, scene, the .rrd read back): a val flight with one TP and one FP per sample."""
    ds = CoUAVs(tiny_dataset)
    scene = ds.split("val")[0]
    results = {}
    for token in ds.samples(scene):
        box = ds.boxes(token)[0]
        results[token] = [
            _prediction(token, box, 1, 0.0, 0.9),
            _prediction(token, box, 1, 40.0, 0.5),
        ]
    folder = tmp_path_factory.mktemp("rrd")
    predictions = folder / "predictions.json"
    predictions.write_text(json.dumps({"meta": {"use_camera": True}, "results": results}))
    out = rerun_view.view(tiny_dataset, scene, predictions, folder / "flight.rrd")
    assert out == folder / "flight.rrd" and not list(folder.glob("*.partial"))
    return ds, scene, rerun.dataframe.load_recording(str(out))


def _column(rec, entity: str, component: str) -> list:
    """The values of one component per timeline step (row ``sample`` = step)."""
    table = rec.view(index=rerun_view.TIMELINE, contents=entity).select().read_all()
    steps = table.column(rerun_view.TIMELINE).to_pylist()
    values = table.column(f"{entity}:{component}").to_pylist()
    return [v for _, v in sorted(zip(steps, values, strict=True))]


def test_entity_paths(recording) -> None:
    ds, scene, rec = recording
    entities = {str(c).split("(", 1)[1].split(":", 1)[0] for c in rec.schema().component_columns()}
    expected = {
        "/world",
        "/world/boxes",
        "/world/velocity",
        "/world/town/map",
        "/world/town/footprint",
        "/world/predictions/ego_1",
    }
    for agent in ds.agents(ds.samples(scene)[0]):
        k = agent.uav
        expected |= {f"/world/uav_{k}", f"/world/trajectories/uav_{k}", f"/world/bev/uav_{k}"}
        expected.add(f"/world/bev/uav_{k}/map")
        for view in agent.cameras.values():
            base = f"/world/uav_{k}/{view.channel}"
            expected |= {base, f"{base}/rgb", f"{base}/semantic", f"{base}/depth"}
    assert entities == expected


def test_counts_per_timeline_step(recording) -> None:
    ds, scene, rec = recording
    tokens = ds.samples(scene)
    centres = _column(rec, "/world/boxes", "PoseTranslation3D")
    assert [len(c) for c in centres] == [len(ds.boxes(t)) for t in tokens]
    ids = _column(rec, "/world/boxes", "instance_id")
    instance = {r["token"]: k for k, r in enumerate(ds.nusc.instance)}
    assert ids[1] == [instance[b.instance_token] for b in ds.boxes(tokens[1])]
    track = _column(rec, "/world/trajectories/uav_0", "LineStrip3D")
    assert [len(strip[0]) for strip in track] == list(range(1, len(tokens) + 1))
    colours = _column(rec, "/world/predictions/ego_1", "Color")
    tp, fp = (
        int.from_bytes(bytes([*rgb, 255]), "big") for rgb in (rerun_view.TP_RGB, rerun_view.FP_RGB)
    )
    assert colours == [[tp, fp]] * len(tokens)


def test_one_camera_pose_and_intrinsics(recording) -> None:
    ds, scene, rec = recording
    step = 1
    agent = ds.agents(ds.samples(scene)[step])[-1]
    view = agent.cameras["LEFT"]
    base = f"/world/uav_{agent.uav}"
    k = _column(rec, f"{base}/{view.channel}", "PinholeProjection")[step]
    np.testing.assert_allclose(np.reshape(k, (3, 3)).T, view.intrinsic, rtol=1e-6)  # column-major
    size = _column(rec, f"{base}/{view.channel}", "Resolution")[step]
    assert list(size[0]) == [view.width, view.height]

    def pose(entity: str) -> np.ndarray:
        r = _column(rec, entity, "TransformMat3x3")[step][0]
        t = _column(rec, entity, "Translation3D")[step][0]
        return geometry.make_transform(np.reshape(r, (3, 3)).T, t)

    cam_to_global = pose(base) @ pose(f"{base}/{view.channel}")
    np.testing.assert_allclose(cam_to_global, view.cam_to_global, atol=1e-4)


def test_a_bad_predictions_file_is_one_clear_error(tiny_dataset: Path, tmp_path: Path) -> None:
    bad = tmp_path / "p.json"
    bad.write_text(json.dumps({"results": {"t": [{"translation": [0, 0, 0]}]}}))
    with pytest.raises(rerun_view.DatasetError, match="ego"):
        rerun_view.view(tiny_dataset, None, bad, tmp_path / "x.rrd")
    assert not (tmp_path / "x.rrd").exists()


def test_without_a_display_or_out_it_says_what_to_do(
    tiny_dataset: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    from coperception_uavs.cli import main

    for name in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setattr(rerun_view.sys, "platform", "linux")
    assert main(["view", str(tiny_dataset)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--out" in err and "--serve" in err
