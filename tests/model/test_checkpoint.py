"""model.runtime.checkpoint: one loader that accepts only our files and never runs what a file carries."""

from __future__ import annotations

import os
import pickle
import re
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from model.config import run_config_to_dict
from model.runtime import checkpoint
from tests.model.conftest import small_run_config


class _Payload:
    """A pickled object whose unpickling would run code (touch a file)."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.mknod, (str(self.marker),))


def _saved(path: Path, **changes: object) -> Path:
    cfg = small_run_config()
    checkpoint.save(path, cfg, 3, {"w": torch.ones(2)}, {"optimizer": {}})
    if changes:
        payload = torch.load(path, weights_only=True)
        payload.update(changes)
        torch.save(payload, path)
    return path


def test_round_trip_from_a_file_or_a_run_directory(tmp_path: Path) -> None:
    _saved(tmp_path / checkpoint.LATEST)
    for where in (tmp_path, tmp_path / checkpoint.LATEST):
        ckpt = checkpoint.load(where)
        assert ckpt.step == 3 and ckpt.method == "where2comm"
        assert run_config_to_dict(ckpt.config) == run_config_to_dict(small_run_config())
        assert torch.equal(ckpt.model["w"], torch.ones(2))
    assert not list(tmp_path.glob("*.partial"))


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"format": "something-else"}, "not a coperception-uavs checkpoint"),
        (
            {"format_version": 99, "package_version": "9.9"},
            r"another version \(format version 99, written by coperception-uavs 9.9\)",
        ),
        ({"method": "yolo"}, "unknown method"),
        ({"config": {"model": {"grid": {"range_m": -1}}}}, "invalid config"),
        ({"method": "no_collab"}, "method and config disagree"),
        ({"model": None}, "lacks model weights"),
    ],
)
def test_refuses_files_that_are_not_ours(tmp_path: Path, changes: dict, message: str) -> None:
    path = _saved(tmp_path / "c.pt", **changes)
    with pytest.raises(checkpoint.CheckpointError, match=message):
        checkpoint.load(path)


def test_never_runs_what_a_file_carries(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pt"
    torch.save({"format": checkpoint.FORMAT, "x": _Payload(marker)}, path)
    with pytest.raises(checkpoint.CheckpointError, match="objects that a safe load refuses"):
        checkpoint.load(path)
    assert not marker.exists()
    (tmp_path / "plain.pkl").write_bytes(pickle.dumps(_Payload(marker)))
    with pytest.raises(checkpoint.CheckpointError):
        checkpoint.load(tmp_path / "plain.pkl")
    assert not marker.exists()


def test_missing_and_garbage_paths(tmp_path: Path) -> None:
    with pytest.raises(checkpoint.CheckpointError, match="no such checkpoint"):
        checkpoint.load(tmp_path / "nope.pt")
    with pytest.raises(checkpoint.CheckpointError, match="run directory has no"):
        checkpoint.load(tmp_path)
    (tmp_path / "junk.pt").write_bytes(bytes(range(256)))
    with pytest.raises(
        checkpoint.CheckpointError, match=r"junk.pt: not a checkpoint \(not a torch"
    ):
        checkpoint.load(tmp_path / "junk.pt")


def test_a_text_file_is_not_a_checkpoint(tmp_path: Path) -> None:
    notes = tmp_path / "notes.txt"
    for text, what in [
        ("hello world\n", r"not a checkpoint \(a text file\)"),
        ("]]]\n", r"not a checkpoint \(a text file\)"),
        ("", r"an empty file \(0 bytes\), not a checkpoint"),
    ]:
        notes.write_text(text)
        with pytest.raises(checkpoint.CheckpointError) as refused:
            checkpoint.load(notes)
        assert re.fullmatch(f"{re.escape(str(notes))}: {what}", str(refused.value))


def test_a_truncated_checkpoint_says_how_much_is_missing(tmp_path: Path) -> None:
    path = _saved(tmp_path / "c.pt")
    whole = path.read_bytes()
    assert torch.load(path, weights_only=True)["file_bytes"] == f"{len(whole):020d}"
    for kept in (len(whole) // 2, len(whole) - 1, 200):
        path.write_bytes(whole[:kept])
        with pytest.raises(checkpoint.CheckpointError) as refused:
            checkpoint.load(path)
        expected = f"{path}: a truncated checkpoint ({kept} bytes read, {len(whole)} expected)"
        assert str(refused.value) == expected
    path.write_bytes(whole[:10])  # inside the zip's first header
    with pytest.raises(checkpoint.CheckpointError) as refused:
        checkpoint.load(path)
    assert (
        str(refused.value) == f"{path}: a truncated checkpoint (10 bytes read, its end is missing)"
    )
    payload = torch.load(_saved(tmp_path / "older.pt"), weights_only=True)
    del payload["file_bytes"]  # written before the field
    torch.save(payload, path)
    path.write_bytes(path.read_bytes()[:-100])
    with pytest.raises(checkpoint.CheckpointError) as refused:
        checkpoint.load(path)
    assert str(refused.value).endswith(
        f"truncated checkpoint ({len(path.read_bytes())} bytes read, its end is missing)"
    )


def test_backbone_weights_go_to_any_method_of_the_same_shape(tmp_path: Path) -> None:
    from model.methods.registry import build_detector
    from tests.model.conftest import small_model_config

    source = build_detector(small_model_config("no_collab"))
    path = tmp_path / "c.pt"
    checkpoint.save(path, small_run_config("no_collab"), 1, source.state_dict(), {})
    target = build_detector(small_model_config("v2vnet"))
    checkpoint.load_backbone(target, checkpoint.load(path))
    for key, value in source.state_dict().items():
        if key.startswith(checkpoint.BACKBONE_PREFIXES):
            assert torch.equal(target.state_dict()[key], value), key
    wider = small_run_config("no_collab")
    wider_model = build_detector(
        replace(wider.model, head=replace(wider.model.head, head_channels=8))
    )
    checkpoint.save(path, wider, 1, wider_model.state_dict(), {})
    with pytest.raises(checkpoint.CheckpointError, match="do not fit"):
        checkpoint.load_backbone(target, checkpoint.load(path))
    checkpoint.save(path, wider, 1, {"w": torch.ones(1)}, {})
    with pytest.raises(checkpoint.CheckpointError, match="no encoder and head weights"):
        checkpoint.load_backbone(target, checkpoint.load(path))
