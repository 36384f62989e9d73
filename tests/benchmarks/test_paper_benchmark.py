"""benchmarks/paper_benchmark.py: the paper's claims decided on hand-made typed rows."""

from __future__ import annotations

from dataclasses import replace

from benchmarks import paper_benchmark as bench
from model.results import ResultRow


def _vis(gains: dict[str, float], base: float = 0.5) -> dict:
    return {"by_visibility": {b: {"ap50": base + g, "ap70": 0.1, "num_gt": 30}
                              for b, g in gains.items()}}  # fmt: skip


def row(method: str, ap50: float, log2: float, budget: float = 1.0, **kw) -> ResultRow:
    base = dict(budget=budget, rounds=1, smoothing=True, selection="topk", threshold=None,
                loc_noise_m=0.0, paper_log2_bytes=log2, honest_bytes=0.0, ap30=0.9, ap50=ap50,
                ap70=0.3, num_frames=4, num_gt=100,
                breakdowns=_vis({"1": 0.0, "2": 0.0, "3": 0.0, "4": 0.0}),
                extras={"recall_own": 0.8, "recall_neighbour_only": 0.1,
                        "neighbour_only_share": 0.05})  # fmt: skip
    base.update(kw)
    return ResultRow(method=method, **base)


def rows_where(gain: float) -> list[ResultRow]:
    """no_collab at 0.50; Where2comm at 0.50 + gain (full) and 0.50 + gain/2 (cheap, at
    11.8 log2 bytes: below 1/100 of V2VNet's 29.95); V2VNet at 0.55; the ablation 0.60 → 0.62."""
    w2c_full = row("where2comm", 0.5 + gain, 20.0, breakdowns=_vis({"1": 0.2, "2": 0.0, "3": 0.01, "4": 0.0}),
                   extras={"recall_own": 0.85, "recall_neighbour_only": 0.3, "neighbour_only_share": 0.05})  # fmt: skip
    return [
        row("no_collab", 0.5, 0.0),
        row("where2comm", 0.5 + gain / 2, 11.8, budget=0.01),
        w2c_full,
        replace(w2c_full, rounds=2, ap50=0.5 + gain + 0.01),
        replace(w2c_full, loc_noise_m=0.4, ap50=0.3),  # noise rows do not enter the claims
        row("v2vnet", 0.55, 29.95),
        *(row("where2comm", ap, 20.0, variant=v)
          for v, ap in (("none", 0.58), ("+MHA", 0.60), ("+SPE", 0.61), ("+SCM", 0.62))),
    ]  # fmt: skip


def _decided(rows) -> dict[str, bool]:
    return {statement: holds for statement, holds, _ in bench.claims(rows)}


def test_claims_hold_when_the_rows_say_so() -> None:
    decided = _decided(rows_where(gain=0.10))
    assert decided == {
        "Where2comm is above no collaboration at every budget > 0": True,
        "At <= 1/100 of the full-map bytes, Where2comm >= the best full-map baseline": True,
        "More rounds are at least as good as fewer at equal bandwidth": True,
        "SPE helps": True,
        "SCM helps": True,
        "The gain is largest on the low-visibility bins": True,
        "Target: Where2comm at full budget >= no_collab + 8 AP@0.5": True,
        "Collaboration recovers vehicles only the neighbours see (recall at IoU 0.5)": True,
    }


def test_claims_fail_when_the_rows_say_so() -> None:
    rows = rows_where(gain=0.04)  # cheap row 0.52 < V2VNet 0.55; full gain +4 < +8
    rows = [replace(r, ap50=0.59) if r.variant == "+SPE" else r for r in rows]  # SPE hurts
    decided = _decided(rows)
    assert not decided[
        "At <= 1/100 of the full-map bytes, Where2comm >= the best full-map baseline"
    ]
    assert not decided["Target: Where2comm at full budget >= no_collab + 8 AP@0.5"]
    assert not decided["SPE helps"] and decided["SCM helps"]
    assert decided["Where2comm is above no collaboration at every budget > 0"]
    worse = [replace(r, ap50=0.45) if r.budget == 0.01 else r for r in rows]
    assert not _decided(worse)["Where2comm is above no collaboration at every budget > 0"]
    fewer = [replace(r, ap50=0.3) if r.rounds == 2 else r for r in rows]
    assert not _decided(fewer)["More rounds are at least as good as fewer at equal bandwidth"]


def test_ablation_claims_need_every_variant_and_tables_read_rows() -> None:
    rows = [r for r in rows_where(0.1) if r.variant != "none"]
    assert "SPE helps" not in _decided(rows)
    table = bench.recall_table(rows)
    assert "| Where2comm | 85.0 % | 30.0 % | 5.0 % |" in table
    by_vis = bench.by_group_table(rows, "by_visibility").splitlines()
    assert by_vis[0] == "| visibility | no_collab | where2comm | GT |"
    assert by_vis[2] == "| 1 | 50.00 | 70.00 | 30 |"


def test_report_renders_every_section(tmp_path) -> None:
    class Args:
        out, size, quick = tmp_path, "quick", True

    text = bench.report(rows_where(0.1), {"total": 12.0}, bench.QUICK, Args)
    table3, ablation = text.split("## Fusion ablation")[0], text.split("## Fusion ablation")[1]
    assert "| Where2comm +SPE |" not in table3 and "| Where2comm +SPE |" in ablation
    assert text.count("| yes |") == 8
