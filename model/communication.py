"""Where2comm's spatial confidence-aware communication (paper Sec. 4.2–4.3, Algorithm 1).

Confidence and request maps, the selection matrices M_i→j, the communication graph A, sparse
messages and their byte counts. Every map here lies in the *sender's* own BEV grid; warping
between agents is :mod:`model.warp`'s job. Agent-pair tensors are indexed ``[sender i, receiver
j]`` throughout, so ``masks[i, j]`` is M_i→j and ``graph[i, j]`` is the edge i → j.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

#: Bytes of one float32 number: the paper's "× 32 / 8".
FLOAT32_BYTES = 4
#: Bytes of one int32 cell index (flat row-major index into the S × S grid).
INDEX_BYTES = 4
#: Share of the budget for the first (broadcast) and second (request-driven) rounds.
FIRST_ROUND_SHARE = 0.2
SECOND_ROUND_SHARE = 0.6
#: Ratio of the geometric tail of shares after the second round (each round half the last).
TAIL_RATIO = 0.5


def confidence_map(heatmap_logits: Tensor) -> Tensor:
    """Spatial confidence C (Eq. 1): sigmoid of the decoder's class logits, max over classes.

    ``heatmap_logits`` [N, C, S, S] → [N, 1, S, S] in [0, 1]. The sigmoid is monotonic, so the
    max is taken on the logits first (same value, one sigmoid per cell).
    """
    return torch.sigmoid(heatmap_logits.amax(dim=1, keepdim=True))


def request_map(confidence: Tensor) -> Tensor:
    """Request map R = 1 − C (Sec. 4.3): where the agent lacks information. Any shape."""
    return 1.0 - confidence


class GaussianSmoothing(nn.Module):
    """Fixed Gaussian filter applied to [N, 1, S, S] score maps before selection (Sec. 4.3).

    The kernel is normalised to sum 1 and is not learned; it is a non-persistent buffer, so it is
    absent from the state dict. Borders are padded by replication, so that edge cells are not
    penalised by zeros from outside the grid. ``enabled=False`` makes the module the identity.
    """

    def __init__(self, kernel_size: int = 5, sigma: float = 1.0, enabled: bool = True):
        super().__init__()
        if kernel_size < 1 or kernel_size % 2 == 0:
            raise ValueError(f"kernel_size must be a positive odd integer, got {kernel_size}")
        if sigma <= 0:
            raise ValueError(f"sigma must be > 0, got {sigma}")
        self.kernel_size = kernel_size
        self.sigma = sigma
        self.enabled = enabled
        offsets = torch.arange(kernel_size, dtype=torch.float64) - kernel_size // 2
        profile = torch.exp(-(offsets**2) / (2 * sigma**2))
        kernel = profile[:, None] * profile[None, :]
        kernel = (kernel / kernel.sum()).to(torch.float32)
        self.register_buffer("kernel", kernel[None, None], persistent=False)  # [1, 1, k, k]

    def forward(self, score: Tensor) -> Tensor:
        """[N, 1, S, S] → [N, 1, S, S]."""
        if not self.enabled or self.kernel_size == 1:
            return score
        pad = self.kernel_size // 2
        padded = F.pad(score, (pad, pad, pad, pad), mode="replicate")
        return F.conv2d(padded, self.kernel.to(score.dtype))

    def extra_repr(self) -> str:
        return f"kernel_size={self.kernel_size}, sigma={self.sigma}, enabled={self.enabled}"


def _cells_per_map(num_cells: int | Tensor, maps: int, total: int, device: torch.device) -> Tensor:
    """``num_cells`` (one int, or one per map) as int64 [maps], checked to lie in [0, total]."""
    cells = torch.as_tensor(num_cells, dtype=torch.int64, device=device)
    if cells.dim() == 0:
        cells = cells.expand(maps)
    if cells.shape != (maps,):
        raise ValueError(f"num_cells must be an int or a tensor of shape [{maps}]")
    if bool(((cells < 0) | (cells > total)).any()):
        raise ValueError(f"num_cells must lie in [0, {total}], got {cells.tolist()}")
    return cells


def select_cells(score: Tensor, num_cells: int | Tensor) -> Tensor:
    """Top-k selection Φ_select: exactly ``num_cells`` ones per map at its largest scores.

    ``score`` [N, 1, S, S]; ``num_cells`` an int or int [N]. Returns a float {0, 1} mask
    [N, 1, S, S]. Ties are broken by the lower row-major flat index first (a stable descending
    sort), so the result is deterministic.
    """
    n = score.shape[0]
    flat = score.detach().reshape(n, -1)  # [N, S*S]
    total = flat.shape[1]
    cells = _cells_per_map(num_cells, n, total, score.device)
    order = torch.sort(flat, dim=1, descending=True, stable=True).indices  # [N, S*S]
    keep = torch.arange(total, device=score.device)[None, :] < cells[:, None]  # [N, S*S]
    mask = torch.zeros_like(flat).scatter_(1, order, keep.to(flat.dtype))
    return mask.reshape(score.shape)


def select_threshold(score: Tensor, threshold: float) -> Tensor:
    """Threshold selection: 1 where ``score`` > ``threshold`` (strictly), any shape, float."""
    return (score.detach() > threshold).to(score.dtype)


@dataclass(frozen=True)
class ByteBudget:
    """A per-message budget in bytes of float32 feature values (the paper's count)."""

    num_bytes: int

    def __post_init__(self) -> None:
        if self.num_bytes < 0:
            raise ValueError(f"num_bytes must be >= 0, got {self.num_bytes}")


def budget_to_cells(budget: float | ByteBudget, num_cells_total: int, channels: int) -> int:
    """Cells one message may carry.

    A float is a fraction in [0, 1] of the ``num_cells_total`` cells: floor(fraction × total)
    (with 1e-9 slack so that 0.29 × 100 gives 29, not 28). A :class:`ByteBudget` pays
    ``channels`` float32 values per cell: floor(bytes / (D × 4)), capped at the whole map.
    """
    if isinstance(budget, ByteBudget):
        return min(budget.num_bytes // (channels * FLOAT32_BYTES), num_cells_total)
    if not 0.0 <= budget <= 1.0:
        raise ValueError(f"a budget fraction must lie in [0, 1], got {budget}")
    return min(math.floor(budget * num_cells_total + 1e-9), num_cells_total)


def round_shares(rounds: int) -> tuple[float, ...]:
    """Share of the total budget per round (appendix, "Inference strategy in multi-round").

    1 round → (1.0,); 2 → (0.2, 0.8); 3 → (0.2, 0.6, 0.2). For more rounds the first two keep
    0.2 and 0.6 and the remaining 0.2 is split over the later rounds as a geometric series of
    ratio 1/2 (each round half the previous), normalised so that the tail sums to 0.2:
    4 → (0.2, 0.6, 0.1333, 0.0667). Shares always sum to 1.
    """
    if rounds < 1:
        raise ValueError(f"rounds must be >= 1, got {rounds}")
    if rounds == 1:
        return (1.0,)
    if rounds == 2:
        return (FIRST_ROUND_SHARE, 1.0 - FIRST_ROUND_SHARE)
    tail = [TAIL_RATIO**k for k in range(rounds - 2)]
    rest = 1.0 - FIRST_ROUND_SHARE - SECOND_ROUND_SHARE
    return (FIRST_ROUND_SHARE, SECOND_ROUND_SHARE, *(rest * t / sum(tail) for t in tail))


def split_cells(num_cells: int, shares: tuple[float, ...]) -> tuple[int, ...]:
    """Whole cells per round that sum exactly to ``num_cells`` (largest-remainder rounding;
    equal remainders go to the earlier round)."""
    exact = [num_cells * s / sum(shares) for s in shares]
    cells = [math.floor(x + 1e-9) for x in exact]
    by_remainder = sorted(range(len(shares)), key=lambda k: (-(exact[k] - cells[k]), k))
    for k in by_remainder[: num_cells - sum(cells)]:
        cells[k] += 1
    return tuple(cells)


def random_budget_cells(num_cells_total: int, generator: torch.Generator) -> int:
    """The training proxy K = floor(U(0, 1) · H · W), so K ∈ [0, H·W − 1]."""
    u = torch.rand((), generator=generator, dtype=torch.float64).item()
    return math.floor(u * num_cells_total)


def select_messages(
    conf_sender: Tensor,
    requests_in_sender_frame: Tensor | None,
    smoothing: nn.Module,
    num_cells: int | Tensor | None = None,
    threshold: float | None = None,
) -> Tensor:
    """Selection matrices M_i→j (Eq. 2) of one collaborative sample.

    ``conf_sender`` [A, 1, S, S]: each sender's C_i in its own grid. ``requests_in_sender_frame``
    [A(i), A(j), 1, S, S]: receiver j's request R_j^(k−1) already warped into sender i's grid, or
    None at round 0. The score is smooth(C_i) at round 0 (the same for every j) and
    smooth(C_i ⊙ R_j) after. Give exactly one of ``num_cells`` (top-k; an int, or int [A] per
    sender) or ``threshold``. Returns a float {0, 1} mask [A(i), A(j), 1, S, S] whose diagonal is
    all ones: the ego's own features are never masked. No gradient flows through the mask.
    """
    if (num_cells is None) == (threshold is None):
        raise ValueError("give exactly one of num_cells and threshold")
    a, _, s, _ = conf_sender.shape
    with torch.no_grad():
        if requests_in_sender_frame is None:
            # The same score for every receiver: select once per sender, then broadcast.
            score = smoothing(conf_sender)[:, None]  # [A, 1, 1, S, S]
        else:
            joint = conf_sender[:, None] * requests_in_sender_frame  # [A, A, 1, S, S]
            score = smoothing(joint.reshape(a * a, 1, s, s)).reshape(a, a, 1, s, s)
        receivers = score.shape[1]
        if threshold is not None:
            masks = select_threshold(score, threshold)
        else:
            cells = torch.as_tensor(num_cells, dtype=torch.int64, device=conf_sender.device)
            per_pair = cells.repeat_interleave(receivers) if cells.dim() else cells  # [A·R]
            flat = score.reshape(a * receivers, 1, s, s)
            masks = select_cells(flat, per_pair).reshape(a, receivers, 1, s, s)
        eye = torch.eye(a, dtype=torch.bool, device=conf_sender.device)
        return masks.expand(a, a, 1, s, s).masked_fill(eye[:, :, None, None, None], 1.0)


def communication_graph(masks: Tensor, round_index: int) -> Tensor:
    """Adjacency A (Sec. 4.3) from masks [A(i), A(j), 1, S, S] → bool [A, A], A[i, j] = edge
    i → j: fully connected at round 0, A_ij = max over cells of M_i→j after; diagonal True."""
    a = masks.shape[0]
    eye = torch.eye(a, dtype=torch.bool, device=masks.device)
    if round_index == 0:
        return torch.ones(a, a, dtype=torch.bool, device=masks.device)
    return (masks.reshape(a, a, -1).amax(dim=2) > 0) | eye


@dataclass(frozen=True)
class Message:
    """Z_i→j as it travels: flat row-major cell ``indices`` int64 [K] (ascending) and the
    float32 feature ``values`` [K, D] at those cells."""

    sender: int
    receiver: int
    round: int
    indices: Tensor
    values: Tensor

    @property
    def num_cells(self) -> int:
        return int(self.indices.numel())


def pack_message(mask: Tensor, features: Tensor, sender: int, receiver: int, round: int) -> Message:
    """Only the selected cells of ``features`` [D, S, S] under ``mask`` [1, S, S] (Z = M ⊙ F).

    A selected cell whose features happen to be zero is still sent: the mask decides, not the
    values.
    """
    indices = torch.nonzero(mask.reshape(-1) > 0).reshape(-1)  # [K]
    values = features.reshape(features.shape[0], -1)[:, indices].T  # [K, D]
    return Message(sender, receiver, round, indices, values.to(torch.float32).contiguous())


def unpack_message(message: Message, size: int) -> tuple[Tensor, Tensor]:
    """Dense (features [D, S, S], mask [1, S, S]) from a message, zeros where nothing came."""
    channels = message.values.shape[1]
    dense = message.values.new_zeros(channels, size * size)
    dense[:, message.indices] = message.values.T
    mask = message.values.new_zeros(size * size)
    mask[message.indices] = 1.0
    return dense.reshape(channels, size, size), mask.reshape(1, size, size)


def paper_bytes_log2(num_cells: int, channels: int) -> float:
    """The paper's communication volume log2(|M| × D × 32 / 8) (appendix); 0 cells → 0 (no
    message; the log of zero bytes is undefined, and the paper's no-collaboration row reads 0)."""
    if num_cells <= 0:
        return 0.0
    return math.log2(num_cells * channels * FLOAT32_BYTES)


def honest_bytes(num_cells: int, channels: int, total_cells: int, with_request: bool) -> int:
    """Everything a message really costs, in bytes.

    Values: num_cells × D float32. Indices: the cheaper of one int32 per cell and a bitmask of the
    whole grid (ceil(total_cells / 8)); nothing when no cell is sent. Request: at rounds > 0 the
    sender could only select because the receiver had sent it its dense request map R_j, counted
    as float32 (total_cells × 4) on each directed edge (point-to-point links; a shared broadcast
    medium would pay it once per receiver, and float16 would halve it).
    """
    values = num_cells * channels * FLOAT32_BYTES
    index = min(INDEX_BYTES * num_cells, math.ceil(total_cells / 8))
    request = total_cells * FLOAT32_BYTES if with_request else 0
    return values + index + request


@dataclass(frozen=True)
class CommStats:
    """Communication on one directed edge sender → receiver at one round, in bytes.

    ``control_floats``: float32 values of control traffic on the edge besides the feature cells
    (When2com's handshake query and matching score); counted in the honest bytes only.
    """

    round: int
    sender: int
    receiver: int
    num_cells: int
    channels: int
    total_cells: int
    with_request: bool
    control_floats: int = 0

    @property
    def paper_bytes(self) -> int:
        """|M| × D × 4: the quantity whose log2 the paper reports (sum these, then log2)."""
        return self.num_cells * self.channels * FLOAT32_BYTES

    @property
    def honest_bytes(self) -> int:
        features = honest_bytes(self.num_cells, self.channels, self.total_cells, self.with_request)
        return features + self.control_floats * FLOAT32_BYTES


def edge_stats(masks: Tensor, channels: int, round_index: int) -> list[CommStats]:
    """:class:`CommStats` for every ordered pair i ≠ j from masks [A(i), A(j), 1, S, S].

    Pairs with no selected cell are kept (at rounds > 0 their request map was still sent).
    """
    a = masks.shape[0]
    total = masks[0, 0].numel()
    counts = (masks.reshape(a, a, -1) > 0).sum(dim=2).tolist()  # [A][A]
    return [
        CommStats(round_index, i, j, counts[i][j], channels, total, round_index > 0)
        for i in range(a)
        for j in range(a)
        if i != j
    ]


def paper_log2_total(stats: list[CommStats]) -> float:
    """log2 of the paper bytes summed over ``stats`` (0 when nothing was sent)."""
    total = sum(s.paper_bytes for s in stats)
    return math.log2(total) if total > 0 else 0.0
