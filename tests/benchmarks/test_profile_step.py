"""The step profile splits a step's time into stages without counting any time twice."""

from __future__ import annotations

import pytest
import torch
from torch import nn
from torch.autograd.profiler import record_function

from benchmarks.profile_step import OTHER, STEP_LABEL, _label_module, stage_times


class _Outer(nn.Module):
    """A stage ("fusion") that calls another ("decoder") inside itself."""

    def __init__(self) -> None:
        super().__init__()
        self.mix = nn.Conv2d(4, 4, 3, padding=1)
        self.head = nn.Conv2d(4, 1, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.mix(x).relu())


def test_stages_are_exclusive_and_backward_goes_to_the_stage_that_made_it() -> None:
    torch.manual_seed(0)
    encoder, outer = nn.Conv2d(3, 4, 3, padding=1), _Outer()
    _label_module(encoder, "image encoder")
    _label_module(outer, "fusion")
    _label_module(outer.head, "decoder")
    images = torch.rand(2, 3, 32, 32)
    with torch.profiler.profile() as prof, record_function(STEP_LABEL):
        outer(encoder(images)).square().mean().backward()
    times = stage_times(list(prof.events()))
    for stage in ("image encoder", "fusion", "decoder"):
        assert times[stage]["forward"] > 0 and times[stage]["backward"] > 0, stage
    assert times["loss"] == {"forward": 0.0, "backward": 0.0}  # no such stage ran
    every = sum(t["forward"] + t["backward"] for k, t in times.items() if k != "total")
    assert every == pytest.approx(times["total"]["forward"])  # each microsecond once
    assert times[OTHER]["forward"] >= 0
