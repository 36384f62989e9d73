"""Where2comm's spatial confidence-aware communication (paper Sec. 4.2–4.3, Algorithm 1).

Confidence and request maps, the selection matrices M_i→j, the communication graph A, the
messages that travel (:class:`Message`: packed by the sender, unpacked by the receiver) and all
of the project's communication accounting: the paper's bytes, the honest bytes, full maps, late
fusion's boxes, early fusion's images, log2 (:func:`log2_bytes`), the one bytes-per-float constant. Every map here lies
in the *sender's* own BEV grid; warping between agents is :mod:`model.encoding.warp`'s job. Agent-pair
tensors are indexed ``[sender i, receiver j]`` unless said otherwise, so ``masks[i, j]`` is
M_i→j and ``graph[i, j]`` is the edge i → j; what a receiver holds is receiver-major.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.autograd.profiler import record_function

#: Bytes of one float32 number: the paper's "× 32 / 8" (the one such constant of the project).
FLOAT32_BYTES = 4
#: Bytes of one int32 cell index (flat row-major index into the S × S grid).
INDEX_BYTES = 4
#: Late fusion sends per box (x, y, z, w, l, h, yaw), its score and its class.
LATE_FUSION_FLOATS_PER_BOX = 9
#: The paper's late-fusion convention counts the 7 box parameters only (its 15.77 log2 bytes).
LATE_FUSION_PAPER_FLOATS_PER_BOX = 7
#: Share of the budget for the first (broadcast) and second (request-driven) rounds.
FIRST_ROUND_SHARE = 0.2
SECOND_ROUND_SHARE = 0.6
#: Ratio of the geometric tail of shares after the second round (each round half the last).
TAIL_RATIO = 0.5
#: The ``torch.profiler`` range of selecting, packing and unpacking messages
#: (``benchmarks/profile_step.py``).
PACKING_LABEL = "selection/packing"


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

    def __init__(self, kernel_size: int, sigma: float, enabled: bool = True):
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


def budget_to_cells(budget: float, num_cells_total: int) -> int:
    """Cells one message may carry for a ``budget`` fraction in [0, 1] of the
    ``num_cells_total`` cells: floor(fraction × total), with 1e-9 slack so that 0.29 × 100
    gives 29, not 28."""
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


@record_function(PACKING_LABEL)
def select_messages(
    conf_sender: Tensor,
    requests_in_sender_frame: Tensor | None,
    smoothing: nn.Module,
    num_cells: int | Tensor,
    threshold: float | None = None,
    landing: Tensor | None = None,
    per_receiver: bool = False,
) -> Tensor:
    """Selection matrices M_i→j (Eq. 2) of one collaborative sample.

    ``conf_sender`` [A, 1, S, S]: each sender's C_i in its own grid. ``requests_in_sender_frame``
    [A(i), A(j), 1, S, S]: receiver j's request R_j^(k−1) already warped into sender i's grid, or
    None at round 0. The score is smooth(C_i) at round 0 (the same for every j) and
    smooth(C_i ⊙ R_j) after. Top-k: the ``num_cells`` best cells (an int, or int [A] per
    sender); with a ``threshold``, only those of them whose score exceeds it (threshold
    selection, capped by the budget). ``landing`` bool [A(i), A(j), 1, H, W], if given: the cells
    of sender i's grid that lie inside receiver j's square (receiver-aware selection): the top
    cells are chosen among them and no other cell is sent, at every round (round 0 included,
    whose score is otherwise the same for every receiver). ``per_receiver``: ``num_cells`` (an
    int, or int [A] per receiver) caps what each receiver j takes from all its senders
    together, the best cells of the joint pool over i ≠ j (ties: the lower sender, then the
    lower cell), so a receiver's bytes do not grow with the swarm; with two agents it is the
    per-edge selection. Returns a float {0, 1} mask [A(i), A(j), 1, H, W] whose diagonal is
    all ones: the ego's own features are never masked. No gradient flows through it.
    """
    a, _, h, w = conf_sender.shape
    with torch.no_grad():
        if requests_in_sender_frame is None:
            # The same score for every receiver: select once per sender, then broadcast.
            score = smoothing(conf_sender)[:, None]  # [A, 1, 1, S, S]
        else:
            joint = conf_sender[:, None] * requests_in_sender_frame  # [A, A, 1, S, S]
            score = smoothing(joint.reshape(a * a, 1, h, w)).reshape(a, a, 1, h, w)
        if landing is not None:  # scores lie in [0, 1]: the cells that land come first
            score = torch.where(landing, score, -1.0)
        eye = torch.eye(a, dtype=torch.bool, device=conf_sender.device)
        if per_receiver:
            masks = _select_per_receiver(score.expand(a, a, 1, h, w), num_cells, eye)
        else:
            receivers = score.shape[1]
            cells = torch.as_tensor(num_cells, dtype=torch.int64, device=conf_sender.device)
            per_pair = cells.repeat_interleave(receivers) if cells.dim() else cells  # [A·R]
            flat = score.reshape(a * receivers, 1, h, w)
            masks = select_cells(flat, per_pair).reshape(a, receivers, 1, h, w)
        if threshold is not None:
            masks = masks * select_threshold(score, threshold)
        if landing is not None:
            masks = masks * landing.to(masks.dtype)
        return masks.expand(a, a, 1, h, w).masked_fill(eye[:, :, None, None, None], 1.0)


def _select_per_receiver(score: Tensor, num_cells: int | Tensor, eye: Tensor) -> Tensor:
    """Receiver-capped top-k on ``score`` [A(i), A(j), 1, H, W]: for each receiver j, the
    ``num_cells`` best (sender, cell) pairs of its senders i ≠ j, stacked sender by sender into
    one [A·H, W] map so that :func:`select_cells` breaks ties by the lower sender first. The
    receiver's own cells rank below every sender's (scores lie in [−1, 1], −1 for a cell that
    does not land); the caller sets the diagonal."""
    a, _, _, h, w = score.shape
    ranked = score.masked_fill(eye[:, :, None, None, None], -2.0)
    by_receiver = ranked.transpose(0, 1).reshape(a, 1, a * h, w)  # [A(j), 1, A(i)·H, W]
    chosen = select_cells(by_receiver, num_cells)
    return chosen.reshape(a, a, 1, h, w).transpose(0, 1)


def communication_graph(masks: Tensor, round_index: int) -> Tensor:
    """Adjacency A (Sec. 4.3) from masks [A(i), A(j), 1, S, S] → bool [A, A], A[i, j] = edge
    i → j: fully connected at round 0, A_ij = max over cells of M_i→j after; diagonal True."""
    a = masks.shape[0]
    eye = torch.eye(a, dtype=torch.bool, device=masks.device)
    if round_index == 0:
        return torch.ones(a, a, dtype=torch.bool, device=masks.device)
    return (masks.reshape(a, a, -1).amax(dim=2) > 0) | eye


# --------------------------------------------------------------------------- messages
@dataclass(frozen=True)
class Message:
    """P_i→j as it travels at one round: the flat row-major cell ``indices`` int64 [K]
    (ascending) of the sender's grid of ``total_cells`` cells, with the float32 feature
    ``values`` [K, D] at those cells (Z_i→j = M_i→j ⊙ F_i) and the sender's confidence there,
    ``cell_confidence`` float32 [K] (the receiver weighs the features by it, Eq. 3). The
    sender's dense confidence map ``confidence_map`` float32 [S·S] travels only where the
    receiver selects what to send back with it (a next round that selects: the paper's
    R_i = 1 − C_i), else None; K = 0 is that map alone. Its bytes are counted from these tensors
    (the cells' confidence within the map where it travels).
    """

    sender: int
    receiver: int
    round: int
    total_cells: int
    indices: Tensor
    values: Tensor
    cell_confidence: Tensor
    confidence_map: Tensor | None

    @property
    def num_cells(self) -> int:
        return int(self.indices.numel())

    def stats(self) -> CommStats:
        """What this message costs (:class:`CommStats`), from its own tensors."""
        values = self.values.numel() * self.values.element_size()
        carried = self.cell_confidence if self.confidence_map is None else self.confidence_map
        confidence = carried.numel() * carried.element_size()
        index = index_bytes(self.num_cells, self.total_cells)
        honest = values + index + confidence
        return CommStats(self.round, self.sender, self.receiver, self.num_cells, values, honest)


@record_function(PACKING_LABEL)
def pack_messages(
    sent: Tensor,
    features: Tensor,
    confidence: Tensor,
    round_index: int,
    pairs: Tensor,
    with_map: bool,
) -> list[Message]:
    """One :class:`Message` per directed edge of ``pairs`` bool [A(i), A(j)] (diagonal False):
    the cells of ``sent`` [A(i), A(j), 1, S, S] > 0 of sender i's ``features`` [A, D, S, S] and
    its ``confidence`` [A, 1, S, S] at them, and its whole confidence map where ``with_map``.
    A selected cell whose features happen to be zero is still sent: the mask decides, not the
    values. Gradients flow to the features and the confidence.
    """
    d, cells_per_map = features.shape[1], features[0, 0].numel()
    # cells-last and contiguous, so that a message's values are whole rows (a fast gather)
    rows = features.flatten(2).transpose(1, 2).to(torch.float32).contiguous().view(-1, d)
    conf = confidence.flatten(1).to(torch.float32)  # [A, S·S]
    selected = (sent[:, :, 0].flatten(2) > 0) & pairs[:, :, None]  # [A, A, S·S]
    sender, _, cell = torch.nonzero(selected, as_tuple=True)  # [T], sender-major
    at = sender * cells_per_map + cell
    values, cell_conf = rows.index_select(0, at), conf.view(-1).index_select(0, at)  # [T, D], [T]
    counts = selected.sum(dim=2)[pairs].tolist()  # per edge, sender-major
    edges = torch.nonzero(pairs).tolist()
    return [
        Message(i, j, round_index, cells_per_map, idx, val, c, conf[i] if with_map else None)
        for (i, j), idx, val, c in zip(
            edges, cell.split(counts), values.split(counts), cell_conf.split(counts), strict=True
        )
    ]


def _slots(messages: list[Message], agents: int, device: torch.device) -> Tensor:
    """int64 [M]: receiver-major pair index j·A + i of every message i → j."""
    return torch.tensor([m.receiver * agents + m.sender for m in messages], device=device)


@record_function(PACKING_LABEL)
def unpack_messages(messages: list[Message], features: Tensor, confidence: Tensor) -> Tensor:
    """What every receiver holds after a round, receiver-major [A(j), A(i), D + 2, S, S] in
    ``features``' dtype: channels :D the features that arrived from i (zeros at the cells that
    did not), channel D the received mask, channel D+1 i's confidence at those cells (zeros
    elsewhere); the diagonal holds
    j's own ``features`` [A, D, S, S], ones and its ``confidence`` [A, 1, S, S]; pairs without
    a message are zeros."""
    a, d, (h, w) = features.shape[0], features.shape[1], features.shape[-2:]
    cells, device = h * w, features.device
    held = features.new_zeros(a * a, cells, d)  # cells-last: a cell's values are one row
    mask = features.new_zeros(a * a, cells)
    conf = features.new_zeros(a * a, cells)
    diagonal = torch.arange(a, device=device) * (a + 1)
    held[diagonal] = features.flatten(2).transpose(1, 2)
    mask[diagonal] = 1.0
    conf[diagonal] = confidence.flatten(1)
    if messages:
        slot = _slots(messages, a, device)
        counts = torch.tensor([m.num_cells for m in messages], device=device)
        where = torch.repeat_interleave(slot * cells, counts) + torch.cat(
            [m.indices for m in messages]
        )
        values = torch.cat([m.values for m in messages]).to(held.dtype)
        held = held.view(-1, d).index_copy(0, where, values).view(a * a, cells, d)
        mask = mask.view(-1).index_fill(0, where, 1.0).view(a * a, cells)
        at_cells = torch.cat([m.cell_confidence for m in messages]).to(conf.dtype)
        conf = conf.view(-1).index_copy(0, where, at_cells).view(a * a, cells)
    payload = torch.cat([held.transpose(1, 2), mask[:, None], conf[:, None]], dim=1)
    return payload.reshape(a, a, d + 2, h, w)


@record_function(PACKING_LABEL)
def received_confidence(messages: list[Message], confidence: Tensor) -> Tensor:
    """Receiver-major [A(j), A(i), 1, S, S]: the confidence map each sender i attached to its
    message to j (zeros where none came), j's own ``confidence`` [A, 1, S, S] on the diagonal.
    Every message must carry its map (packed ``with_map``)."""
    a, (h, w) = confidence.shape[0], confidence.shape[-2:]
    held = confidence.new_zeros(a * a, h * w)
    held[torch.arange(a, device=confidence.device) * (a + 1)] = confidence.flatten(1)
    if messages:
        stacked = torch.stack([m.confidence_map for m in messages]).to(held.dtype)
        held[_slots(messages, a, confidence.device)] = stacked
    return held.reshape(a, a, 1, h, w)


# --------------------------------------------------------------------------- accounting
def log2_bytes(num_bytes: float) -> float:
    """log2 of a byte count, the paper's unit (log2(|M| × D × 32 / 8) for one map); 0 bytes
    (nothing sent) reads 0.0, as the paper's no-collaboration row does."""
    if num_bytes < 0:
        raise ValueError(f"byte count must be >= 0, got {num_bytes}")
    return math.log2(num_bytes) if num_bytes > 0 else 0.0


def index_bytes(num_cells: int, total_cells: int) -> int:
    """Bytes of the cell indices of a message: the cheaper of one int32 per cell and a bitmask
    of the whole grid (ceil(total / 8)); nothing when no cell is sent."""
    return min(INDEX_BYTES * num_cells, math.ceil(total_cells / 8)) if num_cells else 0


def late_fusion_bytes(num_boxes: int) -> int:
    """Honest bytes of a late-fusion message of ``num_boxes`` boxes: each its 7 parameters,
    score and class as float32 (what the receiver's merge reads)."""
    if num_boxes < 0:
        raise ValueError(f"num_boxes must be >= 0, got {num_boxes}")
    return num_boxes * LATE_FUSION_FLOATS_PER_BOX * FLOAT32_BYTES


def late_fusion_paper_bytes(num_boxes: int) -> int:
    """The paper's bytes of the same message: 7 float32 box parameters per box (its appendix
    counts 20 edges × 100 boxes × 7 × 4 = 15.77 log2 bytes; here the boxes actually sent)."""
    if num_boxes < 0:
        raise ValueError(f"num_boxes must be >= 0, got {num_boxes}")
    return num_boxes * LATE_FUSION_PAPER_FLOATS_PER_BOX * FLOAT32_BYTES


# --------------------------------------------------------------------------- images
#: Colour channels of a camera image.
RGB_CHANNELS = 3
#: float32 values of one camera's calibration (3×3 intrinsics, 4×4 camera → body).
CALIBRATION_FLOATS = 9 + 16
#: float32 values of the sender's body pose (4×4 body → global).
POSE_FLOATS = 16


def image_paper_bytes(num_images: int, image_hw: tuple[int, int]) -> int:
    """Paper-style bytes of ``num_images`` images of ``image_hw`` = (H, W): 3·H·W float32."""
    height, width = image_hw
    return num_images * RGB_CHANNELS * height * width * FLOAT32_BYTES


def image_honest_bytes(num_images: int, image_hw: tuple[int, int]) -> int:
    """Bytes one sender's ``num_images`` images really take: 8-bit RGB pixels and each
    camera's calibration, plus the sender's pose (nothing at all when no image is sent)."""
    if num_images <= 0:
        return 0
    height, width = image_hw
    per_image = RGB_CHANNELS * height * width + CALIBRATION_FLOATS * FLOAT32_BYTES
    return num_images * per_image + POSE_FLOATS * FLOAT32_BYTES


@dataclass(frozen=True)
class CommStats:
    """Communication on one directed edge sender → receiver at one round, in bytes.

    ``paper_bytes``: the feature values, |M| × D × 4, whose per-frame sum the paper reports as
    log2 (:func:`log2_bytes`). ``honest_bytes``: everything that travelled — values, indices
    (:func:`index_bytes`), the sender's confidence at the sent cells, its confidence map where
    it travels and any control traffic.
    """

    round: int
    sender: int
    receiver: int
    num_cells: int
    paper_bytes: int
    honest_bytes: int


def full_map_stats(
    graph: Tensor,
    channels: int,
    total_cells: int,
    control_floats: int = 0,
    paper_maps: int = 1,
) -> list[CommStats]:
    """:class:`CommStats` of a full-map baseline's one round: every directed edge i ≠ j, the
    whole map [D, H, W] where ``graph`` bool [A(i), A(j)] is set, and ``control_floats`` float32
    values of handshake on every edge (When2com's query and score; honest bytes only). The
    paper's bytes count ``paper_maps`` maps per edge (V2VNet: one per message-passing iteration,
    the paper's 29.95 = 28.37 + log2 3); the honest bytes one map, sent once."""
    a = graph.shape[0]
    used = graph.tolist()
    out = []
    for i in range(a):
        for j in range(a):
            if i == j:
                continue
            cells = total_cells if used[i][j] else 0
            once = cells * channels * FLOAT32_BYTES
            honest = once + index_bytes(cells, total_cells) + control_floats * FLOAT32_BYTES
            out.append(CommStats(0, i, j, cells, paper_maps * once, honest))
    return out
