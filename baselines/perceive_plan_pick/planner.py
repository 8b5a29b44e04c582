"""Joint-space motion planning with OMPL, IK goals, and time parameterisation into a Plan.

The planner knows nothing about the simulator or perception (the pybullet-planning lesson):
it receives a start, goal configurations, joint bounds and an ``is_valid(q) -> bool``
callable, and returns a :class:`Plan`, a plain data object (waypoints and their times) that
the policy samples at its control rate.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from robot.kinematics import ScaraKinematics, wrap_angle
from robot.model import JOINT_DIM
from robot.validate import check_fields

log = logging.getLogger(__name__)

Validity = Callable[[np.ndarray], bool]

# PRM is left out: its roadmap thread calls the Python validity checker off the main thread
# and deadlocks with these bindings (checked with ompl 2.0.1).
PLANNER_NAMES: tuple[str, ...] = ("RRTConnect", "RRT", "RRTstar", "KPIECE1", "BKPIECE1",
                                  "LBKPIECE1", "InformedRRTstar", "AORRTC")
# Planners that only call the two-state checkMotion(s1, s2); they can use a batched Python
# motion validator. The others need checkMotion's "last valid state" form and use OMPL's own
# discrete validator over the per-state checker.
_BATCH_MOTION_PLANNERS = frozenset({"RRTConnect", "RRT", "RRTstar", "InformedRRTstar"})


SIMPLIFIERS: tuple[str, ...] = ("shortcut", "ompl")


class PlanningError(RuntimeError):
    """Planning failed; ``reason`` is a short machine-readable name (e.g. ``no_plan``)."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(f"{reason}: {message}")
        self.reason = reason


@dataclass(frozen=True)
class PlannerConfig:
    """Settings of the joint-space planner and the time parameterisation.

    ``resolution``: largest joint step (rad or m) between collision checks along a motion.
    ``velocity_scale``/``accel_scale``: fractions of the joint velocity limits and the
    acceleration (``accel_scale`` × velocity limit per second) used by the trajectory.
    """

    planner: str = "RRTConnect"
    time_limit_s: float = 1.0
    simplify: bool = True
    simplifier: str = "shortcut"  # "shortcut" (batched, bounded) or "ompl" (OMPL's simplifyMax)
    shortcut_attempts: int = 12  # random shortcut tries of the "shortcut" simplifier (12: measured, 24 no shorter)
    resolution: float = 0.01
    range: float = 0.6  # planner step size in joint space (rad or m); 0 = OMPL's default
    velocity_scale: float = 0.7
    accel_scale: float = 3.0
    seed: int = 0

    def __post_init__(self) -> None:
        check_fields(self)
        if self.planner not in PLANNER_NAMES:
            raise ValueError(f"unknown planner {self.planner!r}; known: {PLANNER_NAMES}")
        for name in ("time_limit_s", "resolution", "velocity_scale", "accel_scale"):
            if not getattr(self, name) > 0:
                raise ValueError(f"PlannerConfig.{name} must be positive")
        if self.velocity_scale > 1.0:
            raise ValueError("velocity_scale must be at most 1 (the joint limits)")
        if self.range < 0:
            raise ValueError("range must be >= 0")
        if self.simplifier not in SIMPLIFIERS:
            raise ValueError(f"unknown simplifier {self.simplifier!r}; known: {SIMPLIFIERS}")
        if self.shortcut_attempts < 0:
            raise ValueError("shortcut_attempts must be >= 0")


@dataclass(frozen=True, eq=False)
class Plan:
    """A time-parameterised joint path: straight segments between ``waypoints``.

    Each segment follows a trapezoidal speed profile along its straight line and stops at its
    end (no corner cutting, so the executed path is exactly the checked one). ``times[i]`` is
    when waypoint ``i`` is reached; ``gripper`` is the opening held along the motion.
    """

    waypoints: np.ndarray
    times: np.ndarray
    gripper: float
    seg_rate: np.ndarray = field(repr=False)  # peak rate of the segment parameter (1/s)
    seg_accel: np.ndarray = field(repr=False)  # its acceleration (1/s^2)
    label: str = ""
    planning_time_s: float = 0.0
    planner: str = ""

    def __post_init__(self) -> None:
        w = np.asarray(self.waypoints, dtype=np.float64)
        t = np.asarray(self.times, dtype=np.float64)
        if w.ndim != 2 or w.shape[1] != JOINT_DIM or len(w) < 1:
            raise ValueError(f"waypoints must have shape (N, {JOINT_DIM}), got {w.shape}")
        if t.shape != (len(w),) or np.any(np.diff(t) < 0) or t[0] != 0:
            raise ValueError("times must start at 0 and not decrease, one per waypoint")
        object.__setattr__(self, "waypoints", w)
        object.__setattr__(self, "times", t)

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    @property
    def goal(self) -> np.ndarray:
        return self.waypoints[-1].copy()

    def sample(self, t: float) -> np.ndarray:
        """Joint position at time ``t`` (clamped to the plan's span)."""
        if t <= 0 or len(self.waypoints) == 1:
            return self.waypoints[0].copy()
        if t >= self.times[-1]:
            return self.waypoints[-1].copy()
        i = int(np.searchsorted(self.times, t, side="right") - 1)
        tau = t - self.times[i]
        s = _trapezoid_position(tau, float(self.seg_rate[i]), float(self.seg_accel[i]))
        return self.waypoints[i] + s * (self.waypoints[i + 1] - self.waypoints[i])

    def dense(self, dt: float) -> np.ndarray:
        n = max(1, math.ceil(self.duration / dt))
        return np.array([self.sample(k * dt) for k in range(n + 1)])


def _trapezoid_time(rate: float, accel: float) -> float:
    """Time to traverse s in [0, 1] from rest to rest with peak rate and acceleration."""
    if rate * rate / accel >= 1.0:  # triangular profile
        return 2.0 * math.sqrt(1.0 / accel)
    return 1.0 / rate + rate / accel


def _trapezoid_position(tau: float, rate: float, accel: float) -> float:
    if math.isinf(accel):  # constant-rate segment (dense Cartesian paths)
        return min(1.0, tau * rate)
    if rate * rate / accel >= 1.0:
        half = math.sqrt(1.0 / accel)
        if tau <= half:
            return 0.5 * accel * tau * tau
        r = max(0.0, 2.0 * half - tau)
        return 1.0 - 0.5 * accel * r * r
    ta = rate / accel
    total = 1.0 / rate + ta
    if tau <= ta:
        return 0.5 * accel * tau * tau
    if tau >= total - ta:
        r = max(0.0, total - tau)
        return 1.0 - 0.5 * accel * r * r
    return 0.5 * accel * ta * ta + rate * (tau - ta)


def time_parameterize(waypoints: np.ndarray, velocity: np.ndarray, config: PlannerConfig = PlannerConfig(),
                      gripper: float = 0.0, label: str = "", planning_time_s: float = 0.0,
                      planner: str = "", stop_at_waypoints: bool = True,
                      segment_min_time: np.ndarray | None = None) -> Plan:
    """Time a piecewise-linear joint path within ``velocity_scale`` of the velocity limits.

    ``stop_at_waypoints``: each segment gets a rest-to-rest trapezoidal profile (for the few
    corners of a planned path). Otherwise every segment runs at a constant rate, for dense
    Cartesian lines; ``segment_min_time`` then slows segments down (e.g. a tool speed).
    """
    w = np.asarray(waypoints, dtype=np.float64)
    if w.ndim != 2 or w.shape[1] != JOINT_DIM:
        raise ValueError(f"waypoints must have shape (N, {JOINT_DIM}), got {w.shape}")
    if not np.all(np.isfinite(w)):
        raise ValueError("waypoints must be finite")
    # Drop repeated waypoints (zero-length segments).
    keep = [0] + [i for i in range(1, len(w)) if np.max(np.abs(w[i] - w[i - 1])) > 1e-12]
    w = w[keep]
    vmax = np.asarray(velocity, dtype=np.float64) * config.velocity_scale
    amax = vmax * config.accel_scale / config.velocity_scale
    if segment_min_time is not None:
        segment_min_time = np.asarray(segment_min_time, dtype=np.float64)[[k - 1 for k in keep[1:]]]
    times = [0.0]
    rates, accels = [], []
    for i in range(len(w) - 1):
        d = np.abs(w[i + 1] - w[i])
        moving = d > 1e-12
        rate = float(np.min(vmax[moving] / d[moving]))
        if stop_at_waypoints:
            accel = float(np.min(amax[moving] / d[moving]))
            duration = _trapezoid_time(rate, accel)
        else:
            if segment_min_time is not None:
                rate = min(rate, 1.0 / max(float(segment_min_time[i]), 1e-9))
            accel = math.inf
            duration = 1.0 / rate
        rates.append(rate)
        accels.append(accel)
        times.append(times[-1] + duration)
    return Plan(waypoints=w, times=np.array(times), gripper=float(gripper), seg_rate=np.array(rates),
                seg_accel=np.array(accels), label=label, planning_time_s=planning_time_s, planner=planner)


def _make_planner(name: str, si: object) -> object:
    from ompl import geometric as og

    return getattr(og, name)(si)


def plan_joint_motion(start: np.ndarray, goals: Sequence[np.ndarray], is_valid: Validity,
                      lower: np.ndarray, upper: np.ndarray, config: PlannerConfig = PlannerConfig(),
                      segment_valid: Callable[[np.ndarray, np.ndarray], bool] | None = None,
                      seed: int | None = None,
                      segments_valid: Callable[[list[tuple[np.ndarray, np.ndarray]]], np.ndarray] | None = None,
                      ) -> tuple[np.ndarray, float]:
    """Plan a collision-free joint path from ``start`` to any of ``goals`` with OMPL.

    Returns ``(waypoints (N, 4), planning_time_s)``. Tries the direct segment first (most
    picks in free space need no search). ``segment_valid(q0, q1)`` re-checks the simplified
    path densely (defaults to checking at ``config.resolution``). Raises
    :class:`PlanningError` with reason ``start_invalid``, ``no_valid_goal`` or ``no_plan``.
    """
    from ompl import base as ob
    from ompl import geometric as og

    t0 = time.perf_counter()
    start = np.asarray(start, dtype=np.float64)
    lower = np.asarray(lower, dtype=np.float64)
    upper = np.asarray(upper, dtype=np.float64)
    if segment_valid is None:
        def segment_valid(a: np.ndarray, b: np.ndarray) -> bool:
            return _segment_ok(a, b, is_valid, config.resolution)
    valid_goals = _valid_goals(start, goals, is_valid)
    for g in valid_goals:  # the straight joint-space segment, if free, is the best plan
        if segment_valid(start, g):
            return np.array([start, g]), time.perf_counter() - t0

    _seed_ompl(int(config.seed if seed is None else seed) + 1)  # OMPL needs a positive seed
    space = _joint_space(lower, upper)
    ss = og.SimpleSetup(space)
    buf = np.empty(JOINT_DIM)

    def checker(state: object) -> bool:
        buf[0], buf[1], buf[2], buf[3] = state[0], state[1], state[2], state[3]
        return bool(is_valid(buf))

    ss.setStateValidityChecker(checker)
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(config.resolution / space.getMaximumExtent())
    if config.planner in _BATCH_MOTION_PLANNERS:
        si.setMotionValidator(_make_motion_validator(si, segment_valid))
    s = space.allocState()
    for i in range(JOINT_DIM):
        s[i] = float(start[i])
    ss.setStartState(s)
    goal_states = ob.GoalStates(si)
    for g in valid_goals:
        st = space.allocState()
        for i in range(JOINT_DIM):
            st[i] = float(g[i])
        goal_states.addState(st)
    ss.setGoal(goal_states)
    planner = _make_planner(config.planner, si)
    if config.range > 0 and hasattr(planner, "setRange"):
        planner.setRange(config.range)
    ss.setPlanner(planner)
    ss.setup()
    ss.solve(config.time_limit_s)
    if not ss.haveExactSolutionPath():
        raise PlanningError("no_plan", f"{config.planner} found no path in {config.time_limit_s:g} s")
    path = _simplified(ss, config, segment_valid, seed, segments_valid)
    path[0] = start  # exact endpoints
    return path, time.perf_counter() - t0


def _valid_goals(start: np.ndarray, goals: Sequence[np.ndarray], is_valid: Validity) -> list[np.ndarray]:
    """The collision-free goals, nearest ``start`` first. Raises :class:`PlanningError`
    (``start_invalid``, ``no_valid_goal``)."""
    if not is_valid(start):
        raise PlanningError("start_invalid", f"start configuration {np.round(start, 4).tolist()} is in collision")
    valid_goals = [np.asarray(g, dtype=np.float64) for g in goals if is_valid(np.asarray(g, dtype=np.float64))]
    if not valid_goals:
        raise PlanningError("no_valid_goal", f"all {len(goals)} goal configurations are in collision")
    valid_goals.sort(key=lambda g: float(np.linalg.norm(g - start)))
    return valid_goals


def _seed_ompl(seed: int) -> None:
    """Seed OMPL's RNG (``seed`` > 0) without its log noise."""
    from ompl import util as ou

    prev = ou.getLogLevel()
    ou.setLogLevel(ou.LOG_NONE)  # setSeed logs a spurious error after the first plan
    ou.RNG.setSeed(seed)
    ou.setLogLevel(ou.LOG_WARN if prev != ou.LOG_NONE else prev)


def _joint_space(lower: np.ndarray, upper: np.ndarray) -> object:
    """OMPL's 4-D real vector space within the joint bounds."""
    from ompl import base as ob

    space = ob.RealVectorStateSpace(JOINT_DIM)
    bounds = ob.RealVectorBounds(JOINT_DIM)
    for i in range(JOINT_DIM):
        bounds.setLow(i, float(lower[i]))
        bounds.setHigh(i, float(upper[i]))
    space.setBounds(bounds)
    return space


def _simplified(ss: object, config: PlannerConfig, segment_valid: Callable[[np.ndarray, np.ndarray], bool],
                seed: int | None,
                segments_valid: Callable[[list[tuple[np.ndarray, np.ndarray]]], np.ndarray] | None) -> np.ndarray:
    """The solved path of ``ss`` (a SimpleSetup with an exact solution), simplified as ``config`` says."""
    raw = _path_array(ss.getSolutionPath())
    path = raw
    if config.simplify and config.simplifier == "ompl":
        # simplifyMax runs until no improvement, driven by OMPL's seeded RNG: unlike the
        # time-bounded simplifySolution it gives the same path for the same seed on a loaded machine.
        solution = ss.getSolutionPath()
        ss.getPathSimplifier().simplifyMax(solution)
        simplified = _path_array(solution)
        if all(segment_valid(simplified[i], simplified[i + 1]) for i in range(len(simplified) - 1)):
            path = simplified
        else:
            log.debug("simplified path failed the dense re-check; keeping the raw path")
    elif config.simplify:
        rng = np.random.default_rng(int(config.seed if seed is None else seed))
        path = shortcut_path(raw, segment_valid, config.shortcut_attempts, rng, segments_valid)
    return path


def _reduce_vertices(path: np.ndarray, segment_valid: Callable[[np.ndarray, np.ndarray], bool],
                     segments_valid: Callable[[list[tuple[np.ndarray, np.ndarray]]], np.ndarray] | None) -> np.ndarray:
    """Greedy string pulling: from each kept vertex, jump to the farthest vertex in straight sight.

    With ``segments_valid``, all candidate jumps from a vertex are checked in one batched
    call; otherwise one by one from the farthest, stopping at the first free one.
    """
    keep = [0]
    i, last = 0, len(path) - 1
    while i < last:
        if segments_valid is not None:
            cand = list(range(i + 2, last + 1))
            ok = segments_valid([(path[i], path[j]) for j in cand]) if cand else np.zeros(0, dtype=bool)
            i = max([j for j, v in zip(cand, ok) if v], default=i + 1)
        else:
            j = last
            while j > i + 1 and not segment_valid(path[i], path[j]):
                j -= 1
            i = j
        keep.append(i)
    return path[keep]


def _length(path: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))


def shortcut_path(path: np.ndarray, segment_valid: Callable[[np.ndarray, np.ndarray], bool], attempts: int,
                  rng: np.random.Generator,
                  segments_valid: Callable[[list[tuple[np.ndarray, np.ndarray]]], np.ndarray] | None = None) -> np.ndarray:
    """Shorten a valid joint path with few, batched segment checks (deterministic for a seed).

    Vertex reduction (each vertex joined to the farthest one in straight sight), then
    ``attempts`` random shortcuts between two points on different segments (kept when the
    straight connection is valid and the path gets shorter), then vertex reduction again.
    Every new segment of the result (a shortcut and the two pieces of segments it keeps) is
    checked; the others are the planner's own, already checked. ``segments_valid`` checks
    a list of segments at once (default: ``segment_valid`` on each).
    """
    def check_all(segs: list[tuple[np.ndarray, np.ndarray]]) -> bool:
        if segments_valid is not None:
            return bool(np.all(segments_valid(segs)))
        return all(segment_valid(a, b) for a, b in segs)

    path = _reduce_vertices(np.asarray(path, dtype=np.float64), segment_valid, segments_valid)
    for _ in range(attempts):
        if len(path) < 3:
            break
        i, j = sorted(int(k) for k in rng.choice(len(path) - 1, size=2, replace=False))
        ta, tb = rng.uniform(0.0, 1.0, size=2)
        a = path[i] + ta * (path[i + 1] - path[i])
        b = path[j] + tb * (path[j + 1] - path[j])
        old = _length(np.vstack([a, path[i + 1:j + 1], b]))
        # the shortcut and the kept pieces of its two segments, at their own samples
        if float(np.linalg.norm(b - a)) < old - 1e-9 and check_all([(a, b), (path[i], a), (b, path[j + 1])]):
            path = np.vstack([path[:i + 1], a[None], b[None], path[j + 1:]])
    path = _reduce_vertices(path, segment_valid, segments_valid)
    keep = [0] + [k for k in range(1, len(path)) if np.max(np.abs(path[k] - path[k - 1])) > 1e-12]
    return path[keep]


def _make_motion_validator(si: object, segment_valid: Callable[[np.ndarray, np.ndarray], bool]) -> object:
    """An OMPL MotionValidator that checks a whole straight motion in one (batched) call."""
    from ompl import base as ob

    class _BatchMotionValidator(ob.MotionValidator):
        def checkMotion(self, s1: object, s2: object, *rest: object) -> bool:
            if rest:
                raise NotImplementedError("checkMotion with lastValid is not supported")
            a = np.array([s1[0], s1[1], s1[2], s1[3]])
            b = np.array([s2[0], s2[1], s2[2], s2[3]])
            return bool(segment_valid(a, b))

    return _BatchMotionValidator(si)


def _path_array(path: object) -> np.ndarray:
    n = path.getStateCount()
    return np.array([[path.getState(i)[j] for j in range(JOINT_DIM)] for i in range(n)])


def _segment_ok(a: np.ndarray, b: np.ndarray, is_valid: Validity, step: float) -> bool:
    n = max(1, math.ceil(float(np.max(np.abs(b - a))) / step))
    return all(is_valid(a + (b - a) * (k / n)) for k in range(1, n + 1))


# ---- inverse kinematics goals -----------------------------------------------------------
def ik_goals(kin: ScaraKinematics, x: float, y: float, z: float, yaw: float,
             q_ref: np.ndarray | None = None, tol: float = 1e-6, refine_above: float = 1e-9) -> list[np.ndarray]:
    """Every IK solution of the tool pose, nearest to ``q_ref`` first.

    The closed-form branches (elbow left/right, wrist turns) are checked with Pinocchio's
    forward kinematics; a branch whose residual exceeds ``refine_above`` (e.g. near a limit or
    the workspace boundary) is refined by Pinocchio's damped least squares. A branch is kept
    only if it reaches the pose within ``tol`` (m and rad) inside the joint limits.
    """
    out: list[np.ndarray] = []
    target = np.array([x, y, z])

    def residual(q: np.ndarray) -> float:
        pose = kin.fk(q, check_limits=False)
        return max(float(np.max(np.abs(pose[:3] - target))), abs(float(wrap_angle(pose[5] - yaw))))

    for q in kin.ik(x, y, z, yaw):
        err = residual(q)
        if err > refine_above:
            try:
                q = kin.ik_dls([x, y, z, yaw], q0=q, tol=1e-10)
                err = residual(q)
            except ValueError:
                pass  # keep the closed-form value; the residual decides
        if err <= tol and kin.within_limits(q):
            out.append(np.asarray(q, dtype=np.float64))
    if q_ref is not None:
        q_ref = np.asarray(q_ref, dtype=np.float64)
        out.sort(key=lambda q: float(np.sum(np.abs(q - q_ref) / (kin.spec.joint_velocity))))
    return out


def cartesian_line(kin: ScaraKinematics, q_start: np.ndarray, target_xyz: np.ndarray, yaw: float,
                   step: float = 0.005) -> np.ndarray:
    """Joint waypoints that move the tool point straight to ``target_xyz`` at heading ``yaw``.

    Each Cartesian sample is solved in closed form (exact for the SCARA) on the IK branch
    nearest the previous joints, so the wrist does not flip mid-motion; the end point is
    refined by :func:`ik_goals`. Raises :class:`PlanningError` (``no_ik``) when a sample is
    unreachable.
    """
    q_start = np.asarray(q_start, dtype=np.float64)
    p0 = kin.fk(q_start, check_limits=False)[:3]
    p1 = np.asarray(target_xyz, dtype=np.float64)
    n = max(1, math.ceil(float(np.linalg.norm(p1 - p0)) / step))
    qs = [q_start]
    for k in range(1, n + 1):
        p = p0 + (p1 - p0) * (k / n)
        sols = ik_goals(kin, *p, yaw, q_ref=qs[-1]) if k == n else kin.ik(*p, yaw)
        sols = sorted(sols, key=lambda q: float(np.sum(np.abs(q - qs[-1]))))
        if not sols:
            raise PlanningError("no_ik", f"no IK solution on the straight line at {np.round(p, 4).tolist()}")
        q = sols[0]
        if np.max(np.abs(q - qs[-1])) > 0.5:
            raise PlanningError("no_ik", "the straight line needs an IK branch switch")
        qs.append(q)
    return np.array(qs)


def tool_speed_plan(kin: ScaraKinematics, line: np.ndarray, speed: float, config: PlannerConfig,
                    gripper: float = 0.0, label: str = "") -> Plan:
    """Time a dense joint line (a Cartesian line or a primitive's path) so the tool point moves
    along it at no more than ``speed`` (m/s), without stopping at its waypoints."""
    p = np.array([kin.fk(q, check_limits=False)[:3] for q in line])
    seg_t = np.linalg.norm(np.diff(p, axis=0), axis=1) / speed
    return time_parameterize(line, kin.spec.joint_velocity, config, gripper=gripper, label=label,
                             stop_at_waypoints=False, segment_min_time=seg_t)
