"""Poses in torch: BEV frames, relative transforms between agents, and warping BEV maps.

Every agent detects in its own UAV-aligned BEV frame (:func:`coperception_uavs.core.geometry.
bev_to_global`: the body's heading only, origin on the ground z = 0 below the UAV). A neighbour's
map reaches the ego through the relative pose of the two frames, computed from the poses the
model is given (the *noisy* ``ego2global``), so localisation noise acts as a pose error, as in the
paper. Pose arithmetic runs in float64; results come back in the input's dtype.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch.autograd.profiler import record_function

from coperception_uavs.core.geometry import Grid

#: The ``torch.profiler`` range of every warp between agents (``benchmarks/profile_step.py``).
WARP_LABEL = "warp"


# --------------------------------------------------------------------------- frames
def bev_to_global(ego2global: torch.Tensor) -> torch.Tensor:
    """BEV frame → global <float64: ..., 4, 4> of body poses <..., 4, 4>.

    The torch twin of :func:`coperception_uavs.core.geometry.bev_to_global`: yaw of the body x axis
    about +z, translation (x, y, 0).
    """
    pose = ego2global.to(torch.float64)
    yaw = torch.atan2(pose[..., 1, 0], pose[..., 0, 0])
    cos, sin = torch.cos(yaw), torch.sin(yaw)
    out = torch.zeros_like(pose)
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1] = cos, -sin, sin, cos
    out[..., 2, 2] = out[..., 3, 3] = 1.0
    out[..., :2, 3] = pose[..., :2, 3]
    return out


def invert_rigid(transform: torch.Tensor) -> torch.Tensor:
    """Inverse of rigid homogeneous transforms <..., n+1, n+1> (n = 2 or 3), no general inverse."""
    n = transform.shape[-1] - 1
    rot_t = transform[..., :n, :n].transpose(-1, -2)
    out = torch.zeros_like(transform)
    out[..., :n, :n] = rot_t
    out[..., :n, n] = -(rot_t @ transform[..., :n, n : n + 1])[..., 0]
    out[..., n, n] = 1.0
    return out


def planar(transform: torch.Tensor) -> torch.Tensor:
    """The planar part <..., 3, 3> (x, y rotation and translation) of <..., 4, 4> BEV transforms."""
    rows = transform[..., [0, 1, 3], :]
    return rows[..., [0, 1, 3]]


def bev_relative_transforms(ego2global: torch.Tensor) -> torch.Tensor:
    """<float64: A, A, 3, 3> ``T[i, j]``: points of agent j's BEV frame → agent i's BEV frame.

    Planar rigid 2D homogeneous transforms ``inv(B_i) @ B_j`` with ``B = bev_to_global(pose)``,
    from body poses ``ego2global`` <A, 4, 4>.
    """
    frames = planar(bev_to_global(ego2global))  # [A, 3, 3]
    return invert_rigid(frames)[:, None] @ frames[None, :]  # [A, A, 3, 3]


# --------------------------------------------------------------------------- grids
def normalised_to_bev(grid: Grid) -> torch.Tensor:
    """<float64: 3, 3> homogeneous affine from ``grid_sample`` coordinates (x_n, y_n) to BEV (x, y).

    With ``align_corners=False`` the normalised x axis runs along the *columns*: x_n = -1 is the
    left edge of column 0 and +1 the right edge of the last column (cell centres at
    ``2(c + 0.5)/W - 1``); y_n likewise along the rows (``2(r + 0.5)/H - 1``), each axis
    normalised by its own cell count. The map to metres is affine, so three probes through
    :meth:`Grid.to_xy` define it for every layout.
    """
    probes = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], dtype=torch.float64)  # (xn, yn)
    shape = torch.tensor(grid.shape, dtype=torch.float64)  # (H, W)
    cells = (probes.flip(-1) + 1.0) * shape / 2  # (row, col)
    xy = torch.from_numpy(grid.to_xy(cells.numpy()))  # [3, 2]
    out = torch.eye(3, dtype=torch.float64)
    out[:2, 0] = xy[1] - xy[0]
    out[:2, 1] = xy[2] - xy[0]
    out[:2, 2] = xy[0]
    return out


def warp_to_ego(
    features: torch.Tensor,
    transforms: torch.Tensor,
    grid: Grid,
    active: torch.Tensor | None = None,
) -> torch.Tensor:
    """Every agent's map resampled into every agent's grid: <A, A, D, H, W> from <A, D, H, W>.

    ``out[i, j]`` is agent j's map seen in agent i's grid (bilinear, zeros outside j's grid,
    ``align_corners=False``), for ``transforms`` <A, A, 3, 3> from :func:`bev_relative_transforms`.
    The diagonal ``out[i, i]`` is ``features[i]`` itself, not resampled. Works for any channel
    count D (features, masks, confidence maps). ``active`` as in :func:`warp_pairs`.
    """
    count = features.shape[0]
    return warp_pairs(features[None].expand(count, *features.shape), transforms, grid, active)


@record_function(WARP_LABEL)
def warp_pairs(
    maps: torch.Tensor,
    transforms: torch.Tensor,
    grid: Grid,
    active: torch.Tensor | None = None,
) -> torch.Tensor:
    """Per-pair maps into the first agent's grid: <A, A, D, H, W> from <A, A, D, H, W>.

    ``maps[i, j]`` is a map in agent j's grid (say, what j sent to i); ``out[i, j]`` is that map
    resampled into agent i's grid, as in :func:`warp_to_ego`. The diagonal is copied, not
    resampled. ``active`` <bool: A, A>, if given, names the off-diagonal pairs worth resampling
    (say, those that sent something); the others come out as zeros without being resampled.
    """
    count, channels, (height, width) = maps.shape[0], maps.shape[2], maps.shape[-2:]
    device = maps.device
    flat = maps.flatten(0, 1)  # [A·A, D, H, W], pair (i, j) at i·A + j
    if count == 1:
        return maps.clone()
    out = flat  # every entry but the resampled pairs is copied from here
    off_diagonal = ~torch.eye(count, dtype=torch.bool, device=device)
    if active is not None:  # the skipped pairs are zeros; the diagonal stays as it is
        diagonal = torch.arange(count, device=device) * (count + 1)
        out = flat.new_zeros(flat.shape).index_copy(0, diagonal, flat.index_select(0, diagonal))
        off_diagonal &= active.to(device)
    ego, other = torch.nonzero(off_diagonal, as_tuple=True)  # [P], P <= A(A - 1)
    pairs = ego * count + other  # [P]
    if len(pairs) == 0:
        return out.unflatten(0, (count, count))
    to_bev = normalised_to_bev(grid).to(device)
    # Output cell of i (normalised) -> i's BEV -> j's BEV -> j's normalised coordinates.
    j_from_i = invert_rigid(transforms.to(device, torch.float64)[ego, other])  # [P, 3, 3]
    theta = torch.linalg.inv(to_bev) @ j_from_i @ to_bev  # [P, 3, 3]
    # Positions in at least float32, so low-precision maps keep exact cell positions.
    dtype = torch.promote_types(maps.dtype, torch.float32)
    sample = F.affine_grid(
        theta[:, :2].to(dtype), [len(ego), channels, height, width], align_corners=False
    )  # [P, H, W, 2]
    warped = F.grid_sample(
        flat.index_select(0, pairs).to(dtype),
        sample,
        mode="bilinear",
        padding_mode="zeros",
        align_corners=False,
    ).to(maps.dtype)  # [P, D, H, W]
    # Index ops on the flat pair axis (not 2-D advanced indexing): their backward is a cheap
    # index_select / index_add rather than an accumulating scatter over the whole tensor.
    return out.index_copy(0, pairs, warped).unflatten(0, (count, count))


#: The least bilinear coverage at which a transported cell counts as arrived
#: (:func:`transport_pairs`): every source cell covers some output cell by at least
#: (1 − √2/2)² ≈ 0.086 at any pose, since a unit lattice has a point within √2/2 of any point.
MIN_COVERAGE = 0.05


def transport_pairs(
    maps: torch.Tensor,
    selected: torch.Tensor,
    transforms: torch.Tensor,
    grid: Grid,
    active: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Sparse per-pair maps into the first agent's grid with their values intact: the
    mask-normalised bilinear warp of ``maps`` <A, A, D, H, W> whose cells ``selected``
    <A, A, 1, H, W> (1 where a cell was sent, else 0) carry values.

    Returns (values <A, A, D, H, W>, arrived <A, A, 1, H, W> bool). At every output cell,
    values = warp(maps · selected) / warp(selected), the bilinear average over the selected
    source cells only, so a lone selected cell arrives with its own value at the output cells
    it covers by at least :data:`MIN_COVERAGE` (1 to 4 of them; ``arrived``); plain bilinear
    warping mixes it with the unsent zeros around it and, at a non-integer pose, often leaves
    no output cell above half coverage. A whole map (every cell selected) comes out as the
    bilinear warp, bar the normalised rim of the sender's square. The diagonal is copied.
    ``active`` as in :func:`warp_pairs`.
    """
    if active is not None and not bool(active.any()):
        # Nothing to resample (no collaboration, or nothing sent): the same arithmetic on the
        # diagonal alone, the other pairs zero, without the dense per-pair copies.
        own = torch.arange(maps.shape[0], device=maps.device)
        sent = selected[own, own]
        arrived = torch.zeros(selected.shape, dtype=torch.bool, device=selected.device)
        arrived[own, own] = sent >= MIN_COVERAGE
        values = maps.new_zeros(maps.shape)
        values[own, own] = (
            maps[own, own] * sent / sent.clamp(min=MIN_COVERAGE) * arrived[own, own].to(maps.dtype)
        )
        return values, arrived
    channels = maps.shape[2]
    warped = warp_pairs(torch.cat([maps * selected, selected], dim=2), transforms, grid, active)
    coverage = warped[:, :, channels:]
    arrived = coverage >= MIN_COVERAGE
    values = warped[:, :, :channels] / coverage.clamp(min=MIN_COVERAGE)
    return values * arrived.to(values.dtype), arrived


# --------------------------------------------------------------------------- distances
def sensor_distances(ego2global: torch.Tensor, grid: Grid) -> torch.Tensor:
    """<A, A, H, W> ``d[i, j, r, c]``: metres from agent j's UAV to the ground under cell (r, c)
    of agent i's grid (the sensor-to-cell distance of the sensor positional encoding).

    The ground point is the cell centre on z = 0 of i's BEV frame; the UAV position is the
    translation of ``ego2global[j]`` (altitude included). Returned in ``ego2global``'s dtype.
    """
    centres = torch.from_numpy(grid.cell_centres()).to(ego2global.device)  # [H, W, 2] float64
    frames = planar(bev_to_global(ego2global))  # [A, 3, 3]
    ground = centres @ frames[:, None, :2, :2].transpose(-1, -2) + frames[:, None, None, :2, 2]
    position = ego2global.to(torch.float64)[:, :3, 3]  # [A, 3]
    horizontal = ground[:, None] - position[None, :, None, None, :2]  # [A, A, H, W, 2]
    squared = horizontal.square().sum(-1) + position[None, :, 2, None, None].square()
    return squared.sqrt().to(ego2global.dtype).reshape(len(ego2global), -1, *grid.shape)
