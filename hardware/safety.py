"""Safety pieces for the real arm: action guard, workspace box, state monitor, e-stop, fault counter.

* :class:`ActionGuard` refuses NaN/inf, wrong shapes and targets beyond the joint limits by
  more than a tolerance (a broken or un-normalised policy), and clamps the rest.
* :class:`WorkspaceBox` holds the tool point (TCP, by forward kinematics) inside a box.
* :func:`check_state` stops on measured joints past their limits or speeds above the servo
  profile velocity (a calibration error, a slipping coupling, a runaway servo).
* :class:`EStop` is the e-stop hook: set from a signal handler, another thread, a GUI
  button, or by creating a file; the loops check it every step.
* The command watchdog lives in :func:`hardware.deploy.run_policy`.
"""

from __future__ import annotations

import logging
import signal
import threading
from pathlib import Path
from typing import Any

import numpy as np

from hardware.errors import SafetyError
from robot.model import ACTION_DIM, JOINT_NAMES, ScaraSpec

log = logging.getLogger(__name__)


class ActionGuard:
    """Refuses invalid policy actions instead of clamping them silently."""

    def __init__(self, spec: ScaraSpec, tolerance: float = 0.05) -> None:
        if tolerance < 0:
            raise ValueError("tolerance must not be negative")
        self.lower = spec.action_lower
        self.upper = spec.action_upper
        self.tolerance = float(tolerance)

    def check(self, action: Any) -> tuple[np.ndarray | None, str]:
        """(clamped action, "") if acceptable, else (None, reason)."""
        try:
            raw = np.asarray(action)
            if raw.dtype.kind not in "iuf":  # complex, text, objects: never converted silently
                return None, f"action is not numeric (real numbers needed, got {raw.dtype}): {action!r}"
            a = raw.astype(np.float64)
        except (TypeError, ValueError):
            return None, f"action is not numeric: {action!r}"
        if a.shape != (ACTION_DIM,):
            return None, f"action has shape {a.shape}, expected ({ACTION_DIM},)"
        if not np.all(np.isfinite(a)):
            return None, f"action holds NaN or inf: {a.tolist()}"
        over = (a < self.lower - self.tolerance) | (a > self.upper + self.tolerance)
        if np.any(over):
            names = [*JOINT_NAMES, "gripper"]
            bad = [f"{names[i]}={a[i]:.4g} not in [{self.lower[i]:.4g}, {self.upper[i]:.4g}]"
                   for i in np.flatnonzero(over)]
            return None, "action out of range: " + ", ".join(bad)
        return np.clip(a, self.lower, self.upper), ""


class WorkspaceBox:
    """An axis-aligned box for the tool point in the base frame (metres)."""

    def __init__(self, lower: tuple[float, float, float], upper: tuple[float, float, float]) -> None:
        self.lower = np.asarray(lower, dtype=np.float64)
        self.upper = np.asarray(upper, dtype=np.float64)
        if self.lower.shape != (3,) or self.upper.shape != (3,) or not np.all(self.lower < self.upper):
            raise ValueError(f"workspace box needs 3-D min < max, got {lower}, {upper}")

    def contains(self, xyz: np.ndarray) -> bool:
        p = np.asarray(xyz, dtype=np.float64)
        return bool(np.all(p >= self.lower) and np.all(p <= self.upper))

    def describe(self, xyz: np.ndarray) -> str:
        axes = "xyz"
        out = [f"{axes[i]}={xyz[i]:.3f} not in [{self.lower[i]:.3f}, {self.upper[i]:.3f}]"
               for i in range(3) if not self.lower[i] <= xyz[i] <= self.upper[i]]
        return ", ".join(out)


def check_state(q: np.ndarray, qd: np.ndarray, spec: ScaraSpec, margin: float,
                speed_limit: np.ndarray) -> None:
    """Raise :class:`SafetyError` on a measured joint past its limit (+margin) or too fast."""
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
        raise SafetyError(f"non-finite joint reading: q={q.tolist()}, qd={qd.tolist()}")
    lo, hi = spec.joint_lower - margin, spec.joint_upper + margin
    out = [f"{n}={v:.4g} not in [{a:.4g}, {b:.4g}]" for n, v, a, b in zip(JOINT_NAMES, q, lo, hi)
           if not a <= v <= b]
    if out:
        raise SafetyError("measured joints outside their limits (check the calibration): " + ", ".join(out))
    fast = [f"{n}: |{v:.3g}| > {s:.3g}" for n, v, s in zip(JOINT_NAMES, qd, speed_limit) if abs(v) > s]
    if fast:
        raise SafetyError("joints moving faster than allowed: " + ", ".join(fast))


class EStop:
    """An emergency-stop flag, safe to set from any thread or a signal handler.

    ``stop_file``: if given, creating that file triggers the stop (a second terminal, a
    foot switch script). :meth:`install_signal_handlers` makes Ctrl-C (SIGINT) and SIGTERM
    trigger it instead of raising in the middle of a bus transaction.
    """

    def __init__(self, stop_file: Path | str | None = None) -> None:
        self._event = threading.Event()
        self.reason = ""
        self.stop_file = Path(stop_file) if stop_file else None

    def trigger(self, reason: str = "e-stop") -> None:
        if not self._event.is_set():
            self.reason = reason
            self._event.set()

    @property
    def triggered(self) -> bool:
        if not self._event.is_set() and self.stop_file is not None and self.stop_file.exists():
            self.trigger(f"stop file {self.stop_file} present")
        return self._event.is_set()

    def install_signal_handlers(self) -> None:
        def handler(signum: int, frame: Any) -> None:
            self.trigger(f"signal {signal.Signals(signum).name}")

        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)


class FaultCounter:
    """Counts consecutive faults of one kind; :meth:`fault` returns True once the limit is hit."""

    def __init__(self, name: str, limit: int) -> None:
        if limit < 1:
            raise ValueError("limit must be at least 1")
        self.name = name
        self.limit = int(limit)
        self.consecutive = 0
        self.total = 0

    def fault(self) -> bool:
        self.consecutive += 1
        self.total += 1
        return self.consecutive >= self.limit

    def ok(self) -> None:
        self.consecutive = 0
