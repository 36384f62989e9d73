"""``cpuav explain`` (model.scoring.explain, devkit.explain_figure) on a 2-step Where2comm of the tiny set."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from coperception_uavs import cli
from devkit.explain_figure import draw_explanation
from devkit.torch_dataset import CollabDetectionDataset
from model.config import GridConfig
from model.encoding.warp import bev_relative_transforms
from model.fusion.attention import received_cells
from model.methods.registry import build_detector
from model.runtime import checkpoint
from model.scoring.explain import explain_sample, load_sample
from model.scoring.infer import load_detector
from model.training import train
from tests.model.conftest import small_run_config


@pytest.fixture(scope="module")
def run_dir(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("explain") / "run"
    cfg = small_run_config("where2comm", steps=2)
    # 64 m forward × 96 m lateral (32 × 48 cells, a rectangle like the default), so that the
    # tiny set's discipline pairs (40 m apart) overlap
    grid = GridConfig(range_m=64.0, m_per_cell=2.0, width_m=96.0)
    wide = replace(cfg, model=replace(cfg.model, grid=grid))
    train.train(tiny_dataset, out, wide, device="cpu")
    return out


@pytest.fixture(scope="module")
def token(tiny_dataset: Path) -> str:
    """A sample whose two UAVs fly 40 m apart."""
    entries = CollabDetectionDataset(tiny_dataset, None).entries
    spacing = [np.linalg.norm(np.diff(e.ego2global[:, :2, 3], axis=0)) for e in entries]
    return entries[int(np.argmin(spacing))].sample_token


def _explain(run_dir: Path, data: Path, token: str, out: Path, *extra: str) -> int:
    args = [
        "explain",
        "--checkpoint",
        str(run_dir),
        "--data",
        str(data),
        "--sample",
        token,
        "--out",
        str(out),
        "--device",
        "cpu",
        *extra,
    ]
    return cli.main(args)


def test_explain_draws_the_selection_the_model_used(
    run_dir: Path, tiny_dataset: Path, token: str, tmp_path: Path
) -> None:
    assert _explain(run_dir, tiny_dataset, token, tmp_path, "--ego", "1", "--budget", "0.5") == 0
    assert (tmp_path / "explain.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    drawn = np.load(tmp_path / "explain.npz")
    assert str(drawn["sample_token"]) == token and int(drawn["ego"]) == 1
    assert drawn["confidence"].shape == drawn["attention"].shape == (32, 48)
    assert float(drawn["width_m"]) == 96.0
    neighbour = int(drawn["neighbour"])
    assert neighbour == 0  # two UAVs: the other one

    # The same forward, watched: the detector's own masks and what its fusion received.
    detector, cfg = load_detector(run_dir, torch.device("cpu"))
    seen: dict[str, object] = {}
    detector.register_forward_hook(lambda _m, _i, output: seen.update(output=output))
    detector.fusion.register_forward_hook(lambda _m, inputs, _o: seen.update(received=inputs[1]))
    item = load_sample(cfg, tiny_dataset, token, None)
    again = explain_sample(detector, cfg, item, 1, budget=0.5)
    (round_,) = seen["output"].rounds
    used = round_.masks[neighbour, 1, 0].numpy()
    assert np.array_equal(drawn["mask"], used)
    # the budget, exactly, of the cells that land in the ego's square (receiver-aware)
    poses = torch.as_tensor(item["ego2global"]).float()
    landing = received_cells(
        bev_relative_transforms(poses),
        detector.grid,
        torch.ones(2, 1, *detector.grid.shape),
    )
    landed = int(landing[neighbour, 1].sum())
    assert used.sum() == min(math.floor(0.5 * detector.num_cells), landed) > 0
    received = seen["received"][1, 1, 0].numpy()  # ego 1's row, the neighbour after the ego
    assert np.array_equal(drawn["mask_in_ego"], received)
    assert 0 < received.sum() <= used.sum()
    assert np.array_equal(drawn["confidence"], round_.confidence[neighbour, 0].numpy())
    np.testing.assert_allclose(drawn["request"], 1 - round_.confidence[1, 0].numpy(), atol=1e-7)
    attention = round_.attention[1].mean(0)[1].numpy()
    np.testing.assert_allclose(drawn["attention"], attention, rtol=1e-6)
    assert (drawn["attention"][received == 0] == 0).all()  # nothing fused where nothing came
    for key, value in again.arrays().items():
        assert np.array_equal(drawn[key], value), key
    assert drawn["ego_image"].shape == (*cfg.model.encoder.image_size, 3)
    assert np.array_equal(drawn["gt_boxes"], item["gt_boxes"][1].double().numpy())


def _one_line_exit_2(code: int, capsys: pytest.CaptureFixture, needle: str) -> None:
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and needle in err, err


def test_bad_input_is_one_line_and_exit_2(
    run_dir: Path, tiny_dataset: Path, token: str, tmp_path: Path, capsys
) -> None:
    out = tmp_path / "out"
    _one_line_exit_2(
        _explain(run_dir, tiny_dataset, "f" * 32, out, "--ego", "0"), capsys, "no such sample"
    )
    _one_line_exit_2(_explain(run_dir, tiny_dataset, token, out, "--ego", "2"), capsys, "--ego 2")
    _one_line_exit_2(
        _explain(run_dir, tiny_dataset, token, out, "--ego", "0", "--neighbour", "0"),
        capsys,
        "--neighbour",
    )
    text = tmp_path / "notes.txt"
    text.write_text("not a checkpoint\n")
    _one_line_exit_2(_explain(text, tiny_dataset, token, out, "--ego", "0"), capsys, "notes.txt")
    single = small_run_config("no_collab")
    torch.manual_seed(0)
    checkpoint.save(
        tmp_path / "single.pt", single, 0, build_detector(single.model).state_dict(), {}
    )
    _one_line_exit_2(
        _explain(tmp_path / "single.pt", tiny_dataset, token, out, "--ego", "0"),
        capsys,
        "needs where2comm",
    )
    assert not out.exists()


def test_the_figure_names_the_arrays_it_lacks(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="mask_in_ego"):
        draw_explanation({"mask": np.zeros((4, 4))}, tmp_path / "explain.png")
    assert not (tmp_path / "explain.png").exists()
