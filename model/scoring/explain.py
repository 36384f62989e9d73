"""The paper's Figure 5 for one sample: what Where2comm computed, sent and fused for one ego.

One forward of a trained Where2comm on one sample (no localisation noise, one round, a given
budget) collects, for the ego and one neighbour: both agents' camera views (as the model saw
them), the neighbour's spatial confidence map C (its own grid), the ego's request map
R = 1 − C (its grid), the selection mask M neighbour → ego (the neighbour's grid) and where it
landed in the ego's grid, the fusion's attention weight on the neighbour (mean over heads, the
ego's grid), and the ego's detections before collaboration (from F⁽⁰⁾) and after, with the
ground truth. Everything comes from the outputs the detector already returns
(:class:`~model.methods.detector.RoundOutput`), never from a second computation.

:func:`explain_sample` works on a loaded detector; :func:`explain` loads the checkpoint and the
sample (bad input raises :class:`ExplainError`, one line). The drawing is
:func:`devkit.explain_figure.draw_explanation`, on the plain arrays of
:meth:`Explanation.arrays`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from coperception_uavs.core import schema
from coperception_uavs.core.errors import UserError
from coperception_uavs.core.geometry import Grid
from devkit.torch_dataset import CollabDetectionDataset
from model.communication.messages import request_map
from model.config import EXPLAIN_BUDGET, HeadConfig, RunConfig
from model.encoding.inputs import AgentInputs
from model.encoding.warp import bev_relative_transforms, warp_to_ego
from model.heads.decoder import DetectionMaps, postprocess
from model.methods.early_fusion import ego_first_order
from model.methods.registry import plan_for_budget, spec_of
from model.methods.where2comm import Where2comm
from model.runtime.data import dataset_config
from model.scoring.infer import load_detector

#: Budget of the figure unless told otherwise: a sparse message, as in the paper's figure.


class ExplainError(UserError):
    """An explanation that cannot be made (unknown sample, ego out of range, wrong method)."""


@dataclass(frozen=True)
class Explanation:
    """The panels of Figure 5 as plain arrays (H × W maps, boxes <n, 7> in the ego's frame)."""

    sample_token: str
    ego: int  # index of the ego among the sample's agents
    neighbour: int
    agent_ids: tuple[int, ...]
    camera: str
    budget: float
    range_m: float
    m_per_cell: float
    width_m: float
    ego_image: np.ndarray  # <uint8: H, W, 3>
    neighbour_image: np.ndarray
    confidence: np.ndarray  # <float32: S, S> C of the neighbour, its grid
    request: np.ndarray  # <float32: S, S> R of the ego, its grid
    mask: np.ndarray  # <float32: S, S> M neighbour → ego, the neighbour's grid
    mask_in_ego: np.ndarray  # <float32: S, S> the cells of M that reached the ego's grid
    attention: np.ndarray  # <float32: S, S> fusion weight on the neighbour, the ego's grid
    before_boxes: np.ndarray
    before_scores: np.ndarray
    after_boxes: np.ndarray
    after_scores: np.ndarray
    gt_boxes: np.ndarray
    heading_rad: np.ndarray  # <float: A> each agent's heading, from east (+x) towards north (+y)

    def arrays(self) -> dict[str, np.ndarray]:
        """Every field as an array (what the figure draws; saved as ``explain.npz``)."""
        return {k: np.asarray(v) for k, v in self.__dict__.items()}


def _image(images: torch.Tensor, agent: int, view: int) -> np.ndarray:
    """<uint8: H, W, 3> of ``images`` <A, V, 3, H, W> in [0, 1]."""
    return (images[agent, view].permute(1, 2, 0).clamp(0, 1) * 255).round().byte().numpy()


def _numpy(t: torch.Tensor) -> np.ndarray:
    return t.detach().float().cpu().numpy()


def _ego_boxes(maps: DetectionMaps, grid: Grid, head: HeadConfig, ego: int) -> list[np.ndarray]:
    """[boxes <n, 7>, scores <n>] of the ego's map, decoded as the predictor decodes."""
    det = postprocess(maps, grid, head.max_detections, head.score_threshold, head.nms_iou)[ego]
    return [det.boxes.double().cpu().numpy(), det.scores.double().cpu().numpy()]


def _check_agents(agents: int, ego: int, neighbour: int | None) -> None:
    if agents < 2:
        raise ExplainError(f"the sample has {agents} agent(s); an explanation needs two")
    if not 0 <= ego < agents:
        raise ExplainError(f"--ego {ego}: the sample has agents 0..{agents - 1}")
    if neighbour is not None and (not 0 <= neighbour < agents or neighbour == ego):
        raise ExplainError(f"--neighbour {neighbour}: choose another agent than the ego")


def explain_sample(
    detector: Where2comm,
    cfg: RunConfig,
    item: dict,
    ego: int,
    *,
    neighbour: int | None = None,
    budget: float = EXPLAIN_BUDGET,
    camera: str = schema.DIRECTIONS[0],
) -> Explanation:
    """Figure 5's arrays of a dataset ``item`` (:class:`CollabDetectionDataset`) for ``ego``.

    ``neighbour`` defaults to the agent the fusion weighed most over the ego's grid.
    """
    agents = len(item["agent_ids"])
    _check_agents(agents, ego, neighbour)
    device = next(detector.parameters()).device
    inputs = AgentInputs(*(item[k] for k in ("images", "intrinsics", "cam2ego", "ego2global")))
    detector.eval()
    with torch.no_grad():
        output = detector(inputs.to(device), plan_for_budget(detector, budget, 1))
    (round_,) = output.rounds
    order = ego_first_order(agents, ego)  # the fusion's agent axis, ego first
    weights = round_.attention[ego].mean(0)  # [A (ego first), S, S]
    if neighbour is None:
        neighbour = order[1 + int(weights[1:].flatten(1).sum(1).argmax())]
    transforms = bev_relative_transforms(inputs.ego2global.to(device))
    landed = warp_to_ego(round_.masks[:, ego], transforms, detector.grid)[ego, neighbour, 0]
    before, after = (
        _ego_boxes(m, detector.grid, cfg.model.head, ego) for m in (output.single, output.final)
    )
    view = schema.DIRECTIONS.index(camera)
    grid = cfg.model.grid
    pose = inputs.ego2global.double().numpy()
    return Explanation(
        sample_token=item["sample_token"],
        ego=ego,
        neighbour=neighbour,
        agent_ids=tuple(item["agent_ids"].tolist()),
        camera=camera,
        budget=budget,
        range_m=grid.range_m,
        m_per_cell=grid.m_per_cell,
        width_m=grid.width_m,
        ego_image=_image(item["images"], ego, view),
        neighbour_image=_image(item["images"], neighbour, view),
        confidence=_numpy(round_.confidence[neighbour, 0]),
        request=_numpy(request_map(round_.confidence[ego, 0])),
        mask=_numpy(round_.masks[neighbour, ego, 0]),
        mask_in_ego=_numpy(landed > 0.5),
        attention=_numpy(weights[order.index(neighbour)]),
        before_boxes=before[0],
        before_scores=before[1],
        after_boxes=after[0],
        after_scores=after[1],
        gt_boxes=item["gt_boxes"][ego].double().numpy(),
        heading_rad=np.arctan2(pose[:, 1, 0], pose[:, 0, 0]),
    )


def load_sample(cfg: RunConfig, data: str | Path, sample_token: str, version: str | None) -> dict:
    """The dataset item of ``sample_token`` as ``cfg`` reads it (every agent, no noise)."""
    data_cfg = replace(
        dataset_config(cfg),
        shuffle_agents=False,
        max_agents=None,
        loc_noise_std_m=0.0,
        loc_noise_std_deg=0.0,
    )
    dataset = CollabDetectionDataset(data, None, data_cfg, version=version)
    tokens = [e.sample_token for e in dataset.entries]
    if sample_token not in tokens:
        raise ExplainError(f"--sample {sample_token!r}: no such sample in {data}")
    return dataset[tokens.index(sample_token)]


def explain(
    checkpoint: str | Path,
    data: str | Path,
    sample_token: str,
    ego: int,
    *,
    neighbour: int | None = None,
    budget: float = EXPLAIN_BUDGET,
    camera: str = schema.DIRECTIONS[0],
    version: str | None = None,
    device: torch.device | str = "cpu",
) -> Explanation:
    """:func:`explain_sample` of a Where2comm checkpoint (file or run directory) on a sample."""
    if camera not in schema.DIRECTIONS:
        raise ExplainError(f"--camera {camera!r}: choose one of {', '.join(schema.DIRECTIONS)}")
    if not 0 <= budget <= 1:
        raise ExplainError(f"--budget {budget}: a fraction of the BEV cells in [0, 1]")
    detector, cfg = load_detector(checkpoint, torch.device(device))
    if not spec_of(detector).explainable:
        raise ExplainError(
            f"{checkpoint}: a {cfg.model.method} checkpoint; the explanation needs where2comm"
        )
    item = load_sample(cfg, data, sample_token, version)
    return explain_sample(
        detector, cfg, item, ego, neighbour=neighbour, budget=budget, camera=camera
    )
