"""Obstacle-separation primitives (after Xiong et al. 2020): tool paths that move what blocks a pick.

Each primitive is a pure function of the perceived geometry (picking point, approach heading,
the blocking object) that returns :class:`ToolPath` — straight tool-point segments at a fixed
heading with a gripper opening per segment; :func:`joint_path` turns one into joint waypoints
with the SCARA's closed-form IK. Which primitive to use, and whether its motion is collision
free, is the policy's decision (``policy.py``); nothing here reads a simulator.

* :func:`push_down` — *stems across the jaws*: come in above the finger band with the jaws
  open and descend onto the stub; the open fingers press crossing stems (or a leaf blade)
  below the band, where they stay while the jaws close.
* :func:`push_aside` — *a berry in the approach corridor*: with the jaws closed, come in beside
  the blocking berry and sweep it sideways out of the corridor, open the jaws and go on to the
  stub with the hand where the berry hung (it springs back against the hand's outer side).
* :func:`drag_target` — *a target wedged against a neighbour*: capture the stub loosely
  (jaws wider than the stub, narrower than the fruit) and drag it away from the neighbour
  before the jaws close, so that closing and pulling do not squeeze the neighbour.

:func:`points_in_jaws` counts perceived points inside the closing jaws at a grasp pose, the
cue the policy uses to see stems or another fruit's stub that a straight approach would trap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from baselines.perceive_plan_pick.planner import cartesian_line
from robot.kinematics import ScaraKinematics
from robot.model import DEFAULT_SPEC, ScaraSpec
from robot.validate import check_fields

PRIMITIVES: tuple[str, ...] = ("straight", "push_down", "push_aside", "drag_target")


@dataclass(frozen=True)
class PrimitiveConfig:
    """Sizes of the separation moves (metres)."""

    push_down_lift: float = 0.028  # the hand comes in this far above the grasp, then descends
    push_aside_clearance: float = 0.006  # gap between the closed hand and the berry before the sweep
    push_aside_overtravel: float = 0.012  # the sweep ends this far past the berry's far side
    hand_half_width: float = 0.012  # half the closed fingers' width across the heading
    drag_distance: float = 0.02  # the captured stub is dragged this far from the neighbour
    drag_opening: float = 0.012  # jaws while dragging: wider than the stub, narrower than fruit
    drag_backoff: float = 0.004  # the drag pulls slightly back along the heading too

    def __post_init__(self) -> None:
        check_fields(self)
        for name in ("push_down_lift", "push_aside_overtravel", "hand_half_width", "drag_distance", "drag_opening"):
            if not getattr(self, name) > 0:
                raise ValueError(f"PrimitiveConfig.{name} must be positive")


@dataclass(frozen=True, eq=False)
class ToolPath:
    """Tool-point waypoints at one heading: segment k runs from points[k] to points[k+1] with
    the jaws at ``openings[k]``. ``grasp_index``: the waypoint where the jaws close."""

    name: str
    points: np.ndarray  # (N, 3)
    yaw: float
    openings: tuple[float, ...]  # N - 1
    grasp_index: int

    def __post_init__(self) -> None:
        if len(self.points) < 2 or len(self.openings) != len(self.points) - 1:
            raise ValueError("a tool path needs N >= 2 points and N - 1 openings")
        if not 0 < self.grasp_index < len(self.points):
            raise ValueError("grasp_index must name a waypoint after the start")

    @property
    def heading(self) -> np.ndarray:
        return np.array([math.cos(self.yaw), math.sin(self.yaw), 0.0])


def _lateral(yaw: float) -> np.ndarray:
    """Unit vector to the left of the heading."""
    return np.array([-math.sin(yaw), math.cos(yaw), 0.0])


def push_down(grasp: np.ndarray, yaw: float, pregrasp_distance: float, opening: float,
              config: PrimitiveConfig = PrimitiveConfig(), stub_depth: float = 0.0) -> ToolPath:
    """Pre-grasp above the finger band -> over the stub -> straight down -> (on to the grasp).

    ``stub_depth``: how far past the stub the grasp lies along the heading (the approach's
    overshoot). The hand moves over the stub only that far short of the grasp, descends there and
    slides the rest at the grasp height: carried on above, the palm would push the peduncle nearer
    its anchor and swing the fruit away by more than the push (development base 50000, State 3).
    """
    g = np.asarray(grasp, dtype=float)
    up = np.array([0.0, 0.0, config.push_down_lift])
    h = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    over = g - max(0.0, stub_depth) * h
    pts = np.array([over + up - pregrasp_distance * h, over + up, over] + ([g] if stub_depth > 0 else []))
    return ToolPath("push_down", pts, float(yaw), (opening,) * (len(pts) - 1), grasp_index=len(pts) - 1)


def push_aside(grasp: np.ndarray, yaw: float, pregrasp_distance: float, opening: float,
               blocker_centre: np.ndarray, blocker_radius: float, direction: float,
               config: PrimitiveConfig = PrimitiveConfig()) -> ToolPath:
    """Closed hand beside the blocker -> sweep it ``direction`` (+1 left, -1 right of the heading)
    out of the corridor -> open -> on to the stub.

    The sweep runs at the grasp height with the tool point level with the blocker along the
    heading, so the fingers (not the palm) meet it.
    """
    g = np.asarray(grasp, dtype=float)
    c = np.asarray(blocker_centre, dtype=float)
    h = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    lat = _lateral(yaw) * float(np.sign(direction) or 1.0)
    along = float((c - g) @ h)  # negative: the blocker hangs in front of the stub
    side = float((c - g) @ lat)  # where the blocker's centre is across the corridor
    # The tool point ends the sweep on the corridor's axis at the blocker's depth; it starts on
    # the far side of the blocker from the push direction.
    start_side = side - (blocker_radius + config.hand_half_width + config.push_aside_clearance)
    end_side = max(0.0, side + blocker_radius + config.push_aside_overtravel - config.hand_half_width)
    base = g + along * h + np.array([0.0, 0.0, 0.0])
    start = base + start_side * lat
    end = base + end_side * lat
    pre = start - pregrasp_distance * h
    back_on_axis = g + along * h  # the hand returns to the corridor's axis, the berry held aside by it
    pts = np.array([pre, start, end, back_on_axis, g])
    return ToolPath("push_aside", pts, float(yaw), (0.0, 0.0, opening, opening), grasp_index=4)


def drag_target(grasp: np.ndarray, yaw: float, pregrasp_distance: float, neighbour_centre: np.ndarray,
                config: PrimitiveConfig = PrimitiveConfig()) -> ToolPath:
    """Jaws loosely round the stub -> drag it across the heading away from the neighbour(s).

    ``neighbour_centre``: one centre (3,) or several (K, 3); the drag goes to the side with the
    smaller sum of pulls towards them (the jaws can only drag the stub across the heading)."""
    g = np.asarray(grasp, dtype=float)
    h = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    lat = _lateral(yaw)
    rel = np.asarray(neighbour_centre, dtype=float).reshape(-1, 3) - g
    side = float(np.sum(np.sign(rel @ lat) / np.maximum(np.linalg.norm(rel[:, :2], axis=1), 1e-3)))
    away = -lat if side >= 0 else lat
    end = g + config.drag_distance * away - config.drag_backoff * h
    pts = np.array([g - pregrasp_distance * h, g, end])
    return ToolPath("drag_target", pts, float(yaw), (config.drag_opening, config.drag_opening), grasp_index=2)


def joint_path(kin: ScaraKinematics, q_start: np.ndarray, path: ToolPath,
               step: float = 0.005) -> tuple[np.ndarray, list[int]]:
    """Joint waypoints along ``path`` from ``q_start`` (at ``path.points[0]``) and the index of
    each tool waypoint in them. Raises ``PlanningError`` where a segment is out of reach."""
    qs = [np.asarray(q_start, dtype=float)]
    marks = [0]
    for p in path.points[1:]:
        seg = cartesian_line(kin, qs[-1], p, path.yaw, step=step)
        qs.extend(seg[1:])
        marks.append(len(qs) - 1)
    return np.array(qs), marks


def points_in_jaws(points: np.ndarray, tool: np.ndarray, yaw: float, opening: float,
                   spec: ScaraSpec = DEFAULT_SPEC, inset: float = 0.0015, half_height: float = 0.01,
                   tip_margin: float = 0.0) -> np.ndarray:
    """Mask of ``points`` inside the space between the open fingers at tool point ``tool``.

    The fingers run from ``finger_length`` behind the tool point's fingertip end to the tips
    (tool x in [tcp - palm - finger, tip]); ``inset`` shrinks the gap so that points on a
    finger's inner face do not count; ``tip_margin`` extends the space past the fingertips.
    """
    rel = np.asarray(points, dtype=float).reshape(-1, 3) - np.asarray(tool, dtype=float)
    c, s = math.cos(yaw), math.sin(yaw)
    x = rel[:, 0] * c + rel[:, 1] * s
    y = -rel[:, 0] * s + rel[:, 1] * c
    x_lo = spec.palm_length - spec.tcp_offset
    x_hi = spec.palm_length + spec.finger_length - spec.tcp_offset + tip_margin
    return ((x >= x_lo) & (x <= x_hi) & (np.abs(y) <= opening / 2 - inset) & (np.abs(rel[:, 2]) <= half_height))
