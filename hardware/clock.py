"""Clocks for the control loop: the wall clock on hardware, a virtual clock for dry runs and tests.

The servo models of the simulated buses and the cameras read the same clock as the robot,
so a simulated run with :class:`SimClock` is deterministic and takes no wall time.
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float:
        """Seconds on a monotonic time base."""

    def sleep_until(self, t: float) -> None:
        """Return at (or just after) time ``t``; return at once if it has passed."""


class MonotonicClock:
    """``time.monotonic``; sleeps coarsely, then spins the last millisecond for a steady rate."""

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, t: float) -> None:
        while True:
            left = t - time.monotonic()
            if left <= 0:
                return
            time.sleep(left - 0.001 if left > 0.002 else 0.0)


class SimClock:
    """Virtual time: ``sleep_until`` jumps forward; nothing waits."""

    def __init__(self, start: float = 0.0) -> None:
        self._t = float(start)

    def now(self) -> float:
        return self._t

    def sleep_until(self, t: float) -> None:
        self._t = max(self._t, float(t))

    def advance(self, dt: float) -> None:
        if dt < 0:
            raise ValueError(f"cannot advance a clock by {dt} s")
        self._t += float(dt)
