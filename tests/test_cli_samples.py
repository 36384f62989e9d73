"""``cpuav list-samples`` and ``explain --sample`` by index, by scene/frame or by token."""

from __future__ import annotations

from pathlib import Path

import pytest

from coperception_uavs import cli
from coperception_uavs.core.errors import UserError
from devkit.dataset import CoUAVs


def _listed(tiny_dataset: Path, capsys: pytest.CaptureFixture[str]) -> list[list[str]]:
    assert cli.main(["list-samples", str(tiny_dataset)]) == 0
    header, *rows = capsys.readouterr().out.strip().splitlines()
    assert header.split() == ["index", "scene", "frame", "token"]
    return [row.split() for row in rows]


def test_list_samples_prints_every_sample_with_its_scene_and_frame(
    tiny_dataset: Path, capsys: pytest.CaptureFixture[str]
):
    db = CoUAVs(tiny_dataset)
    expected = [
        [str(i), scene, str(frame), token]
        for i, (scene, frame, token) in enumerate(
            (f.name, frame, token)
            for f in db.flights
            for frame, token in enumerate(db.samples(f.name))
        )
    ]
    assert _listed(tiny_dataset, capsys) == expected


@pytest.fixture()
def explained(monkeypatch: pytest.MonkeyPatch) -> None:
    """``explain`` that stops at once, naming the sample token it was given."""
    from model.scoring import explain

    def report(checkpoint, data, token, *args, **kwargs):
        raise UserError(f"explained {token}")

    monkeypatch.setattr(explain, "explain", report)


def _explain(tiny_dataset: Path, tmp_path: Path, sample: str) -> list[str]:
    argv = ["explain", "--checkpoint", str(tmp_path / "run"), "--data", str(tiny_dataset)]
    assert cli.main([*argv, "--sample", sample, "--ego", "0", "--out", str(tmp_path)]) == 2
    return argv


def test_explain_takes_a_sample_by_index_scene_frame_or_token(
    tiny_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], explained: None
):
    rows = _listed(tiny_dataset, capsys)
    index, scene, frame, token = rows[4]
    for sample in (index, f"{scene}/{frame}", token):
        _explain(tiny_dataset, tmp_path, sample)
        assert capsys.readouterr().err.strip() == f"explained {token}"


@pytest.mark.parametrize(
    ("sample", "message"),
    [
        ("99", "has samples 0.."),
        ("flight-0000/7", "flight-0000 has frames 0.."),
        ("flight-9999/0", "no scene 'flight-9999'"),
        ("f" * 32, "no such sample in"),
        ("-1", "no such sample in"),
    ],
)
def test_an_unknown_sample_is_one_line_that_says_how_to_list_them(
    tiny_dataset: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    explained: None,
    sample: str,
    message: str,
):
    _explain(tiny_dataset, tmp_path, sample)
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith(f"--sample {sample}") or line.startswith(f"--sample '{sample}'")
    assert message in line
    assert "`cpuav list-samples " in line or "(have: flight-0000, " in line
