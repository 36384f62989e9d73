"""Camera → BEV encoder: a compact image backbone, camera-to-BEV lifting, a BEV backbone.

Each agent's V cameras share one image backbone (trained from scratch). Their features reach the
agent's own UAV-aligned BEV grid through ``grid_sample`` grids built from K, cam2ego and the body
pose (altitude, roll and pitch included: the BEV frame is gravity-aligned, the body is not). Two
liftings, in :data:`LIFTINGS`:

- ``"ground"`` (default, DVDET's ground-plane warp): each BEV cell samples every camera at the
  image position of its centre on the ground z = 0.
- ``"depth"`` (CaDDN-style, the paper appendix's encoder): a 1×1 head predicts a categorical
  depth distribution per feature pixel; the cell's points at a few heights above the ground
  sample features and distribution, the features are weighted by the probability of the point's
  depth, and the heights collapse by concatenation and a 1×1 conv.

The V cameras merge by the mean over the cameras that see a cell (0 where none), with the
fraction of cameras seeing it as one extra channel; a BEV backbone then gives F_i.

Pixel convention (exact): pixel (0, 0) spans ``[0, 1)²``, so its centre is at (0.5, 0.5), the
convention of the dataset's K (principal point W/2, H/2 at the image centre). With
``align_corners=False``, ``grid_sample`` reads a continuous pixel position (u, v) of the *input
image* at ``(2u/W − 1, 2v/H − 1)`` in any feature map that covers the image exactly (H and W
divisible by the backbone's stride), whatever its stride.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from coperception_uavs.core.geometry import Grid
from model.config import EncoderConfig
from model.encoding.warp import bev_to_global, invert_rigid

#: ImageNet RGB statistics; images arrive in [0, 1].
IMAGE_MEAN = (0.485, 0.456, 0.406)
IMAGE_STD = (0.229, 0.224, 0.225)
#: Normalised sampling position of cells no camera point reaches: far outside [-1, 1], so
#: bilinear ``grid_sample`` with zero padding returns exactly 0 there.
OUTSIDE = -4.0
#: Points closer to the camera plane than this (metres, along the optical axis) are invalid.
MIN_DEPTH_M = 1e-2


# --------------------------------------------------------------------------- blocks
def conv_bn_relu(c_in: int, c_out: int, kernel: int = 3, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, kernel, stride, kernel // 2, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class ResidualBlock(nn.Module):
    """Two 3×3 convs with BatchNorm and a (projected when shapes differ) shortcut."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1):
        super().__init__()
        self.body = nn.Sequential(
            conv_bn_relu(c_in, c_out, 3, stride),
            nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False),
            nn.BatchNorm2d(c_out),
        )
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or c_in != c_out:
            self.shortcut = nn.Sequential(
                nn.Conv2d(c_in, c_out, 1, stride, bias=False), nn.BatchNorm2d(c_out)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.body(x) + self.shortcut(x))


# --------------------------------------------------------------------------- image backbone
class ImageBackbone(nn.Module):
    """Compact CNN: a stride-2 stem, one residual stage per width (stage k at stride 2^(k+1)),
    and an FPN-lite top-down path that adds every deeper stage onto the stride-4 stage.

    ``forward``: images <B, 3, H, W> (normalised) → features <B, out_channels, H/4, W/4>.
    """

    stride = 4

    def __init__(self, widths: tuple[int, ...] = (16, 32, 64), out_channels: int = 64):
        super().__init__()
        if len(widths) < 2:
            raise ValueError(f"ImageBackbone needs >= 2 stage widths, got {widths}")
        self.stem = conv_bn_relu(3, widths[0], 3, 2)
        strides = (1,) + (2,) * (len(widths) - 1)
        c_ins = (widths[0],) + tuple(widths[:-1])
        self.stages = nn.ModuleList(
            ResidualBlock(c_in, c_out, s)
            for c_in, c_out, s in zip(c_ins, widths, strides, strict=True)
        )
        self.laterals = nn.ModuleList(nn.Conv2d(w, out_channels, 1) for w in widths[1:])
        self.smooth = conv_bn_relu(out_channels, out_channels)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        x = self.stem(images)  # [B, w0, H/2, W/2]
        pyramid = []
        for stage in self.stages:
            x = stage(x)
            pyramid.append(x)
        top = self.laterals[-1](pyramid[-1])
        for lateral, level in zip(self.laterals[-2::-1], pyramid[-2:0:-1], strict=True):
            top = lateral(level) + F.interpolate(top, size=level.shape[-2:], mode="nearest")
        return self.smooth(top)  # [B, C, H/4, W/4]


# --------------------------------------------------------------------------- geometry
class CameraPoints(NamedTuple):
    """Where BEV cell points fall in N cameras: ``grid`` <float32: N, S, S, 2> normalised image
    positions for ``grid_sample`` (:data:`OUTSIDE` where invalid), ``valid`` <bool: N, S, S>
    (in front of the camera and inside the image), ``depth`` <float32: N, S, S> (metres along
    the optical axis)."""

    grid: torch.Tensor
    valid: torch.Tensor
    depth: torch.Tensor


@torch.no_grad()
def project_cells(
    intrinsics: torch.Tensor,
    cam2ego: torch.Tensor,
    ego2global: torch.Tensor,
    grid: Grid,
    image_hw: tuple[int, int],
    height_m: float = 0.0,
) -> CameraPoints:
    """Project the points ``height_m`` above each BEV cell centre into N cameras.

    ``intrinsics`` <N, 3, 3> (for images of ``image_hw`` = (H, W)), ``cam2ego`` <N, 4, 4>
    (OpenCV camera → body), ``ego2global`` <N, 4, 4> (body → global) of each camera's UAV. The
    chain BEV → global → body (undoes the body's roll, pitch and altitude) → camera → pixel runs
    in float64.
    """
    height, width = image_hw
    centres = torch.from_numpy(grid.cell_centres()).to(intrinsics.device)  # [H, W, 2] f64
    points = torch.cat(
        [centres, torch.full_like(centres[..., :1], height_m), torch.ones_like(centres[..., :1])],
        -1,
    ).reshape(-1, 4)  # [P, 4]
    pose = ego2global.to(torch.float64)
    bev_to_cam = invert_rigid(cam2ego.to(torch.float64)) @ invert_rigid(pose) @ bev_to_global(pose)
    cam = points @ bev_to_cam[:, :3].transpose(-1, -2)  # [N, P, 3]
    pixels = cam @ intrinsics.to(torch.float64).transpose(-1, -2)  # [N, P, 3]
    depth = cam[..., 2]
    front = depth > MIN_DEPTH_M
    u = pixels[..., 0] / torch.where(front, depth, 1.0)
    v = pixels[..., 1] / torch.where(front, depth, 1.0)
    valid = front & (u >= 0) & (u < width) & (v >= 0) & (v < height)
    normalised = torch.stack([2 * u / width - 1, 2 * v / height - 1], -1)  # [N, P, 2]
    normalised = torch.where(valid[..., None], normalised, OUTSIDE)
    shape = (len(intrinsics), *grid.shape)
    return CameraPoints(
        normalised.to(torch.float32).reshape(*shape, 2),
        valid.reshape(shape),
        depth.to(torch.float32).reshape(shape),
    )


def ground_plane_grid(
    intrinsics: torch.Tensor,
    cam2ego: torch.Tensor,
    ego2global: torch.Tensor,
    grid: Grid,
    image_hw: tuple[int, int],
) -> tuple[torch.Tensor, torch.Tensor]:
    """``grid_sample`` grid <float32: N, S, S, 2> and validity <bool: N, S, S> of the ground
    (z = 0) under each BEV cell centre in N cameras (see :func:`project_cells`)."""
    points = project_cells(intrinsics, cam2ego, ego2global, grid, image_hw)
    return points.grid, points.valid


def sample(features: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
    """Bilinear ``grid_sample`` (zeros outside, ``align_corners=False``) of <B, C, h, w> at
    <B, S, S, 2>, in at least float32 so that low-precision features keep exact positions."""
    dtype = torch.promote_types(features.dtype, torch.float32)
    return F.grid_sample(features.to(dtype), grid.to(dtype), align_corners=False)


def _per_camera(ego2global: torch.Tensor, views: int) -> torch.Tensor:
    """<N·V, 4, 4> each camera's body pose from the agents' <N, 4, 4>."""
    return ego2global[:, None].expand(-1, views, -1, -1).reshape(-1, 4, 4)


# --------------------------------------------------------------------------- liftings
class GroundPlaneLifting(nn.Module):
    """Every BEV cell samples the cameras at its ground point; mean over the seeing cameras.

    ``forward``: features <N, V, C, h, w>, intrinsics <N, V, 3, 3>, cam2ego <N, V, 4, 4>,
    ego2global <N, 4, 4>, image (H, W) → BEV <N, C, S, S> and coverage <N, 1, S, S> (fraction
    of the V cameras that see the cell).
    """

    def __init__(self, grid: Grid):
        super().__init__()
        self.grid = grid

    def forward(
        self,
        features: torch.Tensor,
        intrinsics: torch.Tensor,
        cam2ego: torch.Tensor,
        ego2global: torch.Tensor,
        image_hw: tuple[int, int],
    ) -> tuple[torch.Tensor, torch.Tensor]:
        n, views = features.shape[:2]
        points = project_cells(
            intrinsics.reshape(-1, 3, 3),
            cam2ego.reshape(-1, 4, 4),
            _per_camera(ego2global, views),
            self.grid,
            image_hw,
        )
        grids = points.grid.unflatten(0, (n, views))  # [N, V, S, S, 2]
        # [N, C, S, S]; invalid cells sample exactly 0
        total = sum(sample(features[:, v], grids[:, v]) for v in range(views))
        count = points.valid.unflatten(0, (n, views)).sum(1, keepdim=True)  # [N, 1, S, S]
        return total / count.clamp(min=1), count / views


def depth_bin_centres(bins: int, depth_range_m: tuple[float, float]) -> torch.Tensor:
    """<float64: D> linear-increasing (CaDDN's LID) bin centres from near to far, inclusive:
    ``d_k = near + (far − near)·k(k+1) / ((D−1)·D)``, so the bins widen linearly with depth."""
    near, far = depth_range_m
    k = torch.arange(bins, dtype=torch.float64)
    return near + (far - near) * k * (k + 1) / ((bins - 1) * bins)


def depth_bin_weights(depth: torch.Tensor, centres: torch.Tensor) -> torch.Tensor:
    """<D, ...> linear interpolation weights of ``depth`` <...> between bin ``centres`` <D>.

    A depth between centres k and k+1 gives (1 − t) to k and t to k+1, t linear in depth;
    depths outside [first, last] centre get all zeros.
    """
    d = depth.to(torch.float64)
    upper = torch.searchsorted(centres, d.reshape(-1).contiguous(), right=True).reshape(d.shape)
    lower = (upper - 1).clamp(0, len(centres) - 2)
    low, high = centres[lower], centres[lower + 1]
    index = lower + (d - low) / (high - low)  # continuous bin index
    inside = (d >= centres[0]) & (d <= centres[-1])
    index = torch.where(inside, index, -2.0)
    k = torch.arange(len(centres), dtype=torch.float64, device=d.device)
    return (1 - (k.reshape(-1, *([1] * d.dim())) - index).abs()).clamp(min=0)


class DepthLifting(nn.Module):
    """CaDDN-style lifting: categorical depth per feature pixel, a few height bins per cell.

    For each height h and camera, the point h above the cell centre samples the features and
    the depth distribution (bilinear); the features are weighted by the distribution's
    probability at the point's depth (:func:`depth_bin_weights`), averaged over the seeing
    cameras, and the heights are concatenated and collapsed by a 1×1 conv. Sampling the
    features and the distribution separately (rather than their outer-product frustum) keeps
    memory at one BEV map per camera and height. Same ``forward`` as :class:`GroundPlaneLifting`.
    """

    def __init__(
        self,
        grid: Grid,
        channels: int,
        depth_bins: int = EncoderConfig.depth_bins,
        depth_range_m: tuple[float, float] = EncoderConfig.depth_range_m,
        height_bins_m: tuple[float, ...] = EncoderConfig.height_bins_m,
    ):
        super().__init__()
        if depth_bins < 2 or not 0 < depth_range_m[0] < depth_range_m[1] or not height_bins_m:
            raise ValueError(
                f"DepthLifting needs >= 2 bins, 0 < near < far and heights; got {depth_bins}, "
                f"{depth_range_m}, {height_bins_m}"
            )
        self.grid = grid
        self.heights = tuple(float(h) for h in height_bins_m)
        self.register_buffer(
            "centres", depth_bin_centres(depth_bins, depth_range_m), persistent=False
        )
        self.depth_head = nn.Conv2d(channels, depth_bins, 1)
        self.collapse = conv_bn_relu(channels * len(self.heights), channels, kernel=1)

    def forward(
        self,
        features: torch.Tensor,
        intrinsics: torch.Tensor,
        cam2ego: torch.Tensor,
        ego2global: torch.Tensor,
        image_hw: tuple[int, int],
    ) -> tuple[torch.Tensor, torch.Tensor]:
        n, views = features.shape[:2]
        probs = self.depth_head(features.flatten(0, 1)).softmax(1).unflatten(0, (n, views))
        layers, coverages = [], []
        for height in self.heights:
            points = project_cells(
                intrinsics.reshape(-1, 3, 3),
                cam2ego.reshape(-1, 4, 4),
                _per_camera(ego2global, views),
                self.grid,
                image_hw,
                height,
            )
            layer, seen = self._lift_height(features, probs, points, views)
            layers.append(layer)
            coverages.append(seen)
        coverage = torch.stack(coverages).mean(0)
        return self.collapse(torch.cat(layers, 1)), coverage

    def _lift_height(
        self,
        features: torch.Tensor,
        probs: torch.Tensor,
        points: CameraPoints,
        views: int,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Depth-weighted camera mean <N, C, S, S> and coverage <N, 1, S, S> at one height."""
        n = features.shape[0]
        grids = points.grid.unflatten(0, (n, views))  # [N, V, S, S, 2]
        with torch.no_grad():
            hats = depth_bin_weights(points.depth, self.centres)  # [D, N·V, S, S]
            hats = hats.transpose(0, 1).unflatten(0, (n, views)).float()
            valid = points.valid.unflatten(0, (n, views)) & (hats.sum(2) > 0)  # [N, V, S, S]
        total = 0
        for v in range(views):
            weight = (sample(probs[:, v], grids[:, v]) * hats[:, v]).sum(1, keepdim=True)
            total = total + sample(features[:, v], grids[:, v]) * weight  # [N, C, S, S]
        count = valid.sum(1, keepdim=True)  # [N, 1, S, S]
        return total / count.clamp(min=1), count / views


LiftingBuilder = Callable[..., nn.Module]


def _ground(grid: Grid, channels: int, **_depth_options: object) -> nn.Module:
    """The ground plane needs no channels or depth options (uniform builder signature)."""
    return GroundPlaneLifting(grid)


def _depth(
    grid: Grid,
    channels: int,
    depth_bins: int,
    depth_range_m: tuple[float, float],
    height_bins_m: tuple[float, ...],
) -> nn.Module:
    return DepthLifting(grid, channels, depth_bins, depth_range_m, height_bins_m)


#: Camera → BEV liftings by name; each builder takes (grid, channels, depth_bins=,
#: depth_range_m=, height_bins_m=).
LIFTINGS: dict[str, LiftingBuilder] = {"ground": _ground, "depth": _depth}


# --------------------------------------------------------------------------- BEV backbone
class BevBackbone(nn.Module):
    """Light down-up U-Net on the BEV grid: a 1×1 input projection at full resolution,
    ``blocks`` residual blocks at half resolution (larger context, a quarter of the cost),
    upsampled and added back onto the full-resolution projection, and a 3×3 conv. With
    ``blocks = 0`` only the projection remains.

    ``forward``: <N, c_in, S, S> → <N, channels, S, S>.
    """

    def __init__(self, c_in: int, channels: int, blocks: int = 2):
        super().__init__()
        self.project = conv_bn_relu(c_in, channels, kernel=1)
        self.down: nn.Module | None = None
        if blocks > 0:
            self.down = nn.Sequential(
                ResidualBlock(channels, channels, stride=2),
                *(ResidualBlock(channels, channels) for _ in range(blocks - 1)),
            )
            self.fuse = conv_bn_relu(channels, channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        full = self.project(x)  # [N, C, S, S]
        if self.down is None:
            return full
        half = self.down(full)  # [N, C, S/2, S/2]
        up = F.interpolate(half, size=full.shape[-2:], mode="bilinear", align_corners=False)
        return self.fuse(full + up)


# --------------------------------------------------------------------------- encoder
class CameraBevEncoder(nn.Module):
    """Images of each agent's cameras → that agent's BEV features F_i in its own grid.

    ``forward``: images <float: N, V, 3, H, W> in [0, 1], intrinsics <N, V, 3, 3> (for H × W),
    cam2ego <N, V, 4, 4>, ego2global <N, 4, 4> → <N, bev_channels, S, S> (S × S stands for ``grid.shape``).
    H and W should be multiples of 8 for exact pixel alignment (see the module docstring).
    """

    def __init__(
        self,
        grid: Grid,
        *,
        image_channels: tuple[int, ...] = EncoderConfig.image_channels,
        bev_channels: int = EncoderConfig.bev_channels,
        bev_blocks: int = EncoderConfig.bev_blocks,
        lifting: str = EncoderConfig.lifting,
        depth_bins: int = EncoderConfig.depth_bins,
        depth_range_m: tuple[float, float] = EncoderConfig.depth_range_m,
        height_bins_m: tuple[float, ...] = EncoderConfig.height_bins_m,
    ):
        super().__init__()
        if lifting not in LIFTINGS:
            raise ValueError(f"unknown lifting {lifting!r}; allowed: {', '.join(LIFTINGS)}")
        self.grid = grid
        self.register_buffer("mean", torch.tensor(IMAGE_MEAN).reshape(3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGE_STD).reshape(3, 1, 1), persistent=False)
        self.image_backbone = ImageBackbone(image_channels, bev_channels)
        self.lifting = LIFTINGS[lifting](
            grid,
            bev_channels,
            depth_bins=depth_bins,
            depth_range_m=depth_range_m,
            height_bins_m=height_bins_m,
        )
        self.bev_backbone = BevBackbone(bev_channels + 1, bev_channels, bev_blocks)

    def forward(
        self,
        images: torch.Tensor,
        intrinsics: torch.Tensor,
        cam2ego: torch.Tensor,
        ego2global: torch.Tensor,
    ) -> torch.Tensor:
        n, views = images.shape[:2]
        image_hw = (int(images.shape[-2]), int(images.shape[-1]))
        normalised = (images.flatten(0, 1) - self.mean) / self.std  # [N·V, 3, H, W]
        features = self.image_backbone(normalised).unflatten(0, (n, views))  # [N, V, C, h, w]
        bev, coverage = self.lifting(features, intrinsics, cam2ego, ego2global, image_hw)
        return self.bev_backbone(torch.cat([bev, coverage], 1))  # [N, C, S, S]
