"""What every collaborative detector takes: one sample's agents, and a communication plan."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch

#: Keys of a collated batch that a detector reads (the rest are targets or bookkeeping).
INPUT_KEYS = ("images", "intrinsics", "cam2ego", "ego2global")
#: Target keys of :func:`devkit.targets.build_targets`, per agent as ego.
TARGET_KEYS = ("heatmap", "offset", "log_size", "rot", "z", "indices", "mask")


@dataclass(frozen=True)
class AgentInputs:
    """The A agents of one sample (V cameras each), as the dataset gives them.

    ``images`` <float32: A, V, 3, H, W> in [0, 1]; ``intrinsics`` <A, V, 3, 3> for those images;
    ``cam2ego`` <A, V, 4, 4>; ``ego2global`` <A, 4, 4> (the noisy poses when noise is on: the
    model only ever sees these).
    """

    images: torch.Tensor
    intrinsics: torch.Tensor
    cam2ego: torch.Tensor
    ego2global: torch.Tensor

    @property
    def num_agents(self) -> int:
        return int(self.images.shape[0])

    def to(self, device: torch.device | str) -> AgentInputs:
        return AgentInputs(*(getattr(self, k).to(device, non_blocking=True) for k in INPUT_KEYS))


def batch_inputs(batch: Mapping[str, Any]) -> list[AgentInputs]:
    """Split a collated batch (leading dimension B) into B :class:`AgentInputs`."""
    size = int(batch["images"].shape[0])
    return [AgentInputs(*(batch[k][b] for k in INPUT_KEYS)) for b in range(size)]


def batch_targets(batch: Mapping[str, Any], device: torch.device | str) -> list[dict[str, Any]]:
    """Per-sample target dicts (every agent as ego) of a collated batch, on ``device``."""
    size = len(batch["sample_token"])
    return [
        {k: batch[k][b].to(device, non_blocking=True) for k in TARGET_KEYS} for b in range(size)
    ]


@dataclass(frozen=True)
class CommPlan:
    """How much a sample may communicate: cells per message in each round (len = rounds).

    ``cells_per_round[k]`` is the number of BEV cells each sender may put in one message of
    round k (the same for every edge). ``threshold`` switches selection to the threshold mode
    (cells whose smoothed score exceeds it, capped by the round's cells). ``per_receiver``
    makes ``cells_per_round[k]`` a cap on what each receiver takes from all its senders
    together in round k (receiver-capped top-k) instead of a size per message.
    """

    cells_per_round: tuple[int, ...]
    threshold: float | None = None
    per_receiver: bool = False

    @property
    def rounds(self) -> int:
        return len(self.cells_per_round)

    @staticmethod
    def silent(rounds: int = 1) -> CommPlan:
        """No communication at all (the no-collaboration setting)."""
        return CommPlan((0,) * rounds)
