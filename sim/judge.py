"""The episode judge: turns per-step facts (detachments, grasps, time) into one outcome.

The strict rules (documented in docs/states.md, with the paper's failure taxonomy):

* ``success``: the target is detached and, at the end of a **retention** phase of
  ``retention_s`` after its detachment (the policy keeps acting: it retreats), still
  **grasped**: both fingers touch it and the jaws are closed on it (opening no wider than its
  stub plus a margin). No other berry may detach before the retention ends.
* ``multi_pick``: the target and another berry detached, both in the gripper (or the other one
  came off through the grasp: in the gripper, detached within ``multi_pick_window_s`` of the target).
* ``misidentified``: another berry picked (grasped at the end of its own retention) while the
  target is still on its plant.
* ``trajectory_error``: everything else, with the reason: ``timeout``; ``collateral: berry k
  knocked off`` (a neighbour detached without being in the gripper, also when the target was
  picked); ``dropped on retreat`` (grasped, then lost before the retention ended or on the
  table or gutter); ``target detached but the jaws never closed on it``.

**The whole pick cycle.** A success at the end of the retention is the *retention verdict*; the
cycle goes on until the arm is **withdrawn** clear of the plant: every moving link of the arm at
least ``withdraw_clearance_m`` from every berry still on its plant and every stem (the world
measures it; leaves are not counted). Only then is the episode a ``success``; until then a
neighbour knocked off is ``trajectory_error`` with ``collateral on the retreat: berry k knocked
off`` (``multi_pick`` if it came off in the gripper), the target lost (on the table or gutter, or
not in the closed jaws when the arm is clear) ``dropped on the withdrawal``, and an arm still
within the clearance ``withdraw_cap_s`` after the retention verdict ``not withdrawn``. The
retention verdict (what the judge said when episodes stopped there) stays in every outcome
(``retention_category``, ``retention_reason``, ``retention_time_s``) for the audit. A back-end
that does not measure the clearance (``StepFacts.tool_clearance_m`` None) ends the cycle at the
retention verdict.

The verdict comes at the end of the cycle (a drop onto the table or gutter ends it early);
the timeout does not cut a retention or a withdrawal short. After its verdict the judge keeps observing until
the episode ends: detachments, the target leaving the jaws or dropping are listed in
``after_verdict``, so a follow-through (collection) or a longer run is never unseen. Peak
contact force (bruising) is recorded over the whole episode.

:class:`LegacyJudge` keeps the rules of the first judge (success the moment the target is
detached and loosely held, nothing observed afterwards), fed the same facts, so every episode
also carries the verdict the old judge would have given (``legacy_category``): the inflation
audit of the numbers measured under it.

The judge knows nothing about PyBullet: the world feeds it facts each control step.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

OUTCOMES: tuple[str, ...] = ("success", "misidentified", "multi_pick", "trajectory_error")
_EPS = 1e-9


@dataclass(frozen=True)
class JudgeConfig:
    """The judge's rules; built from :class:`sim.config.SimConfig`."""

    timeout_s: float = 20.0
    retention_s: float = 1.0
    multi_pick_window_s: float = 0.5
    bruise_force_n: float = 4.0
    legacy_drop_grace_s: float = 1.0  # the old judge's "unheld this long counts as dropped"
    withdraw_clearance_m: float = 0.02  # the arm is withdrawn when this far from every berry and stem
    withdraw_cap_s: float = 3.0  # after the retention verdict; an arm still in the plant then fails

    def __post_init__(self) -> None:
        if not (self.withdraw_clearance_m > 0 and self.withdraw_cap_s > 0):
            raise ValueError(f"withdraw_clearance_m and withdraw_cap_s must be positive, got "
                             f"{self.withdraw_clearance_m} and {self.withdraw_cap_s}")
        if self.retention_s < self.multi_pick_window_s:
            raise ValueError(f"retention_s ({self.retention_s}) must be at least multi_pick_window_s "
                             f"({self.multi_pick_window_s}): a multi-pick is decided within the retention")


@dataclass(frozen=True)
class StepFacts:
    """What the world saw at the end of one control step.

    ``grasped``: detached berries both fingers touch with the jaws closed (no wider than the
    stub plus the margin). ``in_gripper``: detached berries touching both fingers, or one finger
    with the stub between the jaws (the old judge's "held"; loose). ``target_dropped``: the
    detached target touches the table or gutter. ``tool_clearance_m``: the smallest gap between the
    arm and the plants (berries on their stems, every stem), measured once the target is off; None
    where the back-end does not measure it.
    """

    time_s: float
    grasped: frozenset[int] = frozenset()
    in_gripper: frozenset[int] = frozenset()
    target_dropped: bool = False
    tool_clearance_m: float | None = None


@dataclass(frozen=True)
class EpisodeOutcome:
    category: str
    done: bool
    time_s: float  # sim seconds until the verdict: the end of the pick cycle (or so far)
    detached: tuple[int, ...]
    peak_target_force_n: float
    bruised: bool
    collisions: dict[str, int] = field(default_factory=dict)  # contact onsets of the arm with each
    reason: str = ""
    target_index: int = 0
    pick_time_s: float | None = None  # when the target detached (the pick's cycle time)
    grasped: bool = False  # the jaws were closed on the detached target at some step
    collateral: tuple[int, ...] = ()  # other berries knocked off (detached, never in the gripper)
    after_verdict: tuple[str, ...] = ()  # what happened after the verdict (late drop, late detachment)
    legacy_category: str = "trajectory_error"  # the old judge's verdict on the same episode
    legacy_reason: str = ""
    # The verdict at the end of the retention, where episodes used to stop (the whole cycle's audit).
    retention_category: str = "trajectory_error"
    retention_reason: str = ""
    retention_time_s: float | None = None
    withdrawn_time_s: float | None = None  # when the arm was clear of the plant, the target held
    clearance_m: float | None = None  # the arm's gap to the plants at the last measured step

    def __post_init__(self) -> None:
        for c in (self.category, self.legacy_category, self.retention_category):
            if c not in OUTCOMES:
                raise ValueError(f"unknown outcome category {c!r}; known: {OUTCOMES}")

    @property
    def clean(self) -> bool:
        """A success with nothing going wrong after the verdict (a demonstration worth keeping)."""
        return self.category == "success" and not self.after_verdict

    def to_dict(self) -> dict[str, Any]:
        return {"category": self.category, "done": self.done, "time_s": self.time_s,
                "detached": list(self.detached), "peak_target_force_n": self.peak_target_force_n,
                "bruised": self.bruised, "collisions": dict(self.collisions), "reason": self.reason,
                "target_index": self.target_index, "pick_time_s": self.pick_time_s, "grasped": self.grasped,
                "collateral": list(self.collateral), "after_verdict": list(self.after_verdict),
                "legacy_category": self.legacy_category, "legacy_reason": self.legacy_reason,
                "retention_category": self.retention_category, "retention_reason": self.retention_reason,
                "retention_time_s": self.retention_time_s, "withdrawn_time_s": self.withdrawn_time_s,
                "clearance_m": self.clearance_m}


class LegacyJudge:
    """The first judge's rules (success at the first step the target is detached and loosely held)."""

    def __init__(self, target: int, config: JudgeConfig) -> None:
        self.target, self.config = target, config
        self.category, self.reason, self.done = "trajectory_error", "in progress", False

    def update(self, time_s: float, detach_times: dict[int, float], in_gripper: frozenset[int],
               target_dropped: bool) -> None:
        if self.done:
            return
        cfg, det = self.config, detach_times
        others = sorted(k for k in det if k != self.target)
        if self.target in det:
            if others:
                self._finish("multi_pick", f"target and berries {others} detached")
            elif self.target in in_gripper:
                self._finish("success", "target detached and held")
            elif target_dropped:
                self._finish("trajectory_error", "target detached and dropped")
            elif time_s - det[self.target] >= cfg.legacy_drop_grace_s:
                self._finish("trajectory_error", "target detached but not held")
        elif others and time_s - min(det[k] for k in others) >= cfg.multi_pick_window_s:
            held = [k for k in others if k in in_gripper]
            if held:
                self._finish("misidentified", f"berry {held[0]} picked instead of the target")
            else:
                self._finish("trajectory_error", f"berries {others} knocked off")
        if not self.done and time_s >= cfg.timeout_s - _EPS:
            self._finish("trajectory_error", "timeout: target not picked in time")

    def _finish(self, category: str, reason: str) -> None:
        self.category, self.reason, self.done = category, reason, True


class Judge:
    """Stateful strict judge of one episode (rules in the module docstring)."""

    def __init__(self, target: int, config: JudgeConfig = JudgeConfig(),  # frozen, so one shared default is safe
                 collision_kinds: tuple[str, ...] = ("gutter", "table")) -> None:
        self.target = target
        self.config = config
        self.legacy = LegacyJudge(target, config)
        self.detach_times: dict[int, float] = {}
        self.peak_force = 0.0
        self.collisions = {k: 0 for k in collision_kinds}
        self._in_contact = {k: False for k in collision_kinds}
        self.time = 0.0
        self.category = "trajectory_error"
        self.reason = "in progress"
        self.done = False
        self.done_time = 0.0
        self._target_grasped = False
        self._ever_in_gripper: set[int] = set()
        self._last_in_gripper: frozenset[int] = frozenset()
        self._after: list[str] = []
        self.retention: tuple[str, str, float] | None = None  # (category, reason, time) at the retention's end
        self._clearance: float | None = None

    @property
    def pending(self) -> bool:
        """A detachment awaits its verdict (the retention or the withdrawal is running)."""
        return not self.done and bool(self.detach_times)

    @property
    def withdrawing(self) -> bool:
        """The retention ended in a success and the arm is not yet clear of the plant."""
        return not self.done and self.retention is not None

    def record_force(self, force_n: float) -> None:
        self.peak_force = max(self.peak_force, float(force_n))

    def record_contacts(self, touching: dict[str, bool]) -> None:
        """Count onsets of contact (per control step) of the arm with the named static parts."""
        for k, now in touching.items():
            if now and not self._in_contact.get(k, False):
                self.collisions[k] = self.collisions.get(k, 0) + 1
            self._in_contact[k] = now

    def record_detach(self, index: int, time_s: float) -> None:
        if index in self.detach_times:
            return
        self.detach_times[index] = float(time_s)
        if self.done:
            self._note_after(f"berry {index} detached at {time_s:.2f} s, after the verdict")

    def _note_after(self, event: str) -> None:
        if event not in self._after:
            self._after.append(event)

    def _finish(self, category: str, reason: str) -> None:
        self.category, self.reason, self.done, self.done_time = category, reason, True, self.time
        if self.retention is None:  # decided within the retention: the retention verdict is the same
            self.retention = (category, reason, self.time)

    def update(self, facts: StepFacts) -> None:
        """Judge the state at the end of a control step."""
        self.time = t = float(facts.time_s)
        self.legacy.update(t, self.detach_times, facts.in_gripper, facts.target_dropped)
        self._ever_in_gripper |= facts.in_gripper
        if not self.done:
            self._last_in_gripper = facts.in_gripper
        if self.target in facts.grasped:
            self._target_grasped = True
        if facts.tool_clearance_m is not None:
            self._clearance = float(facts.tool_clearance_m)
        if self.done:
            self._observe_after_verdict(facts)
            return
        if self.withdrawing:
            self._judge_withdrawal(facts)
            return
        det, cfg = self.detach_times, self.config
        others = sorted(k for k in det if k != self.target)
        if self.target in det:
            if facts.target_dropped:
                self._finish("trajectory_error", "dropped on retreat" if self._target_grasped
                             else "target dropped before the jaws closed on it")
            elif t - det[self.target] >= cfg.retention_s - _EPS:
                self._verdict_after_retention(facts, others)
        elif others and t - min(det[k] for k in others) >= cfg.retention_s - _EPS:
            picked = [k for k in others if k in facts.grasped]
            if picked:
                self._finish("misidentified", f"berry {picked[0]} picked instead of the target")
            else:
                self._finish("trajectory_error", f"collateral: {_berries(others)} knocked off")
        if not self.done and not self.pending and t >= cfg.timeout_s - _EPS:
            self._finish("trajectory_error", "timeout: target not picked in time")

    def _verdict_after_retention(self, facts: StepFacts, others: list[int]) -> None:
        along = [k for k in others if self._along(k)]
        knocked = [k for k in others if k not in along]
        if along:
            self._finish("multi_pick", f"target and {_berries(along)} picked together")
        elif knocked:
            self._finish("trajectory_error", f"collateral: {_berries(knocked)} knocked off")
        elif self.target in facts.grasped:
            self.retention = ("success", "target picked and held through the retention", self.time)
            if facts.tool_clearance_m is None:  # a back-end without the measurement: the cycle ends here
                self._finish("success", "target picked and held through the retention")
            else:
                self._judge_withdrawal(facts)
        elif self._target_grasped:
            self._finish("trajectory_error", "dropped on retreat")
        else:
            self._finish("trajectory_error", "target detached but the jaws never closed on it")

    def _judge_withdrawal(self, facts: StepFacts) -> None:
        """After a retention success: wait for the arm to clear the plant, the target still held."""
        assert self.retention is not None
        cfg, t_ret = self.config, self.retention[2]
        late = sorted(k for k, t in self.detach_times.items() if k != self.target and t > t_ret + _EPS)
        along = [k for k in late if k in facts.in_gripper]
        if along:
            self._finish("multi_pick", f"target and {_berries(along)} picked together on the retreat")
        elif late:
            self._finish("trajectory_error", f"collateral on the retreat: {_berries(late)} knocked off")
        elif facts.target_dropped:
            self._finish("trajectory_error", "dropped on the withdrawal")
        elif facts.tool_clearance_m is not None and facts.tool_clearance_m >= cfg.withdraw_clearance_m - _EPS:
            if self.target in facts.grasped:
                self._finish("success", "target picked, held and the arm withdrawn clear of the plant")
            else:
                self._finish("trajectory_error", "dropped on the withdrawal")
        elif self.time - t_ret >= cfg.withdraw_cap_s - _EPS:
            gap = "unmeasured" if facts.tool_clearance_m is None else f"{100 * facts.tool_clearance_m:.1f} cm"
            self._finish("trajectory_error", f"not withdrawn: the arm still in the plant {cfg.withdraw_cap_s:g} s "
                                             f"after the retention (gap {gap})")

    def _observe_after_verdict(self, facts: StepFacts) -> None:
        if self.category != "success":
            return
        if facts.target_dropped:
            self._note_after("target dropped after the verdict")
        elif self.target not in facts.grasped:
            self._note_after("target left the jaws after the verdict")

    def _along(self, k: int) -> bool:
        """Whether berry ``k`` (detached) came off in the gripper: in it at the verdict, or in it at some
        step and, if the target came off too, within the multi-pick window of the target."""
        if k in self._last_in_gripper:
            return True
        t_pick = self.detach_times.get(self.target)
        return k in self._ever_in_gripper and (
            t_pick is None or abs(self.detach_times[k] - t_pick) <= self.config.multi_pick_window_s + _EPS)

    def collateral(self) -> tuple[int, ...]:
        """Other berries knocked off (detached, not in the gripper) up to the verdict or so far."""
        last = self.done_time if self.done else float("inf")
        return tuple(sorted(k for k, t in self.detach_times.items()
                            if k != self.target and t <= last + _EPS and not self._along(k)))

    def outcome(self) -> EpisodeOutcome:
        return EpisodeOutcome(
            category=self.category, done=self.done, time_s=self.done_time if self.done else self.time,
            detached=tuple(sorted(self.detach_times)), peak_target_force_n=self.peak_force,
            bruised=self.peak_force > self.config.bruise_force_n, collisions=dict(self.collisions),
            reason=self.reason, target_index=self.target, pick_time_s=self.detach_times.get(self.target),
            grasped=self._target_grasped, collateral=self.collateral(), after_verdict=tuple(self._after),
            legacy_category=self.legacy.category, legacy_reason=self.legacy.reason,
            retention_category=self.retention[0] if self.retention else "trajectory_error",
            retention_reason=self.retention[1] if self.retention else "",
            retention_time_s=self.retention[2] if self.retention else None,
            withdrawn_time_s=self.done_time if self.category == "success" and self._clearance is not None else None,
            clearance_m=self._clearance)


def _berries(indices: list[int]) -> str:
    return f"berry {indices[0]}" if len(indices) == 1 else f"berries {indices}"
