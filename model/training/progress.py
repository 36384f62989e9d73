"""The training progress rate: what the step bar's steps/s and ETA are taken from."""

from __future__ import annotations

from collections import deque

#: Steps of the moving window that the progress rate and ETA are taken over.
RATE_WINDOW = 20


class StepRate:
    """Steps per second over the last ``window`` steps of a session, the session's first step
    left out (it also pays for the start: the first batch, the first allocations), and the
    seconds left at that rate."""

    def __init__(self, window: int = RATE_WINDOW):
        self.ends: deque[float] = deque(maxlen=window + 1)  # end times of the last steps

    def tick(self, now: float) -> None:
        """A step ended at ``now`` (``time.perf_counter`` seconds)."""
        self.ends.append(now)

    @property
    def steps_per_s(self) -> float | None:
        if len(self.ends) < 2:
            return None
        return (len(self.ends) - 1) / max(self.ends[-1] - self.ends[0], 1e-9)

    def eta_s(self, steps_left: int) -> float | None:
        rate = self.steps_per_s
        return None if rate is None else steps_left / rate
