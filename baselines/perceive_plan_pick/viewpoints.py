"""Active perception: further wrist-camera viewpoints when the faced target is hidden.

The arm starts facing the target, so a hidden target lies on or near the start view's optical
axis, behind whatever the camera sees first along it (docs/states.md). :func:`hidden_focus`
puts the expected target a berry's depth behind that first surface; :func:`plan_viewpoints`
proposes wrist poses whose camera looks at that point from the side (the camera's pitch is
fixed, so a view is a tool position and heading), keeps those from which the line of sight to
the focus clears every perceived berry, and ranks them by that clearance and by how far the
joints must move. The caller collision-checks the motion (the planner's checker) and fuses the
new view with the old ones (:func:`baselines.perceive_plan_pick.perception.fuse_scenes`).

Everything comes from the perceived scene and the joints: the camera pose at a joint vector
is the kinematic chain's, nothing is read from a simulator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from baselines.perceive_plan_pick.perception import SceneEstimate
from baselines.perceive_plan_pick.planner import ik_goals
from robot.kinematics import ScaraKinematics, wrap_angle
from robot.model import TCP_FRAME
from robot.validate import check_fields


@dataclass(frozen=True)
class ViewpointConfig:
    """Where to look from (lengths in metres, angles in radians).

    ``yaw_offsets``: camera headings tried around the start view's, each looking at the focus
    from the same distance; ``lifts``: tool heights added to each (a view over the occluder);
    ``behind_surface``: the hidden target's picking point is assumed this far behind the first
    surface on the start axis; ``sight_margin``: the line of sight must pass this far outside
    every perceived berry (except near the focus).
    """

    yaw_offsets: tuple[float, ...] = (0.45, -0.45, 0.7, -0.7, 0.25, -0.25)
    lifts: tuple[float, ...] = (0.0, 0.025)
    behind_surface: float = 0.045
    axis_band: float = 0.01  # scene points this close to the start axis count as on it
    occluder_max_depth: float = 0.25  # a hidden target needs an occluder on the start axis nearer than this
    sight_margin: float = 0.003
    focus_clear_radius: float = 0.02  # berries whose centre lies this close to the focus do not block
    motion_weight: float = 0.004  # m of sight clearance worth one radian of joint motion
    max_views: int = 3

    def __post_init__(self) -> None:
        check_fields(self)
        if not self.yaw_offsets or self.max_views < 1:
            raise ValueError("need at least one yaw offset and max_views >= 1")
        if min(self.behind_surface, self.axis_band, self.occluder_max_depth) <= 0:
            raise ValueError("behind_surface, axis_band and occluder_max_depth must be positive")


@dataclass(frozen=True, eq=False)
class Viewpoint:
    """A wrist pose to look from: joints, the camera pose they give, the point looked at."""

    q: np.ndarray
    camera_pose: np.ndarray
    focus: np.ndarray
    sight_clearance: float
    score: float


def camera_in_tool(kin: ScaraKinematics, camera_frame: str) -> np.ndarray:
    """The (constant) 4x4 pose of a wrist camera's optical frame in the tool frame."""
    q = np.array([0.0, 0.5, 0.1, 0.0])
    T_tool = kin.frame_transform(q, TCP_FRAME, check_limits=False)
    T_cam = kin.frame_transform(q, camera_frame, check_limits=False)
    return np.linalg.inv(T_tool) @ T_cam


def _rot_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def hidden_focus(scene: SceneEstimate, start_pose: np.ndarray,
                 config: ViewpointConfig = ViewpointConfig()) -> np.ndarray | None:
    """Where the hidden target is expected: ``behind_surface`` past the first surface on the start axis.

    None when nothing lies on the axis within ``occluder_max_depth`` (nothing hides a target there).
    """
    origin = np.asarray(start_pose[:3, 3], dtype=float)
    d = np.asarray(start_pose[:3, 2], dtype=float)
    d = d / np.linalg.norm(d)
    rel = np.asarray(scene.points, dtype=float).reshape(-1, 3) - origin
    along = rel @ d
    perp = np.linalg.norm(rel - along[:, None] * d, axis=1)
    on_axis = (along > 0.03) & (along < config.occluder_max_depth) & (perp < config.axis_band)
    if not np.any(on_axis):
        return None
    return origin + (float(np.min(along[on_axis])) + config.behind_surface) * d


def sight_clearance(camera: np.ndarray, focus: np.ndarray, scene: SceneEstimate,
                    config: ViewpointConfig = ViewpointConfig()) -> float:
    """Smallest gap between the segment camera -> focus and a perceived berry (inf if none)."""
    a, b = np.asarray(camera, dtype=float), np.asarray(focus, dtype=float)
    ab = b - a
    L2 = float(ab @ ab)
    best = math.inf
    for berry in scene.berries:
        c = berry.centre
        if np.linalg.norm(c - b) < config.focus_clear_radius:
            continue  # the target itself, if it is already (partly) seen
        t = float(np.clip((c - a) @ ab / max(L2, 1e-12), 0.0, 1.0))
        best = min(best, float(np.linalg.norm(a + t * ab - c)) - berry.radius)
    return best


def plan_viewpoints(kin: ScaraKinematics, scene: SceneEstimate, start_pose: np.ndarray, q_now: np.ndarray,
                    camera_frame: str, focus: np.ndarray | None = None,
                    config: ViewpointConfig = ViewpointConfig()) -> list[Viewpoint]:
    """Reachable views of ``focus`` (default :func:`hidden_focus`) with a clear line of sight, best first."""
    q_now = np.asarray(q_now, dtype=float)
    focus = hidden_focus(scene, start_pose, config) if focus is None else np.asarray(focus, dtype=float)
    if focus is None:
        return []
    T_tc = camera_in_tool(kin, camera_frame)
    cam0 = np.asarray(start_pose[:3, 3], dtype=float)
    standoff = float(np.linalg.norm(focus - cam0))
    yaw0 = float(kin.fk(q_now, check_limits=False)[5])
    out: list[Viewpoint] = []
    for dyaw in config.yaw_offsets:
        yaw = yaw0 + dyaw
        R = _rot_z(yaw)
        axis = R @ T_tc[:3, 2]
        for lift in config.lifts:
            cam = focus - standoff * axis + np.array([0.0, 0.0, lift])
            tool = cam - R @ T_tc[:3, 3]
            clear = sight_clearance(cam, focus, scene, config)
            if clear < config.sight_margin:
                continue
            sols = ik_goals(kin, *tool, float(wrap_angle(yaw)), q_ref=q_now)
            if not sols:
                continue
            q = sols[0]
            motion = float(np.sum(np.abs(q - q_now)))
            T_cam = kin.frame_transform(q, camera_frame, check_limits=False)
            score = min(clear, 0.02) - config.motion_weight * motion
            out.append(Viewpoint(q=q, camera_pose=T_cam, focus=focus, sight_clearance=clear, score=score))
    out.sort(key=lambda v: -v.score)
    return out
