"""A scripted expert that picks the target the way a skilled teleoperator does.

It reads the simulator's privileged state (true berry poses, which berry is the target) —
never available to the policies it teaches — and plans in the tool's task space:

1. choose an approach heading: among headings the arm can reach, prefer ones whose path to
   the picking point keeps clear of the other berries and stems (a detour); when none is
   clear, take the least obstructed one and push through, as people do;
2. move to a pre-grasp point behind the picking point at its height, fingers open;
3. approach along the heading while tracking the (possibly swinging) picking point;
4. close the fingers on the stub above the calyx; pull back and down to detach; retreat.

Durations, the heading choice, pre-grasp distance and small waypoint offsets are drawn from
the episode's seed, so demonstrations vary as human ones do rather than replaying one path.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from robot.interface import Observation, make_action
from robot.kinematics import ScaraKinematics, wrap_angle
from robot.model import ScaraSpec

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ExpertConfig:
    """Tunable habits of the expert (lengths in metres, times in seconds)."""

    pregrasp_distance: tuple[float, float] = (0.06, 0.09)
    approach_overshoot: float = 0.004  # push the stub this far past the tool point
    clearance: float = 0.018  # wanted gap between the tool's path and other berries
    heading_span_deg: float = 80.0  # headings tried on each side of the base-to-target ray
    heading_samples: int = 33
    approach_opening: float = 0.026  # fingers open just enough for the stub, less to sweep
    move_speed: tuple[float, float] = (0.12, 0.17)  # m/s of the tool in free moves
    approach_speed: tuple[float, float] = (0.05, 0.08)
    close_time: tuple[float, float] = (0.45, 0.7)
    pull_distance: float = 0.01  # back along the heading while pulling
    pull_drop: float = 0.05  # down: the stem's tension line, away from berries in front
    pull_time: tuple[float, float] = (0.5, 0.8)
    retreat_distance: float = 0.06
    waypoint_noise: float = 0.003
    choice_temperature: float = 0.004  # softmax temperature over heading clearance (m)

    def __post_init__(self) -> None:
        if self.heading_samples < 1 or self.clearance <= 0:
            raise ValueError("heading_samples must be >= 1 and clearance positive")


def _min_jerk(s: float) -> float:
    s = min(1.0, max(0.0, s))
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


def _capsule_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances (N,) from points (N, 3) to the segment a-b."""
    ab = b - a
    t = np.clip((points - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1)


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = (float(v) for v in q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


class ScriptedExpert:
    """A :class:`robot.interface.Policy` with privileged access; ``done`` and ``info`` as others."""

    def __init__(self, privileged: Any, spec: ScaraSpec, seed: int = 0, control_hz: float = 30.0,
                 config: ExpertConfig = ExpertConfig()) -> None:
        self.priv = privileged
        self.spec = spec
        self.kin = ScaraKinematics(spec)
        self.seed = seed
        self.dt = 1.0 / control_hz
        self.config = config
        self.reset()

    # ---- Policy ---------------------------------------------------------------------------
    def reset(self) -> None:
        self.rng = np.random.default_rng(self.seed + 7919)
        self.phase = "plan"
        self.done = False
        self.info: dict[str, Any] = {"reason": None}
        self._segments: list[dict[str, Any]] = []
        self._t = 0.0
        self._q_cmd: np.ndarray | None = None
        self._grip = self.config.approach_opening

    def act(self, obs: Observation) -> np.ndarray:
        if self._q_cmd is None:
            self._q_cmd = obs.qpos.copy()
        if self.phase == "plan":
            self._plan(obs)
        if self.phase == "hold" or not self._segments:
            self.done = self.done or self.phase == "hold"
            return make_action(self._q_cmd, self._grip)
        seg = self._segments[0]
        self._t += self.dt
        s = _min_jerk(self._t / seg["duration"])
        if seg["kind"] == "move":
            end = seg["end"]() if callable(seg["end"]) else seg["end"]
            p = seg["start"] + s * (end - seg["start"])
            yaw = seg["yaw0"] + s * wrap_angle(seg["yaw1"] - seg["yaw0"])
            q = self._ik(p, yaw)
            if q is not None:
                self._q_cmd = q
        elif seg["kind"] == "grip":
            self._grip = seg["g0"] + s * (seg["g1"] - seg["g0"])
        if self._t >= seg["duration"] + seg.get("dwell", 0.0):
            self._segments.pop(0)
            self._t = 0.0
            if self._segments:
                self._start_segment(obs)
            else:
                self.phase = "hold"
        return make_action(self._q_cmd, self._grip)

    # ---- planning -------------------------------------------------------------------------
    def _ik(self, p: np.ndarray, yaw: float) -> np.ndarray | None:
        sols = self.kin.ik(float(p[0]), float(p[1]), float(p[2]), float(yaw))
        if not sols:
            return None
        ref = self._q_cmd if self._q_cmd is not None else self.spec.home()
        return min(sols, key=lambda q: float(np.sum(np.abs(wrap_angle(q - ref)) * np.array([1, 1, 5, 0.3]))))

    def _obstacles(self) -> list[tuple[np.ndarray, np.ndarray, float]]:
        """Capsules (a, b, radius) to keep clear of: the other berries' fruit, stubs and stems."""
        caps = []
        for b in self.priv.berries():
            if b.index == self.priv.target_index or not b.attached:
                continue
            R = _quat_matrix(b.orientation)
            axis = R[:, 2]  # the berry's +z points up its stem
            half = max(0.0, 0.5 * float(b.height) - float(b.radius))
            c = np.asarray(b.position, dtype=float)
            caps.append((c - half * axis, c + half * axis, float(b.radius)))
            stub_top = np.asarray(b.stub_top, dtype=float)
            caps.append((c + (half + 0.5 * float(b.radius)) * axis, stub_top, 0.004))
            stem = self._stem_polyline(b.index, stub_top, np.asarray(b.stem_top, dtype=float))
            for a0, a1 in zip(stem[:-1], stem[1:]):
                caps.append((a0, a1, 0.0025))
        return caps

    def _stem_polyline(self, index: int, stub_top: np.ndarray, anchor: np.ndarray) -> list[np.ndarray]:
        """The peduncle's current shape if the simulator offers it, else a straight line."""
        points = getattr(self.priv, "stem_points", None)
        if callable(points):
            return [np.asarray(p, dtype=float) for p in points(index)]
        return [stub_top, anchor]

    def _gripper_points(self, opening: float) -> np.ndarray:
        """Sample points (N, 3) on the fingers and palm in the tool frame (x along the heading)."""
        s = self.spec
        tip = s.palm_length + s.finger_length - s.tcp_offset  # fingertips ahead of the tool point
        pts = []
        for x in np.linspace(s.palm_length - s.tcp_offset, tip, 4):
            for y in (opening / 2 + 0.003, -(opening / 2 + 0.003)):
                for z in (-0.008, 0.0, 0.008):
                    pts.append((x, y, z))
        for x in (-s.tcp_offset + 0.01, s.palm_length - s.tcp_offset):
            for y in np.linspace(-0.025, 0.025, 5):
                for z in (-0.012, 0.012):
                    pts.append((x, y, z))
        return np.array(pts)

    def _heading_cost(self, pick: np.ndarray, yaw: float, d_pre: float) -> float | None:
        """Smallest clearance of the gripper swept along the approach (None if unreachable)."""
        cfg = self.config
        h = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        pre = pick - d_pre * h
        if self._ik(pre, yaw) is None or self._ik(pick + cfg.approach_overshoot * h, yaw) is None:
            return None
        caps = self._obstacles()
        if not caps:
            return math.inf
        lateral = np.array([-h[1], h[0], 0.0])
        R = np.column_stack([h, lateral, [0.0, 0.0, 1.0]])
        local = self._gripper_points(cfg.approach_opening) @ R.T
        path = pick[None, :] + np.linspace(-d_pre, cfg.approach_overshoot, 12)[:, None] * h[None, :]
        pts = (path[:, None, :] + local[None, :, :]).reshape(-1, 3)
        worst = math.inf
        for a, b, radius in caps:
            worst = min(worst, float(_capsule_distance(pts, a, b).min()) - radius - 0.003)
        return worst

    def _plan(self, obs: Observation) -> None:
        cfg = self.config
        target = self.priv.berries()[self.priv.target_index]
        pick = np.asarray(target.picking_point, dtype=float)
        start = self.kin.fk(obs.qpos, check_limits=False)
        p0, yaw0 = start[:3], float(start[5])
        ray = math.atan2(pick[1], pick[0])
        d_pre = float(self.rng.uniform(*cfg.pregrasp_distance))
        span = math.radians(cfg.heading_span_deg)
        candidates = []
        for yaw in ray + np.linspace(-span, span, cfg.heading_samples):
            clear = self._heading_cost(pick, float(yaw), d_pre)
            if clear is not None:
                candidates.append((float(yaw), clear))
        if not candidates:
            self.phase = "hold"
            self.info["reason"] = "no reachable approach heading"
            log.warning("expert: no reachable approach to the picking point %s", pick.round(3))
            return
        yaws = np.array([c[0] for c in candidates])
        clear = np.array([min(c[1], cfg.clearance) for c in candidates])
        # Prefer clear headings, then headings close to the current one (people rotate little).
        score = clear / cfg.choice_temperature - 0.8 * np.abs(wrap_angle(yaws - yaw0))
        prob = np.exp(score - score.max())
        prob /= prob.sum()
        k = int(self.rng.choice(len(yaws), p=prob))
        yaw = float(yaws[k])
        h = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        self.info.update({"heading": yaw, "clearance": float(candidates[k][1]), "pregrasp_distance": d_pre,
                          "pushed": bool(candidates[k][1] < cfg.clearance)})

        noise = lambda: self.rng.normal(0.0, cfg.waypoint_noise, 3) * np.array([1, 1, 0.5])  # noqa: E731
        pre = pick - d_pre * h + noise()
        # Detour: back off and move to the pick height first when starting close to the plant.
        via = pre - 0.04 * h + noise()
        via[2] = pick[2]
        speed = float(self.rng.uniform(*cfg.move_speed))
        approach_speed = float(self.rng.uniform(*cfg.approach_speed))

        def live_grasp() -> np.ndarray:
            # Track the picking point while approaching: a pushed stem swings.
            b = self.priv.berries()[self.priv.target_index]
            return np.asarray(b.picking_point, dtype=float) + cfg.approach_overshoot * h

        segs: list[dict[str, Any]] = []
        for end in (via, pre):
            dist = float(np.linalg.norm(end - (segs[-1]["end"] if segs else p0)))
            segs.append({"kind": "move", "end": end, "yaw1": yaw, "duration": max(0.4, dist / speed)})
        segs.append({"kind": "move", "end": live_grasp, "yaw1": yaw,
                     "duration": max(0.5, (d_pre + cfg.approach_overshoot) / approach_speed),
                     "dwell": float(self.rng.uniform(0.05, 0.2))})
        segs.append({"kind": "grip", "g1": 0.0, "duration": float(self.rng.uniform(*cfg.close_time)), "dwell": 0.15})
        pull_end = lambda: self._current_tcp() - cfg.pull_distance * h - np.array([0, 0, cfg.pull_drop])  # noqa: E731
        segs.append({"kind": "move", "end": pull_end, "yaw1": yaw, "duration": float(self.rng.uniform(*cfg.pull_time))})
        segs.append({"kind": "move", "end": lambda: self._current_tcp() - cfg.retreat_distance * h, "yaw1": yaw,
                     "duration": 0.6})
        self._segments = segs
        self.phase = "execute"
        self._obs_for_start = obs
        self._start_segment(obs)

    def _current_tcp(self) -> np.ndarray:
        return self.kin.fk(self._q_cmd, check_limits=False)[:3]

    def _start_segment(self, obs: Observation) -> None:
        seg = self._segments[0]
        if seg["kind"] == "move":
            pose = self.kin.fk(self._q_cmd, check_limits=False)
            seg["start"] = pose[:3].copy()
            seg["yaw0"] = float(pose[5])
            if callable(seg["end"]) and seg["end"].__name__ == "<lambda>":
                seg["end"] = seg["end"]()  # pull and retreat: fixed once they start
        else:
            seg["g0"] = self._grip
        self.info["phase"] = seg["kind"]
