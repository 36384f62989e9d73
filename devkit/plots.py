"""Plots of evaluation rows (``results.json``): the performance–bandwidth trade-off, the
multi-round comparison and the robustness to localisation noise. Matplotlib (Agg), PNG, each
written atomically."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from coperception_uavs.io import atomic_path
from devkit.evaluate import METHOD_NAMES

Row = Mapping[str, Any]


def _figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=110)
    ax.grid(alpha=0.3)
    return plt, fig, ax


def _save(plt, fig, path: Path) -> None:
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def _name(method: str) -> str:
    return METHOD_NAMES.get(method, method)


def _ap(row: Row, key: str = "ap50") -> float:
    value = row.get(key)
    return float("nan") if value is None else 100.0 * float(value)


def _curve(rows: Sequence[Row], rounds: int = 1, smoothing: bool = True) -> list[Row]:
    """Where2comm's noise-free rows of one round count, sorted by communication."""
    chosen = [
        r for r in rows
        if r["method"] == "where2comm" and r.get("loc_noise", 0) == 0
        and r.get("rounds", 1) == rounds and r.get("smoothing", True) == smoothing
    ]  # fmt: skip
    return sorted(chosen, key=lambda r: r["comm_log2_bytes"])


def tradeoff(rows: Sequence[Row], path: Path) -> None:
    """AP@0.5 against log2 communication: Where2comm's curve from one model, baselines as
    points (noise-free, one round)."""
    plt, fig, ax = _figure()
    curve = _curve(rows)
    if curve:
        ax.plot([r["comm_log2_bytes"] for r in curve], [_ap(r) for r in curve], "o-",
                color="tab:red", label="Where2comm", zorder=3)  # fmt: skip
    unfiltered = _curve(rows, smoothing=False)
    if unfiltered:
        ax.plot([r["comm_log2_bytes"] for r in unfiltered], [_ap(r) for r in unfiltered], "x--",
                color="tab:red", alpha=0.6, label="Where2comm, no Gaussian filter")  # fmt: skip
    for method in sorted({r["method"] for r in rows} - {"where2comm"}):
        points = [r for r in rows if r["method"] == method and r.get("loc_noise", 0) == 0]
        if points:
            ax.scatter([r["comm_log2_bytes"] for r in points], [_ap(r) for r in points],
                       s=50, marker="s", label=_name(method), zorder=4)  # fmt: skip
    ax.set_xlabel("communication volume per frame (log2 bytes)")
    ax.set_ylabel("AP@0.5 (%)")
    ax.legend(fontsize=8)
    _save(plt, fig, path)


def multiround(rows: Sequence[Row], path: Path) -> None:
    """Where2comm's AP@0.5 against communication for each number of rounds."""
    plt, fig, ax = _figure()
    for rounds in sorted({r.get("rounds", 1) for r in rows if r["method"] == "where2comm"}):
        curve = _curve(rows, rounds)
        ax.plot([r["comm_log2_bytes"] for r in curve], [_ap(r) for r in curve], "o-",
                label=f"{rounds} round{'s' if rounds > 1 else ''}")  # fmt: skip
    ax.set_xlabel("communication volume per frame (log2 bytes)")
    ax.set_ylabel("AP@0.5 (%)")
    ax.legend(fontsize=8)
    _save(plt, fig, path)


def locnoise(rows: Sequence[Row], path: Path) -> None:
    """AP@0.5 against the localisation-noise std, per method (one round, full budget)."""
    plt, fig, ax = _figure()
    for method in sorted({r["method"] for r in rows}):
        points = [
            r for r in rows
            if r["method"] == method and r.get("rounds", 1) == 1 and r.get("smoothing", True)
        ]  # fmt: skip
        budget = max((r.get("budget", 1.0) for r in points), default=1.0)
        points = sorted((r for r in points if r.get("budget", 1.0) == budget),
                        key=lambda r: r.get("loc_noise", 0))  # fmt: skip
        if len(points) > 1:
            ax.plot([r["loc_noise"] for r in points], [_ap(r) for r in points], "o-",
                    label=_name(method))  # fmt: skip
    ax.set_xlabel("localisation noise std (m)")
    ax.set_ylabel("AP@0.5 (%)")
    ax.legend(fontsize=8)
    _save(plt, fig, path)


PLOTS = {"tradeoff.png": tradeoff, "multiround.png": multiround, "locnoise.png": locnoise}


def write_plots(rows: Sequence[Row], out_dir: str | Path) -> list[Path]:
    """Every plot of :data:`PLOTS` into ``out_dir``; returns their paths."""
    out = Path(out_dir)
    for name, draw in PLOTS.items():
        draw(rows, out / name)
    return [out / name for name in PLOTS]
