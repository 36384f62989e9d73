"""The README's account of what ``cpuav evaluate`` sweeps is the sweep that
``model.scoring.evaluation.settings`` makes."""

from __future__ import annotations

import re
from pathlib import Path

from model.config import CommConfig
from model.methods.registry import method
from model.scoring.evaluation import Sweep, settings

README = Path(__file__).resolve().parents[1] / "README.md"


def _evaluate_paragraph() -> str:
    text = README.read_text(encoding="utf-8")
    start = text.index("`evaluate` writes `results.json`")
    return " ".join(text[start : text.index("\n\n", start)].split())


def test_the_readme_says_which_settings_sweep_what():
    sweep = Sweep(budgets=(0.01, 0.1, 1.0), rounds=(1, 2, 3), loc_noise=(0.0, 0.2, 0.4))
    rows = settings(method("where2comm"), sweep, CommConfig(smoothing=True))
    budgeted = {(s.budget, s.rounds) for s in rows if s.loc_noise_m == 0 and s.smoothing}
    unfiltered = {(s.budget, s.rounds) for s in rows if not s.smoothing}
    noisy = {(s.budget, s.rounds) for s in rows if s.loc_noise_m > 0}
    assert budgeted == {(b, r) for b in (0.0, *sweep.budgets) for r in sweep.rounds}
    assert unfiltered == {(b, 1) for b in sweep.budgets}
    assert noisy == {(max(sweep.budgets), 1)}
    paragraph = _evaluate_paragraph()
    for claim in (
        "every budget × rounds with the filter on",
        "every budget at 1 round with the filter off",
        "every localisation-noise level at the largest budget (the full one by default) and 1 round only",
        "budget 0 at every rounds count",
    ):
        assert claim in paragraph, claim
    assert not re.search(r"budget × rounds × filter × noise", paragraph)
