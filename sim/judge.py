"""The episode judge: turns per-step facts (detachments, grasps, time) into one outcome.

Rules (documented in docs/states.md):

* ``success``: the target is detached and held by the gripper while nothing else is detached;
  the episode ends at once.
* ``multi_pick``: the target and at least one other berry are detached.
* ``misidentified``: another berry is detached and held while the target stays attached for
  ``multi_pick_window_s`` after that detachment.
* ``trajectory_error``: the target is not detached in time (timeout), or the gripper knocked
  another berry off without holding it, or the detached target was dropped (it touched the
  table or gutter, or stayed unheld for ``drop_grace_s``).

The judge knows nothing about PyBullet: the world feeds it facts each control step.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

OUTCOMES: tuple[str, ...] = ("success", "misidentified", "multi_pick", "trajectory_error")


@dataclass(frozen=True)
class EpisodeOutcome:
    category: str
    done: bool
    time_s: float  # cycle time: sim seconds until done (or so far)
    detached: tuple[int, ...]
    peak_target_force_n: float
    bruised: bool
    collisions: dict[str, int] = field(default_factory=dict)  # contact onsets of the arm with each
    reason: str = ""
    target_index: int = 0

    def __post_init__(self) -> None:
        if self.category not in OUTCOMES:
            raise ValueError(f"unknown outcome category {self.category!r}; known: {OUTCOMES}")

    def to_dict(self) -> dict[str, Any]:
        return {"category": self.category, "done": self.done, "time_s": self.time_s,
                "detached": list(self.detached), "peak_target_force_n": self.peak_target_force_n,
                "bruised": self.bruised, "collisions": dict(self.collisions), "reason": self.reason,
                "target_index": self.target_index}


class Judge:
    """Stateful judge of one episode."""

    def __init__(self, target: int, timeout_s: float, bruise_force_n: float, drop_grace_s: float,
                 multi_pick_window_s: float, collision_kinds: tuple[str, ...] = ("gutter", "table")) -> None:
        self.target = target
        self.timeout_s = timeout_s
        self.bruise_force_n = bruise_force_n
        self.drop_grace_s = drop_grace_s
        self.window_s = multi_pick_window_s
        self.detach_times: dict[int, float] = {}
        self.peak_force = 0.0
        self.collisions = {k: 0 for k in collision_kinds}
        self._in_contact = {k: False for k in collision_kinds}
        self.time = 0.0
        self.category = "trajectory_error"
        self.reason = "in progress"
        self.done = False
        self.done_time = 0.0

    def record_force(self, force_n: float) -> None:
        if not self.done:
            self.peak_force = max(self.peak_force, float(force_n))

    def record_contacts(self, touching: dict[str, bool]) -> None:
        """Count onsets of contact (per control step) of the arm with the named static parts."""
        if self.done:
            return
        for k, now in touching.items():
            if now and not self._in_contact.get(k, False):
                self.collisions[k] = self.collisions.get(k, 0) + 1
            self._in_contact[k] = now

    def record_detach(self, index: int, time_s: float) -> None:
        if not self.done and index not in self.detach_times:
            self.detach_times[index] = float(time_s)

    def _finish(self, category: str, reason: str) -> None:
        self.category, self.reason, self.done, self.done_time = category, reason, True, self.time

    def update(self, time_s: float, held: set[int], target_dropped: bool) -> None:
        """Judge the state at the end of a control step."""
        if self.done:
            return
        self.time = float(time_s)
        det = self.detach_times
        others = sorted(k for k in det if k != self.target)
        if self.target in det:
            if others:
                self._finish("multi_pick", f"target and berries {others} detached")
            elif self.target in held:
                self._finish("success", "target detached and held")
            elif target_dropped:
                self._finish("trajectory_error", "target detached and dropped")
            elif self.time - det[self.target] >= self.drop_grace_s:
                self._finish("trajectory_error", "target detached but not held")
        elif others:
            first = min(det[k] for k in others)
            if self.time - first >= self.window_s:
                held_others = [k for k in others if k in held]
                if held_others:
                    self._finish("misidentified", f"berry {held_others[0]} picked instead of the target")
                else:
                    self._finish("trajectory_error", f"berries {others} knocked off")
        if not self.done and self.time >= self.timeout_s - 1e-9:
            self._finish("trajectory_error", "timeout: target not picked in time")

    def outcome(self) -> EpisodeOutcome:
        return EpisodeOutcome(
            category=self.category, done=self.done, time_s=self.done_time if self.done else self.time,
            detached=tuple(sorted(self.detach_times)), peak_target_force_n=self.peak_force,
            bruised=self.peak_force > self.bruise_force_n, collisions=dict(self.collisions),
            reason=self.reason, target_index=self.target)
