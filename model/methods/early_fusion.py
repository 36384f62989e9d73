"""Early fusion, the ceiling: every agent's raw images reach every ego, and the one shared
camera encoder lifts all of them into the ego's BEV grid (UAV3D's upper bound; DiscoNet's
teacher).

The lifting needs nothing new. A camera's grid-sample positions depend on its pose in the body
frame whose BEV grid is filled (:func:`model.encoding.encoder.project_cells`), so agent j's camera v is,
for ego i, one more camera of i's with the pose ``inv(P_i) · P_j · cam2ego_jv``
(:func:`cameras_in_ego_frames`; ``P`` the noisy poses the model is given, so localisation noise
misplaces the neighbours' pixels exactly as it misplaces their features in the other methods).
Every ego then lifts its A·V cameras (its own first) with the encoder's own lifting module; the
coverage channel keeps the encoder's unit, seeing cameras per V, so a cell no neighbour camera
sees gets exactly the ego-only lifted features (:func:`lift_all_cameras`). The BEV backbone and
the CenterNet head are the shared ones (same submodule names as every method, so the
single-agent weights load as they are). With one agent the detector *is* the single-agent path.

Its F⁽⁰⁾ (:meth:`EarlyFusion.encode`) is therefore already fused, and there is no collaboration
round after it: :meth:`EarlyFusion.collaborate` decodes F⁽⁰⁾ into the one output the trainer
scores (:class:`EarlyFusionOutput`: ``single`` and ``final``), and ``comm`` lists the images
each directed edge carried (:class:`ImageMessage`). F⁽⁰⁾ depends on the neighbours and on their
poses, so a cache of it is only valid for the agents and the poses it was computed with.

Bytes of one directed edge sender → receiver, carrying the sender's V images at the model's
input resolution H × W (:func:`model.communication.messages.image_paper_bytes`, ``image_honest_bytes``):

- paper-style: the paper's volume convention (every value as float32, "× 32 / 8") applied to
  the pixels the encoder consumes, V · 3 · H · W · 4;
- honest: what a link must carry, V · (3 · H · W) bytes of 8-bit RGB plus each camera's
  intrinsics and mount (9 + 16 float32) and the sender's pose (16 float32). A lossy image codec
  would carry less, at the cost of the pixels the receiver lifts.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor, nn

from coperception_uavs.core import schema
from model.communication.messages import image_honest_bytes, image_paper_bytes
from model.encoding.inputs import AgentInputs, CommPlan
from model.encoding.warp import invert_rigid
from model.methods.detector import CollaborativeDetector, CollabOutput


@dataclass(frozen=True)
class ImageMessage:
    """Early fusion's communication on one directed edge sender → receiver: the sender's
    ``num_images`` camera images of ``image_hw`` (H, W) and what lifting them needs."""

    round: int
    sender: int
    receiver: int
    num_images: int
    image_hw: tuple[int, int]

    @property
    def paper_bytes(self) -> int:
        return image_paper_bytes(self.num_images, self.image_hw)

    @property
    def honest_bytes(self) -> int:
        return image_honest_bytes(self.num_images, self.image_hw)


def image_messages(agents: int, views: int, image_hw: tuple[int, int]) -> list[ImageMessage]:
    """One :class:`ImageMessage` per ordered pair sender ≠ receiver, sender-major."""
    return [
        ImageMessage(0, j, i, views, image_hw)
        for j in range(agents)
        for i in range(agents)
        if i != j
    ]


# --------------------------------------------------------------------------- lifting
def cameras_in_ego_frames(cam2ego: Tensor, ego2global: Tensor) -> Tensor:
    """<float64: A(ego i), A(agent j), V, 4, 4> agent j's camera → ego i's body frame.

    ``inv(P_i) · P_j · cam2ego_j`` for ``cam2ego`` <A, V, 4, 4> and body poses ``ego2global``
    <A, 4, 4>; on the diagonal the relative pose is the exact identity, so an ego's own cameras
    keep their ``cam2ego`` bit for bit.
    """
    poses = ego2global.to(torch.float64)
    relative = invert_rigid(poses)[:, None] @ poses[None]  # [A, A, 4, 4]: j's body → i's
    eye = torch.eye(len(poses), dtype=torch.bool, device=poses.device)
    identity = torch.eye(4, dtype=torch.float64, device=poses.device)
    relative = torch.where(eye[:, :, None, None], identity, relative)
    return relative[:, :, None] @ cam2ego.to(torch.float64)[None]  # [A, A, V, 4, 4]


def ego_first_order(agents: int, ego: int) -> list[int]:
    """The agents as ego ``ego`` sees them: itself first, then the others in ascending order."""
    return [ego, *(j for j in range(agents) if j != ego)]


def lift_all_cameras(
    lifting: nn.Module,
    features: Tensor,
    intrinsics: Tensor,
    cam2ego: Tensor,
    ego2global: Tensor,
    image_hw: tuple[int, int],
) -> tuple[Tensor, Tensor]:
    """Every agent's camera features lifted into every ego's BEV grid.

    ``features`` <A, V, C, h, w> (image-backbone output), ``intrinsics`` <A, V, 3, 3>,
    ``cam2ego`` <A, V, 4, 4>, ``ego2global`` <A, 4, 4> → BEV <A, C, S, S> (per ego, the mean
    over every camera of the swarm that sees the cell) and coverage <A, 1, S, S> in the
    encoder's unit (cameras seeing the cell per V: up to A). ``lifting`` is the encoder's
    :class:`~model.encoding.encoder.GroundPlaneLifting` or :class:`~model.encoding.encoder.DepthLifting`. Egos
    are lifted one at a time, so memory holds one ego's A·V camera maps at once.
    """
    agents, views = features.shape[:2]
    cameras = cameras_in_ego_frames(cam2ego, ego2global)  # [A, A, V, 4, 4]
    bevs, coverages = [], []
    for ego in range(agents):
        order = ego_first_order(agents, ego)
        bev, coverage = lifting(
            features[order].flatten(0, 1)[None],  # [1, A·V, C, h, w]
            intrinsics[order].flatten(0, 1)[None],
            cameras[ego, order].flatten(0, 1)[None],
            ego2global[ego : ego + 1],
            image_hw,
        )
        bevs.append(bev)
        coverages.append(coverage * agents)  # the lifting divides by A·V cameras
    return torch.cat(bevs), torch.cat(coverages)


# --------------------------------------------------------------------------- detector
@dataclass
class EarlyFusionOutput(CollabOutput):
    """What early fusion returns: ``single`` (= ``final``) the detections from the fused F⁽⁰⁾,
    no round, and the images each directed edge carried (``comm``)."""

    images: list[ImageMessage] = field(default_factory=list)

    @property
    def comm(self) -> list[ImageMessage]:  # type: ignore[override]
        return list(self.images)


class EarlyFusion(CollaborativeDetector):
    """The early-fusion ceiling: the shared encoder over the whole swarm's cameras into each
    ego's grid, then the shared head. ``plan`` is ignored: the images are always sent whole."""

    def encode(self, inputs: AgentInputs) -> Tensor:
        """F⁽⁰⁾ [A, D, S, S]: every agent's cameras in every ego's grid (:func:`lift_all_cameras`)."""
        encoder = self.encoder
        agents, views = inputs.images.shape[:2]
        image_hw = (int(inputs.images.shape[-2]), int(inputs.images.shape[-1]))
        normalised = (inputs.images.flatten(0, 1) - encoder.mean) / encoder.std  # [A·V, 3, H, W]
        features = encoder.image_backbone(normalised).unflatten(0, (agents, views))
        bev, coverage = lift_all_cameras(
            encoder.lifting,
            features,
            inputs.intrinsics,
            inputs.cam2ego,
            inputs.ego2global,
            image_hw,
        )
        return encoder.bev_backbone(torch.cat([bev, coverage], 1))  # [A, D, S, S]

    def collaborate(
        self,
        features: Tensor,
        ego2global: Tensor,
        plan: CommPlan,
        receivers: Tensor | None = None,
    ) -> CollabOutput:
        """Detections of the fused F⁽⁰⁾ [A, D, S, S]; every agent's images counted as sent to
        every other agent (``ego2global`` and ``plan`` are not needed after the encoder)."""
        messages = image_messages(
            int(features.shape[0]), len(schema.DIRECTIONS), self.cfg.encoder.image_size
        )
        return EarlyFusionOutput(self.head, features, receivers=receivers, images=messages)
