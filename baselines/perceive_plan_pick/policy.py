"""The classical perceive-plan-pick pipeline as a :class:`robot.interface.Policy`.

A state machine over the common interface (one 5-D action per control step):

``perceive`` (wrist-up RGB-D at the start) -> [``look`` (move the wrist to a further viewpoint
when the faced target is hidden, :mod:`viewpoints`) -> ``review`` (perceive there, fuse with the
earlier views, apply the target rule on the start axis again)]* -> ``plan`` (approach heading,
IK, the separation primitive the scene calls for, :mod:`primitives`; OMPL transit to the
pre-grasp) -> ``transit`` -> ``verify`` (perceive again from the pre-grasp; if the target moved,
re-plan the approach) -> ``push`` (push_aside only) -> ``approach`` (straight, or push_down from
above) -> ``drag`` (drag_target only) -> ``close`` [-> ``backoff`` -> ``perceive`` again when the jaws
closed on nothing] -> ``pull`` (back and down; up and back after a push-down) -> ``retreat`` -> done.

It gives up cleanly (``done`` with ``info["reason"]``) when the input is unusable or no plan
exists: ``no_camera``, ``no_depth``, ``no_ripe_berry``, ``target_not_visible`` (also after the
further views), ``target_out_of_workspace``, ``no_ik``, ``approach_blocked`` (no heading and no
primitive), ``no_plan``, ``start_in_collision``, ``internal_error``. It then holds its position;
no exception escapes ``act``. ``info`` also holds the timings the harness records:
``perception_s``, ``ik_s``, ``planning_s``, ``execution_s`` and ``replans``, and ``primitive``,
``views``, ``found_after_views``, ``missed_grasps``.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Collection
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from baselines.perceive_plan_pick.collision import (
    ArmSpheres,
    CascadeChecker,
    CollisionChecker,
    CollisionConfig,
    PointObstacles,
    SphereObstacle,
    VoxelObstacles,
)
from baselines.perceive_plan_pick.perception import (
    BerryDetection,
    PerceptionConfig,
    PerceptionError,
    SceneEstimate,
    distance_to_ray,
    fuse_scenes,
    perceive,
)
from baselines.perceive_plan_pick.planner import (
    Plan,
    PlannerConfig,
    PlanningError,
    cartesian_line,
    ik_goals,
    plan_joint_motion,
    time_parameterize,
)
from baselines.perceive_plan_pick.primitives import (
    PrimitiveConfig,
    ToolPath,
    drag_target,
    joint_path,
    points_in_jaws,
    push_aside,
    push_down,
)
from baselines.perceive_plan_pick.viewpoints import Viewpoint, ViewpointConfig, hidden_focus, plan_viewpoints
from robot.interface import Observation, make_action
from robot.kinematics import ScaraKinematics, wrap_angle
from robot.model import DEFAULT_SPEC, WRIST_UP, ScaraSpec
from robot.validate import check_fields

log = logging.getLogger(__name__)

REASONS: tuple[str, ...] = ("completed", "no_camera", "no_depth", "no_ripe_berry", "target_not_visible",
                            "target_out_of_workspace",
                            "no_ik", "approach_blocked", "no_plan", "start_in_collision", "internal_error")


@dataclass(frozen=True)
class PickConfig:
    """Settings of the classical picker (lengths in metres, times in seconds).

    ``soft_obstacles``: leaves and stems (green points) are ignored on the final straight
    approach, as a grower's robot may brush foliage; berries and the gutter stay hard.
    """

    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    viewpoints: ViewpointConfig = field(default_factory=ViewpointConfig)
    active_perception: bool = True  # look from further viewpoints when the faced target is hidden
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    collision: CollisionConfig = field(default_factory=CollisionConfig)
    camera: str = WRIST_UP
    control_hz: float = 30.0
    pregrasp_distance: float = 0.07
    approach_overshoot: float = 0.012  # the stub ends this deep past the tool point (tolerates a push)
    heading_span_deg: float = 50.0
    wide_heading_span_deg: float = 85.0  # side headings tried only when none within heading_span_deg is feasible
    jaw_fruit_max: int = 2  # perceived points of another fruit allowed between the closing jaws
    jaw_stem_max: int = 3  # more stem/leaf points than this between the jaws: push them down first
    stub_margin: float = 0.01  # another berry's stub this close outside the jaws (beside, past the tips) counts
    near_stub_radius: float = 0.045  # another stub this close to the target's picking point ...
    near_stub_opening: float = 0.022  # ... puts openings up to this first
    stem_check_opening: float = 0.03  # jaw width over which stems between the jaws are counted
    own_stub_radius: float = 0.007  # points this close (horizontally) above the picking point are the target's stub
    push_aside: bool = True  # sweep a blocking berry aside when every approach heading is blocked
    drag_target: bool = True  # ... else capture the stub loosely and drag it off its neighbour
    primitives: PrimitiveConfig = field(default_factory=PrimitiveConfig)
    heading_samples: int = 11
    heading_change_weight: float = 0.004  # m of clearance worth one radian of heading change
    grasp_height_offsets: tuple[float, ...] = (0.0, 0.004, 0.008)  # up the stub above the picking point
    approach_openings: tuple[float, ...] = (0.04, 0.03, 0.022, 0.014)  # gripper openings tried, widest first
    target_axis_gate: float = 0.03  # the arm starts facing the target: a ripe berry farther off the
    # wrist-up optical axis than this is not the target (it is hidden), so the attempt ends
    target_region_radius: float = 0.022  # points this close to the picking point are the target's own
    approach_margins: tuple[float, ...] = (0.002, -0.004)  # final approach clearance to other fruit (m),
    # tried in order; negative = tolerated contact with fruit hanging on compliant stems
    approach_hand_cell: float = 0.003  # finer sphere covering of the hand for the approach check
    soft_clearance_weight: float = 1.0  # prefer headings that keep the hand off leaves and stems
    approach_speed: float = 0.06
    close_time: float = 0.6
    close_dwell: float = 0.15
    pull_distance: float = 0.06
    pull_drop: float = 0.03
    pull_time: float = 0.7
    pull_clearance: float = 0.004  # the held fruit's gap to other berries along the pull, if possible
    lift_pull_up: float = 0.015  # after a push-down: pull up this far ...
    lift_pull_back: float = 0.05  # ... and this far back, over the pressed stems
    retreat_distance: float = 0.06
    retreat_time: float = 0.6
    # The withdrawal out of the plant after the pull (the whole pick cycle, sim/judge.py): the straight
    # retreat above when the perceived scene (the target left out, other stubs in) stays this clear of the
    # arm along it and at its end; else the clearest of back, back-down, down and back-sideways moves.
    withdraw_clearance: float = 0.025
    transit_candidates: int = 3  # best approach candidates tried by the transit planner
    # Other berries' stubs in the transit model: balls along each one's axis from its top, this long and
    # this thick (a thin stub is barely in the point cloud; a finger sweeping past snags it and drags
    # the berry off). Tried first; the model without them is the fallback. Length 0 leaves them out.
    transit_stub_length: float = 0.03
    transit_stub_radius: float = 0.004
    via_backoffs: tuple[float, ...] = (0.03, 0.06)  # via points behind the pre-grasp tried before OMPL
    replan_distance: float = 0.006  # re-plan the approach if the target moved more than this
    max_replans: int = 2
    verify_min_radius_ratio: float = 0.7  # a re-perceived target smaller than this (x planned radius) is a fragment
    empty_grip: float = 0.0002  # finger gap (m) below which the closed jaws hold nothing (a held stub keeps 0.4-4 mm)
    max_regrasps: int = 2  # fresh attempts after the jaws closed on nothing
    regrasp_backoff: float = 0.06
    settle_tolerance: float = 0.01  # rad / m: joints this close to a plan's end count as there
    settle_timeout: float = 1.0
    soft_obstacles: bool = True
    workspace_margin: float = 0.005
    roi_half_xy: float = 0.16  # obstacle points kept within this box around the picking point
    roi_half_z: float = 0.12
    seed: int = 0

    def __post_init__(self) -> None:
        check_fields(self)
        for name in ("control_hz", "pregrasp_distance", "approach_speed", "close_time", "pull_time",
                     "retreat_time", "target_region_radius", "settle_timeout"):
            if not getattr(self, name) > 0:
                raise ValueError(f"PickConfig.{name} must be positive")
        if self.heading_samples < 1 or self.max_replans < 0:
            raise ValueError("heading_samples must be >= 1 and max_replans >= 0")
        if self.transit_stub_length < 0 or not self.transit_stub_radius > 0:
            raise ValueError("transit_stub_length must be >= 0 and transit_stub_radius positive")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class _Phase:
    name: str
    plan: Plan
    t: float = 0.0
    settle: float = 0.0


@dataclass(frozen=True, eq=False)
class _NearTarget:
    """A scene's points within ``radius`` of the target's picking point (and their labels), and the
    other berries' estimated stubs: what the jaw checks read, made once per scene."""

    scene: SceneEstimate
    centre: np.ndarray
    points: np.ndarray
    labels: np.ndarray
    stubs: np.ndarray
    radius: float = 0.1

    @classmethod
    def of(cls, scene: SceneEstimate, radius: float = 0.1) -> _NearTarget:
        centre = np.asarray(scene.target_berry.picking_point, dtype=float)
        near = np.linalg.norm(scene.points - centre, axis=1) <= radius
        stubs = np.array([b.picking_point for i, b in enumerate(scene.berries) if i != scene.target]).reshape(-1, 3)
        return cls(scene, centre, scene.points[near], scene.point_labels[near], stubs, radius)

    def cloud(self, tool: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray]:
        """Points (and labels) that can lie within ``reach`` of ``tool``: the crop, or the whole cloud
        when the tool is too far from the picking point (exact either way)."""
        if float(np.linalg.norm(np.asarray(tool, dtype=float) - self.centre)) + reach <= self.radius:
            return self.points, self.labels
        return self.scene.points, self.scene.point_labels


def opening_order(cfg: PickConfig, near_stub: bool, missed: Collection[float] = ()) -> tuple[float, ...]:
    """The gripper openings the approach tries, in order.

    The widest first, unless another berry's stub is near (``near_stub_radius``): then those up to
    ``near_stub_opening`` narrowest first, as a finger farther out brushes the neighbour's fruit or
    stem into the jaws (two-berry picks in State 4, traced on development base 50000; the whole
    development runs before and after: README, "Push-down and near stubs"), then the wider ones. Openings whose grasp
    met nothing in this episode (``missed``) go last: the stub was not where those jaws expected it
    (a leaf blade may have taken its place), and repeating them repeats the miss.
    """
    openings = tuple(cfg.approach_openings)
    if near_stub:
        openings = tuple(sorted(o for o in openings if o <= cfg.near_stub_opening)) + \
            tuple(o for o in openings if o > cfg.near_stub_opening)
    return tuple(o for o in openings if o not in missed) + tuple(o for o in openings if o in missed)


class PerceivePlanPickPolicy:
    """Detect -> point cloud -> picking point -> OMPL plan -> Pinocchio IK -> execute."""

    def __init__(self, spec: ScaraSpec = DEFAULT_SPEC, config: PickConfig = PickConfig()) -> None:
        self.spec = spec
        self.config = config
        self.kin = ScaraKinematics(spec)
        # Coarse sphere model for transit planning (fast), fine one for the final approach.
        self.arm = ArmSpheres(spec, config=config.collision)
        fine = CollisionConfig(**{**asdict(config.collision), "hand_cell_min": config.approach_hand_cell,
                                  "hand_cell_max": max(config.approach_hand_cell, 0.008)})
        self.arm_fine = ArmSpheres(spec, config=fine)
        self.dt = 1.0 / config.control_hz
        import open3d  # noqa: F401  (warm the imports so they do not count as perception time)
        import scipy.ndimage
        import scipy.spatial  # noqa: F401
        self.reset()

    # ---- Policy ------------------------------------------------------------------------------
    def reset(self) -> None:
        self.done = False
        self.info: dict[str, Any] = {"reason": None, "phase": "perceive", "perception_s": 0.0, "ik_s": 0.0,
                                     "planning_s": 0.0, "execution_s": 0.0, "replans": 0, "plans": 0}
        self._phase = "perceive"
        self._queue: list[_Phase] = []
        self._pending_grasp: list[_Phase] = []
        self._q_hold: np.ndarray | None = None
        self._grip = self.spec.gripper_max_opening
        self._opening = self.spec.gripper_max_opening
        self._missed_openings: set[float] = set()  # openings whose grasp met nothing (not tried first again)
        self._scene: SceneEstimate | None = None
        self._target: dict[str, Any] = {}
        self._near: _NearTarget | None = None
        self._views: list[SceneEstimate] = []  # every view perceived before the pick was planned
        self._start_pose: np.ndarray | None = None  # the start view's camera pose (the target rule)
        self._viewpoints: list[Viewpoint] = []  # further views still to try
        self._hidden: tuple[str, str] | None = None  # why the target is not yet found (reason, detail)
        # Planner seeds depend on the config's seed only (the harness gives each episode its own),
        # so an episode plans the same whatever ran before it.
        self._plan_seed = self.config.seed * 1000 + 34

    def act(self, obs: Observation) -> np.ndarray:
        try:
            return self._act(obs)
        except Exception as exc:
            log.exception("classical policy failed")
            self._give_up("internal_error", f"{type(exc).__name__}: {exc}")
            return self._hold(obs)

    # ---- the state machine ----------------------------------------------------------------------
    def _act(self, obs: Observation) -> np.ndarray:
        if self._q_hold is None:
            self._q_hold = np.asarray(obs.qpos, dtype=float).copy()
            self._grip = float(obs.gripper)
        if self.done:
            return self._hold(obs)
        if self._phase == "perceive":
            self._grip = self.spec.gripper_max_opening
            if not self._perceive_and_plan(obs):
                return self._hold(obs)
        if self._phase == "verify":
            self._verify(obs)
            if self.done:
                return self._hold(obs)
        if self._phase == "review" and not self._review(obs):
            return self._hold(obs)
        if not self._queue:
            self._finish(obs)
            return self._hold(obs)
        ph = self._queue[0]
        self.info["phase"] = ph.name
        self.info["execution_s"] += self.dt
        ph.t += self.dt
        q = ph.plan.sample(ph.t)
        grip = self._grip_at(ph)
        self._q_hold = q
        self._grip = grip
        if ph.t >= ph.plan.duration:
            err = float(np.max(np.abs(obs.qpos - ph.plan.goal)))
            ph.settle += self.dt
            if err <= self.config.settle_tolerance or ph.settle >= self.config.settle_timeout or \
                    ph.name in ("close", "pull", "retreat"):
                self._queue.pop(0)
                if ph.name == "look":
                    self._phase = "review"  # at the viewpoint: perceive, fuse, decide again
                elif ph.name == "transit" and ph.plan.label == "transit":
                    # At the pre-grasp: look again before the approach.
                    self._pending_grasp = self._queue
                    self._queue = []
                    self._phase = "verify"
                elif ph.name in ("close", "pull") and float(obs.gripper) < self.config.empty_grip:
                    # the jaws met nothing, or the stub slipped out on the pull: back off and try again
                    self._missed_grasp(obs)
                elif ph.name == "backoff":
                    self._phase = "perceive"  # a fresh attempt from here (same start view rule)
        return make_action(q, grip)

    def _missed_grasp(self, obs: Observation) -> None:
        """The jaws closed on nothing: open, back off along the heading and perceive again."""
        cfg = self.config
        self.info["missed_grasps"] = self.info.get("missed_grasps", 0) + 1
        self._missed_openings.add(self._opening)
        if self.info["missed_grasps"] > cfg.max_regrasps:
            return  # carry on (pull, retreat) and end as planned
        q = np.asarray(obs.qpos, dtype=float)
        pose = self.kin.fk(q, check_limits=False)
        back = -np.array([math.cos(pose[5]), math.sin(pose[5]), 0.0])
        try:
            line = cartesian_line(self.kin, q, pose[:3] + cfg.regrasp_backoff * back, float(pose[5]), step=0.005)
        except PlanningError:
            return
        self._queue = [_Phase("backoff", self._line_plan(line, cfg.approach_speed, self.spec.gripper_max_opening,
                                                         "backoff"))]
        self._grip = self.spec.gripper_max_opening
        self.info["phase"] = "backoff"


    def _grip_at(self, ph: _Phase) -> float:
        if ph.name != "close":
            return ph.plan.gripper
        s = min(1.0, ph.t / self.config.close_time)
        return (1.0 - s) * self._opening

    def _finish(self, obs: Observation) -> None:
        if self._phase == "execute" and not self.done:
            self.done = True
            self.info["reason"] = "completed"
            self.info["phase"] = "done"

    def _hold(self, obs: Observation) -> np.ndarray:
        q = self._q_hold if self._q_hold is not None else np.asarray(obs.qpos, dtype=float)
        q = np.clip(q, self.spec.joint_lower, self.spec.joint_upper)
        return make_action(q, float(np.clip(self._grip, 0.0, self.spec.gripper_max_opening)))

    def _give_up(self, reason: str, detail: str) -> None:
        self.done = True
        self.info["reason"] = reason
        self.info["detail"] = detail
        self.info["phase"] = "gave_up"
        self._queue = []
        log.info("classical policy gives up: %s (%s)", reason, detail)

    # ---- perception ----------------------------------------------------------------------------
    def perceive_scene(self, obs: Observation) -> SceneEstimate | None:
        """Perceive the scene from ``obs`` without ending the attempt on failure (None then).

        The hybrid picker uses it to score the target's occlusion before dispatching.
        """
        return self._perceive(obs, fatal=False)

    def _perceive(self, obs: Observation, fatal: bool = True) -> SceneEstimate | None:
        frame = obs.images.get(self.config.camera)
        if frame is None:
            if fatal:
                self._give_up("no_camera", f"observation has no {self.config.camera!r} image")
            return None
        t0 = time.perf_counter()
        try:
            scene = perceive(frame, self.config.perception, self_filter=self._self_filter(obs))
        except PerceptionError as exc:
            self.info["perception_s"] += time.perf_counter() - t0
            if fatal:
                self._give_up(exc.reason, str(exc))
            return None
        self.info["perception_s"] += time.perf_counter() - t0
        return scene

    def _self_filter(self, obs: Observation):
        """Points on the arm itself (the fingers are in the wrist-up view), from its sphere model."""
        centres = self.arm.centres(np.asarray(obs.qpos, dtype=float), float(obs.gripper))
        radii = self.arm.radii + 0.006

        lo = centres.min(axis=0) - radii.max()
        hi = centres.max(axis=0) + radii.max()

        def on_arm(points: np.ndarray) -> np.ndarray:
            out = np.zeros(len(points), dtype=bool)
            near = np.flatnonzero(np.all((points >= lo) & (points <= hi), axis=1))
            for k in range(0, len(near), 2048):
                idx = near[k:k + 2048]
                d = np.linalg.norm(points[idx, None, :] - centres[None, :, :], axis=2)
                out[idx] = np.any(d < radii[None, :], axis=1)
            return out

        return on_arm

    # ---- planning --------------------------------------------------------------------------------
    def _perceive_and_plan(self, obs: Observation) -> bool:
        scene = self._perceive(obs)
        if scene is None:
            return False
        if self._start_pose is None:  # the target rule always refers to the first view's axis
            self._start_pose = scene.camera_pose.copy()
        self._views = [scene]
        self._viewpoints = []
        problem = self._target_problem(scene)
        if problem is not None:
            return self._look_further(obs, scene, problem)
        return self._plan_target(obs, scene)

    def _target_problem(self, scene: SceneEstimate) -> tuple[str, str] | None:
        """Why ``scene`` has no usable target (give-up reason, detail), or None when it has one."""
        if scene.target_berry is None:
            return "no_ripe_berry", "no ripe berry detected in the wrist-up view"
        pose = self._start_pose if self._start_pose is not None else scene.camera_pose
        off_axis = float(distance_to_ray(scene.target_berry.picking_point[None], pose[:3, 3], pose[:3, 2])[0])
        self.info["target_axis_distance_m"] = round(off_axis, 4)
        if off_axis > self.config.target_axis_gate:
            return "target_not_visible", (f"the nearest ripe berry is {off_axis:.3f} m off the optical axis; "
                                          "the faced target is hidden")
        return None

    def _plan_target(self, obs: Observation, scene: SceneEstimate) -> bool:
        self._scene = scene
        target = scene.target_berry
        assert target is not None
        self.info["n_berries_detected"] = len(scene.berries)
        self.info["target_estimate"] = [round(float(v), 5) for v in target.picking_point]
        return self._plan_pick(obs, scene, target.picking_point, transit=True)

    # ---- active perception -------------------------------------------------------------------
    def _look_further(self, obs: Observation, scene: SceneEstimate, problem: tuple[str, str]) -> bool:
        """The target is hidden: plan viewpoints looking behind the occluder and go to the first."""
        self._hidden = problem
        if not self.config.active_perception:
            self._give_up(*problem)
            return False
        assert self._start_pose is not None
        t0 = time.perf_counter()
        focus = hidden_focus(scene, self._start_pose, self.config.viewpoints)
        if focus is None:  # nothing on the start axis could hide the target
            self._give_up(*problem)
            return False
        cam = self.spec.camera(self.config.camera)
        self._viewpoints = plan_viewpoints(self.kin, scene, self._start_pose, obs.qpos, cam.optical_frame,
                                           focus=focus, config=self.config.viewpoints)
        self.info["planning_s"] += time.perf_counter() - t0
        self.info["look_focus"] = [round(float(v), 4) for v in focus]
        return self._next_view(obs)

    def _next_view(self, obs: Observation) -> bool:
        """Queue the motion to the next reachable viewpoint (collision-checked); give up when none is left."""
        cfg = self.config
        n_done = self.info.get("views", 1) - 1
        q_now = np.asarray(obs.qpos, dtype=float)
        t0 = time.perf_counter()
        while self._viewpoints and n_done < cfg.viewpoints.max_views:
            vp = self._viewpoints.pop(0)
            cc = self._look_checker(self._fused(), vp.focus)
            path = None
            if cc.is_valid(q_now) and cc.is_valid(vp.q):
                if cc.segment_valid(q_now, vp.q, cfg.planner.resolution):
                    path = np.array([q_now, vp.q])
                else:
                    try:
                        path = self._plan_motion(q_now, vp.q, cc)
                    except PlanningError:
                        path = None
            if path is None:
                continue
            self.info["planning_s"] += time.perf_counter() - t0
            self._queue = [_Phase("look", time_parameterize(path, self.spec.joint_velocity, cfg.planner,
                                                            gripper=self.spec.gripper_max_opening, label="look"))]
            self._phase = "execute"
            self.info["phase"] = "look"
            return True
        self.info["planning_s"] += time.perf_counter() - t0
        reason, detail = self._hidden or ("target_not_visible", "hidden")
        self._give_up(reason, detail + f"; still hidden after {self.info.get('views', 1)} view(s)")
        return False

    def _fused(self) -> SceneEstimate:
        assert self._start_pose is not None
        if len(self._views) == 1:
            return self._views[0]
        return fuse_scenes(self._views, self._start_pose, self.config.perception,
                           target_gate=self.config.target_axis_gate)

    def _review(self, obs: Observation) -> bool:
        """At a viewpoint: perceive, fuse with the earlier views, and plan the pick or look again."""
        scene = self._perceive(obs, fatal=False)
        self.info["views"] = self.info.get("views", 1) + 1
        if scene is not None:
            self._views.append(scene)
        fused = self._fused()
        problem = self._target_problem(fused)
        if problem is None:
            self.info["found_after_views"] = self.info["views"]
            return self._plan_target(obs, fused)
        self._hidden = problem
        return self._next_view(obs)

    def _look_checker(self, scene: SceneEstimate, focus: np.ndarray) -> CascadeChecker:
        """The whole perceived scene around ``focus`` (nothing excluded), coarse then exact."""
        cfg = self.config
        rel = np.abs(scene.points - focus)
        keep = (rel[:, 0] < cfg.roi_half_xy) & (rel[:, 1] < cfg.roi_half_xy) & (rel[:, 2] < cfg.roi_half_z)
        pts = scene.points[keep]
        spheres = tuple(SphereObstacle(tuple(b.centre), b.radius) for b in scene.berries)
        # the unseen region behind the occluder, where the target hangs, as a sphere too
        spheres += (SphereObstacle(tuple(focus), 0.02),)
        vox = VoxelObstacles(pts, voxel_size=cfg.collision.voxel_size, padding=0.05)
        return CascadeChecker(CollisionChecker(self.arm, vox, spheres=spheres, config=cfg.collision),
                              CollisionChecker(self.arm_fine, PointObstacles(pts), spheres=spheres,
                                               config=cfg.collision))

    def _transit_checker(self, scene: SceneEstimate, exclude_target: bool, hard_only: bool = False,
                         stubs: bool = False) -> CascadeChecker:
        """Coarse voxel model first, the fine exact one where it is in doubt (whole scene, or the
        fruit and gutter only with ``hard_only``; with ``stubs``, other berries' stubs too)."""
        extra = self._stub_spheres(scene) if stubs else ()
        return CascadeChecker(self._checker(scene, exclude_target=exclude_target, hard_only=hard_only, extra=extra),
                              self._checker(scene, exclude_target=exclude_target, hard_only=hard_only, exact=True,
                                            extra=extra))

    def _stub_spheres(self, scene: SceneEstimate) -> tuple[SphereObstacle, ...]:
        """Balls along every other berry's expected stub, from its top up its axis."""
        cfg = self.config
        if cfg.transit_stub_length <= 0:
            return ()
        steps = np.linspace(0.0, cfg.transit_stub_length, int(np.ceil(cfg.transit_stub_length / cfg.transit_stub_radius)) + 1)
        return tuple(SphereObstacle(tuple(b.top + s * b.axis), cfg.transit_stub_radius)
                     for i, b in enumerate(scene.berries) if i != scene.target for s in steps)

    def _transit_levels(self, scene: SceneEstimate) -> list[dict[str, bool]]:
        """The transit models in the order tried: the whole scene, then without the target berry, then
        (a side pre-grasp among leaves) brushing foliage as on the approach; each with other berries'
        stubs first, then without them."""
        levels = [{"exclude_target": False}, {"exclude_target": True}]
        if self.config.soft_obstacles:
            levels.append({"exclude_target": True, "hard_only": True})
        if self.config.transit_stub_length <= 0 or len(scene.berries) < 2:
            return levels
        return [dict(lv, stubs=True) for lv in levels] + levels

    def _checker(self, scene: SceneEstimate, exclude_target: bool, hard_only: bool,
                 margin: float | None = None, exact: bool = False,
                 exclude_berries: tuple[int, ...] = (), extra: tuple[SphereObstacle, ...] = ()) -> CollisionChecker:
        """The scene's collision model: voxel ESDF (transit) or exact k-d tree + fine arm (approach)."""
        cfg = self.config
        t = scene.target_berry
        assert t is not None
        pts = scene.points
        # Region of interest: the arm only moves near the target (it starts facing it).
        rel = np.abs(pts - t.picking_point)
        keep = (rel[:, 0] < cfg.roi_half_xy) & (rel[:, 1] < cfg.roi_half_xy) & (rel[:, 2] < cfg.roi_half_z)
        if exclude_target:
            keep &= scene.point_labels != scene.target
            keep &= np.linalg.norm(pts - t.picking_point, axis=1) > cfg.target_region_radius
            # the target's own peduncle above the picking point
            rel = pts - t.picking_point
            keep &= ~((np.hypot(rel[:, 0], rel[:, 1]) < 0.012) & (rel[:, 2] > 0) & (rel[:, 2] < 0.12))
        if hard_only:
            keep &= scene.point_labels >= 0  # only berry points; foliage is soft
        for i in exclude_berries:  # a berry a primitive moves on purpose
            keep &= scene.point_labels != i
        spheres = tuple(SphereObstacle(tuple(b.centre), b.radius) for i, b in enumerate(scene.berries)
                        if not (exclude_target and i == scene.target) and i not in exclude_berries) + tuple(extra)
        ccfg = cfg.collision if margin is None else CollisionConfig(**{**asdict(cfg.collision), "margin": margin})
        if exact:
            return CollisionChecker(self.arm_fine, PointObstacles(pts[keep]), spheres=spheres, config=ccfg)
        vox = VoxelObstacles(pts[keep], voxel_size=cfg.collision.voxel_size, padding=0.05)
        return CollisionChecker(self.arm, vox, spheres=spheres, config=ccfg)

    def _plan_pick(self, obs: Observation, scene: SceneEstimate, pick: np.ndarray, transit: bool) -> bool:
        """Choose a heading, solve IK, plan the transit (if asked) and queue approach to retreat."""
        cfg = self.config
        pick = np.asarray(pick, dtype=float)
        q_now = np.asarray(obs.qpos, dtype=float)
        r_xy = math.hypot(pick[0], pick[1])
        z_lo, z_hi = self.spec.wrist_z_range
        reach = self.spec.link1_length + self.spec.link2_length + self.spec.tcp_offset
        if not (z_lo + cfg.workspace_margin <= pick[2] <= z_hi - cfg.workspace_margin) or \
                r_xy > reach - cfg.workspace_margin or not np.all(np.isfinite(pick)):
            self._give_up("target_out_of_workspace", f"picking point {np.round(pick, 4).tolist()} out of reach")
            return False
        t_model = time.perf_counter()
        approach_cc = self._checker(scene, exclude_target=True, hard_only=cfg.soft_obstacles,
                                    margin=cfg.approach_margins[0], exact=True)
        # Foliage clearance only scores headings (brushing a leaf or stem is allowed).
        soft_cc = (self._checker(scene, exclude_target=True, hard_only=False, margin=0.0, exact=True)
                   if cfg.soft_obstacles and cfg.soft_clearance_weight > 0 else None)
        self.info["planning_s"] += time.perf_counter() - t_model
        yaw_now = float(self.kin.fk(q_now, check_limits=False)[5])
        ray = math.atan2(pick[1], pick[0])
        span = math.radians(cfg.heading_span_deg)
        wide = math.radians(max(cfg.wide_heading_span_deg, cfg.heading_span_deg))
        n_wide = max(2, round(cfg.heading_samples * (wide - span) / max(span, 1e-6) / 2))
        yaw_sets = [ray + np.linspace(-span, span, cfg.heading_samples)]
        if wide > span:  # only when nothing within the normal span is feasible: the sides
            outer = np.linspace(span, wide, n_wide + 1)[1:]
            yaw_sets.append(ray + np.concatenate([outer, -outer]))
        # score, yaw, pre-grasp q, segments [(phase name, joint line, gripper opening)], primitive
        candidates: list[tuple[float, float, np.ndarray, list[tuple[str, np.ndarray, float]], str]] = []
        any_ik = False
        t_ik = 0.0
        t_check = 0.0
        opening = self.spec.gripper_max_opening
        # Another berry's stub near the target's: fingers that brush it swing it into the jaws, so
        # narrower jaws (at most near_stub_opening) are tried before the wide ones.
        t = scene.target_berry
        near_stub = t is not None and any(
            i != scene.target and float(np.linalg.norm(b.picking_point - pick)) < cfg.near_stub_radius
            for i, b in enumerate(scene.berries))
        openings = opening_order(cfg, near_stub, self._missed_openings)
        self.info["near_stub"] = bool(near_stub)
        for yaws in yaw_sets:
            lines_by_dz: dict[float, list[tuple[float, np.ndarray, np.ndarray]]] = {}
            clear_cache: dict[tuple[float, float, int], float] = {}
            # Preference cascade: clear of other fruit if possible, else tolerating slight contact;
            # then the widest opening, then the lowest grasp on the stub. All headings are scored
            # at each level and the first level with a feasible approach wins.
            for margin in cfg.approach_margins:
                for opening in openings:
                    approach_cc.set_gripper(opening)
                    if soft_cc is not None:
                        soft_cc.set_gripper(opening)
                    for dz in cfg.grasp_height_offsets:
                        if dz not in lines_by_dz:
                            t0 = time.perf_counter()
                            lines_by_dz[dz] = []
                            for yaw in yaws:
                                h = np.array([math.cos(yaw), math.sin(yaw), 0.0])
                                grasp_pt = pick + np.array([0.0, 0.0, dz])
                                pre = grasp_pt - cfg.pregrasp_distance * h
                                grasp = grasp_pt + cfg.approach_overshoot * h
                                for q_pre in ik_goals(self.kin, *pre, float(yaw), q_ref=q_now):
                                    try:
                                        line = cartesian_line(self.kin, q_pre, grasp, float(yaw), step=0.01)
                                    except PlanningError:
                                        continue
                                    lines_by_dz[dz].append((float(yaw), q_pre, line))
                            t_ik += time.perf_counter() - t0
                        t1 = time.perf_counter()
                        # clearances do not depend on the margin level: each line's once, all in one call
                        missing = [k for k in range(len(lines_by_dz[dz])) if (opening, dz, k) not in clear_cache]
                        if missing:
                            found = approach_cc.clearance_lines([lines_by_dz[dz][k][2] for k in missing])
                            clear_cache.update({(opening, dz, k): float(v) for k, v in zip(missing, found)})
                        for k, (yaw, q_pre, line) in enumerate(lines_by_dz[dz]):
                            any_ik = True
                            clear = clear_cache[(opening, dz, k)]
                            fruit_in, stems_in = self._jaws_clutter(scene, line[-1], yaw, opening)
                            if fruit_in > cfg.jaw_fruit_max:
                                continue  # another fruit's stub would end between the jaws (multi-pick)
                            prim = "straight"
                            if stems_in > cfg.jaw_stem_max:
                                # stems across the jaws: come in above them and press them down (the
                                # straight line's clearance does not matter then, the descent's does)
                                alt = self._push_down_line(q_now, line[-1], yaw, opening, approach_cc, margin)
                                if alt is None:
                                    continue
                                clear = float(np.min(approach_cc.clearance_batch(alt)))
                                q_pre, line, prim = alt[0], alt, "push_down"
                            elif clear < margin:
                                continue
                            score = min(clear, 0.02) - cfg.heading_change_weight * abs(
                                float(wrap_angle(yaw - yaw_now)))
                            if soft_cc is not None:
                                soft = float(np.min(soft_cc.clearance_batch(line)))
                                score += cfg.soft_clearance_weight * min(max(soft, -0.02), 0.01)
                            candidates.append((score, yaw, q_pre, [("approach", line, opening)], prim))
                        t_check += time.perf_counter() - t1
                        if candidates:
                            self.info["grasp_height_offset"] = dz
                            break
                    if candidates:
                        self.info["approach_opening"] = opening
                        break
                if candidates:
                    self.info["approach_margin"] = margin
                    break
            if candidates:
                self.info["heading_set"] = "normal" if yaws is yaw_sets[0] else "wide"
                break
        self.info["planning_s"] += t_check
        self.info["ik_s"] += t_ik
        if not any_ik:
            self._give_up("no_ik", f"no IK solution for a pre-grasp/grasp of {np.round(pick, 4).tolist()}")
            return False
        if not candidates and cfg.push_aside:
            t1 = time.perf_counter()
            candidates = self._push_aside_candidates(scene, pick, q_now, yaw_sets[0], yaw_now)
            if not candidates and cfg.drag_target:
                candidates = self._drag_candidates(scene, pick, q_now, yaw_sets[0], yaw_now)
            self.info["planning_s"] += time.perf_counter() - t1
        if not candidates:
            self._give_up("approach_blocked", "every approach heading collides with a berry or the gutter")
            return False
        candidates.sort(key=lambda c: -c[0])
        queue: list[_Phase] = []
        t_plan = time.perf_counter()
        chosen = None
        if transit:
            levels = self._transit_levels(scene)
            transit_cc = self._transit_checker(scene, **levels[0])
            q_start = q_now
            if not transit_cc.is_valid(q_now):
                # The start pose touches the (inflated) perceived scene: back straight out first.
                escape = self._escape_line(q_now, transit_cc)
                if escape is None:
                    transit_cc = self._transit_checker(scene, exclude_target=True)
                    escape = self._escape_line(q_now, transit_cc)
                if escape is None:
                    self.info["planning_s"] += time.perf_counter() - t_plan
                    self._give_up("start_in_collision", "the start pose collides with the perceived scene")
                    return False
                if len(escape) > 1:
                    queue.append(_Phase("escape", self._line_plan(escape, 0.08, self.spec.gripper_max_opening,
                                                                  "escape")))
                q_start = escape[-1]
            last_error: PlanningError | None = None
            # The full model first; if the pre-grasp or the path needs it, the lower levels of
            # _transit_levels (the path ends 7 cm in front of the target).
            checkers = [transit_cc]
            for _, yaw, q_pre, segments, prim in candidates[:cfg.transit_candidates]:
                for k, level in enumerate(levels):
                    if k == len(checkers):
                        checkers.append(self._transit_checker(scene, **level))
                    cc = checkers[k]
                    if not cc.is_valid(q_start):
                        continue
                    path = self._via_path(q_start, q_pre, yaw, cc)
                    if path is None:
                        try:
                            path = self._plan_motion(q_start, q_pre, cc)
                        except PlanningError as exc:
                            last_error = exc
                            continue
                    chosen = (yaw, q_pre, segments, prim)
                    queue.append(_Phase("transit", time_parameterize(path, self.spec.joint_velocity, cfg.planner,
                                                                     gripper=segments[0][2], label="transit")))
                    break
                if chosen is not None:
                    break
            self.info["planning_s"] += time.perf_counter() - t_plan
            if chosen is None:
                self._give_up("no_plan", str(last_error))
                return False
        else:
            _, yaw, q_pre, segments, prim = candidates[0]
            chosen = (yaw, q_pre, segments, prim)
            # From the current pose, a straight line to the new pre-grasp (short correction).
            t0 = time.perf_counter()
            try:
                corr = cartesian_line(self.kin, q_now, self.kin.fk(q_pre, check_limits=False)[:3], yaw, step=0.005)
            except PlanningError:
                corr = np.array([q_now, q_pre])
            self.info["planning_s"] += time.perf_counter() - t0
            queue.append(_Phase("transit", self._line_plan(corr, 0.08, segments[0][2], "correct")))
        yaw, q_pre, segments, prim = chosen
        h = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        self._target = {"pick": pick.copy(), "yaw": yaw, "heading": h}
        if scene.target_berry is not None:
            self._target.update(centre=scene.target_berry.centre.copy(), radius=float(scene.target_berry.radius))
        self.info["heading"] = round(yaw, 4)
        self._opening = segments[-1][2]
        self.info["primitive"] = prim
        self.info["approach_opening"] = self._opening
        self.info.setdefault("plan_history", []).append(
            [prim, round(float(self._opening), 4), round(float(yaw), 3), bool(near_stub)])
        queue += self._grasp_phases(segments, yaw, h, lift=prim == "push_down", scene=scene)
        self._queue = queue
        self._phase = "execute"
        self.info["phase"] = "transit"
        return True

    def _drag_candidates(self, scene: SceneEstimate, pick: np.ndarray, q_now: np.ndarray, yaws: np.ndarray,
                         yaw_now: float) -> list:
        """Every heading blocked for open jaws: capture the stub loosely and drag it off its neighbour."""
        cfg = self.config
        t = scene.target_berry
        others = [(i, b) for i, b in enumerate(scene.berries) if i != scene.target]
        if not others:
            return []
        i, nb = min(others, key=lambda ib: float(np.linalg.norm(ib[1].centre - t.centre)) - ib[1].radius)
        near = np.array([b.centre for _, b in others if np.linalg.norm(b.centre - t.centre) - b.radius < 0.05]
                        or [nb.centre])
        free = self._checker(scene, exclude_target=True, hard_only=cfg.soft_obstacles,
                             margin=cfg.approach_margins[-1], exact=True, exclude_berries=(i,))
        full = self._checker(scene, exclude_target=True, hard_only=cfg.soft_obstacles,
                             margin=cfg.approach_margins[-1], exact=True)
        opening = cfg.primitives.drag_opening
        free.set_gripper(opening)
        full.set_gripper(opening)
        out = []
        grasp_pt = pick + np.array([0.0, 0.0, cfg.grasp_height_offsets[0]])
        for yaw in yaws:
            h = np.array([math.cos(yaw), math.sin(yaw), 0.0])
            path = drag_target(grasp_pt + cfg.approach_overshoot * h, float(yaw), cfg.pregrasp_distance, near,
                               cfg.primitives)
            found = self._joint_path(path, float(yaw), q_now)
            if found is None:
                continue
            line, marks = found
            app, drag = line[:marks[1] + 1], line[marks[1]:]
            clear = float(np.min(full.clearance_batch(app)))
            if clear < cfg.approach_margins[-1] or float(np.min(free.clearance_batch(drag))) < cfg.approach_margins[-1]:
                continue
            score = min(clear, 0.02) - cfg.heading_change_weight * abs(float(wrap_angle(yaw - yaw_now)))
            out.append((score, float(yaw), line[0], [("approach", app, opening), ("drag", drag, opening)],
                        "drag_target"))
        out.sort(key=lambda c: -c[0])
        return out

    def _pull_offset(self, p_grasp: np.ndarray, h: np.ndarray) -> np.ndarray:
        """The pull's displacement: back and down unless the held fruit would sweep into a neighbour.

        Candidates (back-down, back, back-up, back-left/right-down) are scored by the smallest gap
        between the held fruit (the target's fitted sphere, carried with the jaws) and the other
        perceived berries along the pull; the first with ``pull_clearance`` wins, else the best.
        """
        cfg = self.config
        d, drop = cfg.pull_distance, cfg.pull_drop
        lat = np.array([-h[1], h[0], 0.0])
        z = np.array([0.0, 0.0, 1.0])
        options = [-d * h - drop * z, -d * h, -d * h + 0.5 * drop * z,
                   -d * h + 0.5 * d * lat - 0.5 * drop * z, -d * h - 0.5 * d * lat - 0.5 * drop * z]
        scene = self._scene
        t = scene.target_berry if scene is not None else None
        if t is None or len(scene.berries) < 2:
            return options[0]
        others = [b for i, b in enumerate(scene.berries) if i != scene.target]
        oc = np.array([b.centre for b in others])
        orad = np.array([b.radius for b in others])
        fruit0 = p_grasp + (t.centre - t.picking_point)
        best, best_gap = options[0], -math.inf
        for off in options:
            path = fruit0 + np.linspace(0.15, 1.0, 8)[:, None] * off
            gap = float(np.min(np.linalg.norm(path[:, None, :] - oc[None], axis=2) - orad[None] - t.radius))
            if gap >= cfg.pull_clearance:
                best, best_gap = off, gap
                break
            if gap > best_gap:
                best, best_gap = off, gap
        self.info["pull"] = [round(float(v), 3) for v in best]
        self.info["pull_gap_m"] = round(best_gap, 4)
        return best

    def _jaws_clutter(self, scene: SceneEstimate, q_grasp: np.ndarray, yaw: float, opening: float) -> tuple[int, int]:
        """Perceived points between the jaws at the grasp: (other fruit, stems and leaves).

        The target's fruit and its own stub (a vertical column above the picking point) do not count.
        """
        t = scene.target_berry
        cfg = self.config
        tool = self.kin.fk(q_grasp, check_limits=False)[:3]
        m = cfg.stub_margin
        near = self._near_target(scene)
        points, labels = near.cloud(tool, self._jaw_reach(max(opening + 2 * m, cfg.stem_check_opening)))
        # the space a jaw at least 30 mm wide sweeps, a little past the tips (stems are swept in);
        # the jaws' own space (``inside``) lies within it
        wide = points_in_jaws(points, tool, yaw, max(opening, cfg.stem_check_opening), self.spec, tip_margin=0.005)
        pw, lw = points[wide], labels[wide]
        rel = pw - t.picking_point
        own_stub = (np.hypot(rel[:, 0], rel[:, 1]) < cfg.own_stub_radius) & (rel[:, 2] > -0.012)
        on_target = (lw == scene.target) | (np.linalg.norm(pw - t.centre, axis=1) < 1.1 * t.radius)
        other = ~own_stub & ~on_target
        inside = points_in_jaws(pw, tool, yaw, opening, self.spec)
        fruit = int(np.count_nonzero(other & inside & (lw >= 0)))
        # another berry's stub (its estimated picking point) between or just beside the jaws
        if len(near.stubs):
            fruit += 10 * int(np.count_nonzero(points_in_jaws(near.stubs, tool, yaw, opening + 2 * m, self.spec,
                                                              inset=0.0, half_height=0.015, tip_margin=m)))
        return fruit, int(np.count_nonzero(other & (lw < 0)))

    def _jaw_reach(self, width: float, tip_margin: float = 0.005, half_height: float = 0.01) -> float:
        """Farthest a point between jaws of ``width`` (any inset, up to ``tip_margin`` past the tips) lies from the tool point."""
        sp = self.spec
        x = max(sp.tcp_offset - sp.palm_length, sp.palm_length + sp.finger_length - sp.tcp_offset + tip_margin)
        return math.hypot(x, width / 2, half_height)

    def _near_target(self, scene: SceneEstimate) -> _NearTarget:
        """What the jaw checks read of ``scene``, made once per scene."""
        if self._near is None or self._near.scene is not scene:
            self._near = _NearTarget.of(scene)
        return self._near

    def _push_down_line(self, q_ref: np.ndarray, q_grasp: np.ndarray, yaw: float, opening: float,
                        approach_cc: CollisionChecker, margin: float) -> np.ndarray | None:
        """Joints of the push-down approach to the grasp (None if unreachable or it hits fruit)."""
        grasp = self.kin.fk(q_grasp, check_limits=False)[:3]
        path = push_down(grasp, yaw, self.config.pregrasp_distance, opening, self.config.primitives,
                         stub_depth=self.config.approach_overshoot)
        sols = ik_goals(self.kin, *path.points[0], yaw, q_ref=q_ref)
        if not sols:
            return None
        try:
            line, _ = joint_path(self.kin, sols[0], path, step=0.01)
        except PlanningError:
            return None
        if float(np.min(approach_cc.clearance_batch(line))) < margin:
            return None
        return line

    def _push_aside_candidates(self, scene: SceneEstimate, pick: np.ndarray, q_now: np.ndarray, yaws: np.ndarray,
                               yaw_now: float) -> list:
        """Every heading blocked: sweep the berry hanging in the corridor aside with the closed hand."""
        cfg = self.config
        out = []
        grasp_pt = pick + np.array([0.0, 0.0, cfg.grasp_height_offsets[0]])
        for yaw in sorted(yaws, key=lambda y: abs(float(wrap_angle(y - yaw_now)))):
            h = np.array([math.cos(yaw), math.sin(yaw), 0.0])
            lat = np.array([-h[1], h[0], 0.0])
            blockers = []
            for i, b in enumerate(scene.berries):
                if i == scene.target:
                    continue
                rel = b.centre - grasp_pt
                along, side = float(rel @ h), float(rel @ lat)
                if -cfg.pregrasp_distance < along < 0.0 and abs(side) < b.radius + 0.02 and \
                        abs(rel[2]) < b.radius + 0.012:
                    blockers.append((along, side, i, b))
            if len(blockers) != 1:
                continue  # nothing, or more than one berry to move: not this heading
            _, side, i, b = blockers[0]
            blocker_free = self._checker(scene, exclude_target=True, hard_only=cfg.soft_obstacles,
                                         margin=cfg.approach_margins[-1], exact=True, exclude_berries=(i,))
            # push towards the side the berry already leans to first
            for direction in ((1.0, -1.0) if side >= 0 else (-1.0, 1.0)):
                for opening in cfg.approach_openings[::-1]:
                    path = push_aside(grasp_pt + cfg.approach_overshoot * h, float(yaw), cfg.pregrasp_distance,
                                      opening, b.centre, b.radius, direction, cfg.primitives)
                    found = self._joint_path(path, float(yaw), q_now)
                    if found is None:
                        continue
                    line, marks = found
                    push_line, app_line = line[:marks[2] + 1], line[marks[2]:]
                    blocker_free.set_gripper(0.0)
                    if float(np.min(blocker_free.clearance_batch(push_line))) < cfg.approach_margins[0]:
                        continue  # the sweep would hit something else
                    blocker_free.set_gripper(opening)
                    clear = float(np.min(blocker_free.clearance_batch(app_line)))
                    if clear < cfg.approach_margins[-1]:
                        continue
                    fruit_in, _ = self._jaws_clutter(scene, app_line[-1], float(yaw), opening)
                    if fruit_in > cfg.jaw_fruit_max:
                        continue
                    score = min(clear, 0.02) - cfg.heading_change_weight * abs(float(wrap_angle(yaw - yaw_now)))
                    out.append((score, float(yaw), line[0], [("push", push_line, 0.0), ("approach", app_line, opening)],
                                "push_aside"))
                    break
        out.sort(key=lambda c: -c[0])
        return out

    def _joint_path(self, path: ToolPath, yaw: float, q_ref: np.ndarray) -> tuple[np.ndarray, list[int]] | None:
        """Joints along a primitive's tool path from the IK solution nearest ``q_ref``, or None."""
        sols = ik_goals(self.kin, *path.points[0], yaw, q_ref=q_ref)
        if not sols:
            return None
        try:
            return joint_path(self.kin, sols[0], path, step=0.01)
        except PlanningError:
            return None

    def _plan_motion(self, q_from: np.ndarray, q_to: np.ndarray, cc: CascadeChecker) -> np.ndarray:
        """An OMPL joint path from ``q_from`` to ``q_to`` valid for ``cc`` (its segments checked in batches)."""
        res = self.config.planner.resolution
        self.info["plans"] += 1
        path, _ = plan_joint_motion(q_from, [q_to], cc.is_valid, self.spec.joint_lower, self.spec.joint_upper,
                                    self.config.planner,
                                    segment_valid=lambda a, b: cc.segment_valid(a, b, res),
                                    segments_valid=lambda segs: cc.segments_valid(segs, res),
                                    seed=self._plan_seed + self.info["plans"])
        return path

    def _via_path(self, q_start: np.ndarray, q_pre: np.ndarray, yaw: float,
                  cc: CascadeChecker) -> np.ndarray | None:
        """Cheap paths before sampling: direct, or through a point backed off behind the pre-grasp.

        Most transits are short moves in front of the plant; backing off along the approach
        heading first (as a person does) clears the fruit in front without a search.
        """
        step = self.config.planner.resolution
        if cc.segment_valid(q_start, q_pre, step):
            return np.array([q_start, q_pre])
        p_pre = self.kin.fk(q_pre, check_limits=False)[:3]
        p_start = self.kin.fk(q_start, check_limits=False)[:3]
        h = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        for back in self.config.via_backoffs:
            via_p = p_pre - back * h
            for z in (p_pre[2], p_start[2]):
                sols = ik_goals(self.kin, via_p[0], via_p[1], z, yaw, q_ref=q_pre)
                for q_via in sols[:2]:
                    if cc.segment_valid(q_start, q_via, step) and cc.segment_valid(q_via, q_pre, step):
                        return np.array([q_start, q_via, q_pre])
        return None

    def _escape_line(self, q_now: np.ndarray, checker: CollisionChecker | CascadeChecker) -> np.ndarray | None:
        """Joints backing the tool straight out along its heading until the checker is satisfied."""
        if checker.is_valid(q_now):
            return np.array([q_now])
        pose = self.kin.fk(q_now, check_limits=False)
        back = -np.array([math.cos(pose[5]), math.sin(pose[5]), 0.0])
        for d in (0.02, 0.04, 0.06, 0.08):
            try:
                line = cartesian_line(self.kin, q_now, pose[:3] + d * back, float(pose[5]), step=0.01)
            except PlanningError:
                return None
            if checker.is_valid(line[-1]):
                return line
        return None

    def _line_plan(self, line: np.ndarray, speed: float, gripper: float, label: str) -> Plan:
        p = np.array([self.kin.fk(q, check_limits=False)[:3] for q in line])
        seg_t = np.linalg.norm(np.diff(p, axis=0), axis=1) / speed
        return time_parameterize(line, self.spec.joint_velocity, self.config.planner, gripper=gripper, label=label,
                                 stop_at_waypoints=False, segment_min_time=seg_t)

    def _grasp_phases(self, segments: list[tuple[str, np.ndarray, float]], yaw: float,
                      h: np.ndarray, lift: bool = False, scene: SceneEstimate | None = None) -> list[_Phase]:
        """Approach segments, close, pull (back and down; up and back with ``lift``: the stems a
        push-down pressed below the jaws stay below the held fruit), withdraw out of the plant
        (:meth:`_withdraw_line`; the straight retreat without a ``scene``)."""
        cfg = self.config
        phases = [_Phase(name, self._line_plan(seg, cfg.approach_speed, g, name)) for name, seg, g in segments]
        line = segments[-1][1]
        q_grasp = line[-1]
        hold = Plan(waypoints=np.array([q_grasp, q_grasp]), times=np.array([0.0, cfg.close_time + cfg.close_dwell]),
                    gripper=0.0, seg_rate=np.array([1.0]), seg_accel=np.array([math.inf]), label="close")
        phases.append(_Phase("close", hold))
        p_grasp = self.kin.fk(q_grasp, check_limits=False)[:3]
        if lift:
            pull_end = p_grasp - cfg.lift_pull_back * h + np.array([0.0, 0.0, cfg.lift_pull_up])
        else:
            pull_end = p_grasp + self._pull_offset(p_grasp, h)
        try:
            pull = cartesian_line(self.kin, q_grasp, pull_end, yaw, step=0.005)
            speed = float(np.linalg.norm(pull_end - p_grasp)) / cfg.pull_time
            phases.append(_Phase("pull", self._line_plan(pull, speed, 0.0, "pull")))
            retreat = self._withdraw_line(pull[-1], pull_end, yaw, h, scene, lift=lift)
            length = float(np.linalg.norm(self.kin.fk(retreat[-1], check_limits=False)[:3] - pull_end))
            speed = max(cfg.retreat_distance / cfg.retreat_time, length / (2 * cfg.retreat_time))
            phases.append(_Phase("retreat", self._line_plan(retreat, speed, 0.0, "retreat")))
        except PlanningError:
            # Pull straight back along the heading only, within reach.
            back = cartesian_line(self.kin, q_grasp, p_grasp - cfg.pull_distance * h, yaw, step=0.005)
            phases.append(_Phase("pull", self._line_plan(back, cfg.pull_distance / cfg.pull_time, 0.0, "pull")))
        return phases

    def _withdraw_line(self, q_from: np.ndarray, p_from: np.ndarray, yaw: float, h: np.ndarray,
                       scene: SceneEstimate | None, lift: bool = False) -> np.ndarray:
        """Joints of the withdrawal from the pull's end, out of the plant.

        Without ``lift``: the straight retreat along the heading when the perceived scene (the target left
        out, other stubs in) keeps ``withdraw_clearance`` along its second half and at its end (the start
        lies among the stems the pull left the arm in, so it does not count), else the candidate move
        (back, back-down, down, back-sideways at 6/9/12 cm) whose second half and end are clearest. After
        a push-down (``lift``) 6 cm up-and-back comes first: the stems the push pressed ride on the jaws,
        which the scene perceived before the pick cannot show (development episodes of State 3: 13 of 14
        retention successes withdrawn that way, none with the straight retreat). Raises PlanningError if
        the straight retreat is unreachable.
        """
        cfg = self.config
        straight = cartesian_line(self.kin, q_from, p_from - cfg.retreat_distance * h, yaw, step=0.005)
        if scene is None or scene.target_berry is None:
            return straight
        up, side = np.array([0.0, 0.0, 1.0]), np.array([-h[1], h[0], 0.0])
        # After a push-down the pressed stems lie under the jaws: up and back first, over them.
        dirs = [(-h + up) / math.sqrt(2), -h, up] if lift else [-h, (-h - up) / math.sqrt(2), -up]
        dirs += [(-h + side) / math.sqrt(2), (-h - side) / math.sqrt(2)]
        lines = [] if lift else [straight]
        for offset in (d * length for length in (0.06, 0.09, 0.12) for d in dirs):
            try:
                lines.append(cartesian_line(self.kin, q_from, p_from + offset, yaw, step=0.005))
            except PlanningError:
                continue
        if not lines:
            return straight
        exact = self._checker(scene, exclude_target=True, hard_only=False, exact=True, extra=self._stub_spheres(scene))
        exact.set_gripper(0.0)
        tails = exact.clearance_lines([ln[len(ln) // 2:] for ln in lines])
        ends = exact.clearance_lines([ln[-1:] for ln in lines])
        if min(tails[0], ends[0]) >= cfg.withdraw_clearance:
            return lines[0]
        lengths = [float(np.linalg.norm(self.kin.fk(ln[-1], check_limits=False)[:3] - p_from)) for ln in lines]
        score = (np.minimum(tails, cfg.withdraw_clearance) + 0.3 * np.minimum(ends, 2 * cfg.withdraw_clearance)
                 - 0.05 * np.asarray(lengths))
        best = int(np.argmax(score))
        self.info["withdrawal"] = {"candidate": best, "clearance": round(float(tails[best]), 4)}
        return lines[best]

    # ---- verification at the pre-grasp -----------------------------------------------------------
    def _fragmented(self, scene: SceneEstimate, match: BerryDetection) -> bool:
        """True when the re-perceived target looks like a fragment of the planned one: its fitted
        sphere much smaller (``verify_min_radius_ratio``), joined from fragments by perception, or
        another detection's centre inside the planned target's sphere (one fruit seen as two)."""
        centre, radius = self._target.get("centre"), self._target.get("radius")
        if centre is None or radius is None:
            return False
        if match.radius < self.config.verify_min_radius_ratio * radius or match.fragments > 1:
            return True
        inside = [b for b in scene.berries if float(np.linalg.norm(b.centre - centre)) < radius]
        return len(inside) > 1

    def _verify(self, obs: Observation) -> None:
        """From the pre-grasp, look again; if the target moved, re-plan the approach."""
        cfg = self.config
        scene = self._perceive(obs, fatal=False)
        self._phase = "execute"
        if scene is None:
            self._queue = self._pending_grasp
            return
        old = self._target.get("pick")
        if scene.target_berry is None or old is None:
            # The target left the view (occluded at close range): keep the original plan.
            self._queue = self._pending_grasp
            return
        # Match the target: the ripe detection nearest the old estimate.
        ripe = [(i, b) for i, b in enumerate(scene.berries) if b.ripe]
        i, b = min(ripe, key=lambda ib: float(np.linalg.norm(ib[1].picking_point - old)))
        moved = float(np.linalg.norm(b.picking_point - old))
        self.info["verify_shift_m"] = round(moved, 5)
        if moved > 0.03:
            self._queue = self._pending_grasp  # a different berry: keep the original target
            return
        if self._fragmented(scene, b):
            # Close up, stems across the fruit split it into smaller "berries": the estimate (and
            # the phantom neighbour beside it) is worse than the one planned with; keep the plan.
            self.info["verify_fragmented"] = True
            self._queue = self._pending_grasp
            return
        if moved <= cfg.replan_distance or self.info["replans"] >= cfg.max_replans:
            self._queue = self._pending_grasp
            return
        scene.target = i
        self.info["replans"] += 1
        self._scene = scene
        if not self._plan_pick(obs, scene, b.picking_point, transit=False):
            return
