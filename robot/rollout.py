"""The one episode loop of the project: observe, act, apply, until a stop rule says stop.

Every job that runs episodes (the comparison, learned and classical evaluation, demonstration
collection, teleoperation, benches, traces, deployment on the arm) calls :func:`rollout`. What
differs between them is named, not copied:

* **stop rules** (:class:`StopRule`): called before every step with the running
  :class:`Episode`; the first to return a reason ends the episode. Generic ones live here
  (:class:`MaxSteps`, :class:`WhenPolicyDone`, :class:`When`); the simulator's (the judge's
  verdict, a follow-through) in :mod:`sim.episode`.
* **hooks** (:class:`Hook`): told of the start, every applied step, every skipped step and the
  end (recorders, pictures, grasp diagnostics, traces, timing statistics).

A step that carries no action (a dropped camera frame, a policy past its watchdog, a refused
action on the real arm) is signalled by raising :class:`SkipStep` from ``observe``, ``act`` or
the policy; whoever raises it has already made the arm safe. The loop counts it, tells the
hooks and goes on; stop rules decide whether too many faults end the run.

Modelled on Gymnasium's ``terminated``/``truncated`` split and ManiSkill's evaluation: the judge
says what happened, the loop decides when to stop.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from robot.interface import Observation


class SkipStep(Exception):  # a signal, not an error
    """This control step carries no action; the raiser has already made the arm safe (e.g. held it)."""

    kind = "skip"


@dataclass
class Episode:
    """The running episode, as stop rules and hooks see it."""

    robot: Any
    policy: Any
    steps: int = 0  # control steps with an applied action
    skipped: int = 0  # control steps without one (SkipStep)
    policy_s: float = 0.0  # wall time inside policy.act
    started: float = field(default_factory=time.perf_counter)
    obs: Observation | None = None  # the latest observation
    action: np.ndarray | None = None  # the latest applied action
    stop_reason: str = ""
    last_policy_s: float = 0.0

    @property
    def wall_s(self) -> float:
        return time.perf_counter() - self.started

    @property
    def policy_done(self) -> bool:
        return bool(getattr(self.policy, "done", False))

    @property
    def policy_ms_per_step(self) -> float:
        return 1000.0 * self.policy_s / max(self.steps, 1)


class StopRule(Protocol):
    def __call__(self, episode: Episode) -> str | None:
        """A reason to stop now, or None to go on."""


class Hook:
    """Observer of an episode; override what you need."""

    def on_start(self, episode: Episode) -> None:
        pass

    def on_observe(self, episode: Episode, obs: Observation) -> None:
        """Right after ``obs`` was observed, before the policy acts on it (read camera frames here:
        a simulated observation's frames are only valid until the robot moves on)."""

    def on_step(self, episode: Episode, obs: Observation, action: np.ndarray) -> None:
        """After ``action`` (as applied by the robot) was applied to the observation ``obs``."""

    def on_skip(self, episode: Episode, skip: SkipStep) -> None:
        pass

    def on_end(self, episode: Episode) -> None:
        pass


def rollout(robot: Any, policy: Any, stop: Sequence[StopRule], hooks: Sequence[Hook] = (),
            reset: dict[str, Any] | None = None) -> Episode:
    """Run one episode of ``policy`` on ``robot`` until a rule in ``stop`` gives a reason.

    ``reset``: keyword arguments of ``robot.reset`` (e.g. ``seed``, ``state``); None continues
    from where the robot is. The policy is always reset. Hooks' ``on_end`` runs also when an
    exception ends the episode (a hardware fault), which then propagates.
    """
    if not stop:
        raise ValueError("rollout needs at least one stop rule")
    episode = Episode(robot=robot, policy=policy)
    if reset is not None:
        episode.obs = robot.reset(**reset)
    policy.reset()
    for h in hooks:
        h.on_start(episode)
    try:
        while not (reason := _first_reason(stop, episode)):
            _step(episode, hooks)
        episode.stop_reason = reason
    finally:
        for h in hooks:
            h.on_end(episode)
    return episode


def _first_reason(stop: Sequence[StopRule], episode: Episode) -> str | None:
    for rule in stop:
        reason = rule(episode)
        if reason:
            return reason
    return None


def _step(episode: Episode, hooks: Sequence[Hook]) -> None:
    robot, policy = episode.robot, episode.policy
    try:
        obs = robot.observe()  # the sim caches it per step: free right after reset or act
        episode.obs = obs
        for h in hooks:
            h.on_observe(episode, obs)
        t0 = time.perf_counter()
        action = policy.act(obs)
        episode.last_policy_s = time.perf_counter() - t0
        episode.policy_s += episode.last_policy_s
        applied = robot.act(action)
    except SkipStep as skip:
        episode.skipped += 1
        for h in hooks:
            h.on_skip(episode, skip)
        return
    episode.action = applied
    episode.steps += 1
    for h in hooks:
        h.on_step(episode, obs, applied)


# ---- generic stop rules ----------------------------------------------------------------------

@dataclass(frozen=True)
class MaxSteps:
    """Stop after ``n`` control steps, applied or skipped (a safety cap, or a run's length)."""

    n: int
    reason: str = "max steps"

    def __call__(self, episode: Episode) -> str | None:
        return self.reason if episode.steps + episode.skipped >= self.n else None


class WhenPolicyDone:
    """Stop ``grace_steps`` steps after the policy says it is done (finished or gave up).

    The policy keeps acting (holding) during the grace, so a judge still sees a berry in flight.
    ``unless()`` true pauses the count (e.g. while the judge's retention runs).
    """

    def __init__(self, grace_steps: int, unless: Callable[[], bool] | None = None,
                 reason: str = "policy done") -> None:
        self.grace_steps, self.unless, self.reason = int(grace_steps), unless, reason
        self._held = 0

    def __call__(self, episode: Episode) -> str | None:
        if not episode.policy_done or (self.unless is not None and self.unless()):
            return None
        if self._held >= self.grace_steps:
            return self.reason
        self._held += 1
        return None


@dataclass(frozen=True)
class When:
    """Stop when ``predicate()`` is true (an e-stop, a teleoperator's key)."""

    predicate: Callable[[], bool]
    reason: str

    def __call__(self, episode: Episode) -> str | None:
        return self.reason if self.predicate() else None
