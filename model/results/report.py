"""The paper benchmark's report.md: its plan and timings, the row tables of each setting, the
breakdowns, the recall split and the decided claims, from its committed files."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from model.results.claims import claims_table
from model.results.evidence import Claim
from model.results.rows import HEADLINE_TEST_SET, ResultRow, ordered, table3_setting
from model.results.tables import (
    REPORT_COLUMNS,
    breakdown_table,
    recall_table,
    rows_table,
    timings_table,
)


def report_sections(rows: Sequence[ResultRow]) -> list[tuple[str, list[ResultRow]]]:
    """(heading, rows) of every row table of the report (an empty ablation or blind-ego
    section is left out)."""
    on_headline = [r for r in rows if r.test_set == HEADLINE_TEST_SET]
    headline = ordered(r for r in on_headline if not r.blind_ego)
    sections = [
        (
            "Table 3 layout (discipline test flights, one round, no noise)",
            [r for r in headline if table3_setting(r) and not r.variant],
        ),
        (
            "Rounds, with the zero-budget control",
            [
                r
                for r in headline
                if r.method == "where2comm"
                and r.rounds > 1
                and not r.variant
                and r.loc_noise_m == 0
            ],
        ),
        (
            "Gaussian filter off (one round)",
            [r for r in headline if r.budgeted and not r.smoothing and not r.variant],
        ),
        ("Localisation noise", [r for r in headline if r.loc_noise_m > 0]),
        (
            "Dynamic test flights (reported separately)",
            ordered(r for r in rows if r.test_set == "dynamic"),
        ),
    ]
    ablation = [r for r in headline if r.variant]
    if ablation:
        sections.append(("Fusion ablation (Table 2 layout, full budget, first seed)", ablation))
    blind = ordered(r for r in on_headline if r.blind_ego)
    if blind:
        sections.append(
            ("Blind ego: each ego's own cameras dropped, full map, one round, first seed", blind)
        )
    return sections


def report(
    rows: Sequence[ResultRow],
    decided: Sequence[Claim],
    timings: Mapping[str, float],
    plan: Any,
    command: str,
) -> str:
    """report.md: the command and plan, the timings, the tables and the decided claims."""
    headline = [r for r in rows if r.test_set == HEADLINE_TEST_SET and not r.blind_ego]
    frames = headline[0].num_frames if headline else 0
    gt = headline[0].num_gt if headline else 0
    lines = [
        "# Paper benchmark",
        "",
        f"Command: `{command}`",
        "",
        f"Headline test set: discipline flights, {frames} ego frames, {gt} GT boxes. "
        "AP in %, intervals are 95 % bootstrap intervals over test frames; claims are "
        "decided on paired intervals (holds / does not hold / not established).",
        "",
        f"Plan: {plan}",
        "",
        "## Timings (s)",
        "",
        timings_table(timings).rstrip("\n"),
        "",
    ]
    for heading, chosen in report_sections(rows):
        lines += [f"## {heading}", "", rows_table(REPORT_COLUMNS, chosen)]
    for group in ("by_town", "by_altitude", "by_visibility"):
        lines += [
            f"## AP@0.5 {group.replace('_', ' ')} (full budget, first seed)",
            "",
            breakdown_table(headline, group, titles=True, gt=True),
        ]
    lines += [
        "## Occlusion or resolution: recall of what the ego sees and of what it does not",
        "",
        recall_table(headline),
        "## The paper's claims and the targets",
        "",
        claims_table(decided, evidence=True),
    ]
    return "\n".join(lines)
