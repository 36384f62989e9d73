"""The flight MP4: H.264 where the installed OpenCV can write it, else MPEG-4 Part 2."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from devkit import visualize

#: The codec tags OpenCV reads back from a video written with each fourcc.
READ_BACK = {"avc1": {"avc1", "h264", "H264"}, "mp4v": {"FMP4", "mp4v"}}


@pytest.fixture()
def fresh_probe():
    visualize.mp4_fourcc.cache_clear()
    yield
    visualize.mp4_fourcc.cache_clear()


def test_the_video_is_in_the_probed_codec(tmp_path: Path, fresh_probe: None) -> None:
    frames = [np.full((33, 47, 3), 40 * i, np.uint8) for i in range(3)]
    video = visualize.write_video(tmp_path / "flight.mp4", frames)
    capture = cv2.VideoCapture(str(video))
    tag = int(capture.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little").decode("ascii")
    count = 0
    while capture.read()[0]:
        count += 1
    assert count == 3 and tag in READ_BACK[visualize.mp4_fourcc()]


def test_the_probe_prefers_h264_and_falls_back_to_mp4v(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    fresh_probe: None,
    capfd: pytest.CaptureFixture[str],
) -> None:
    assert visualize.MP4_FOURCCS == ("avc1", "mp4v")
    chosen = visualize.mp4_fourcc()
    assert capfd.readouterr().err == ""  # a missing H.264 encoder is no error to log
    h264 = visualize._writes_mp4(tmp_path / "probe.mp4", "avc1")
    assert chosen == ("avc1" if h264 else "mp4v")
    visualize.mp4_fourcc.cache_clear()
    monkeypatch.setattr(visualize, "_writes_mp4", lambda path, fourcc: True)
    assert visualize.mp4_fourcc() == "avc1"
