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
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from baselines.perceive_plan_pick.collision import CascadeChecker, SphereObstacle
from baselines.perceive_plan_pick.config import PickConfig
from baselines.perceive_plan_pick.grasp_planning import (
    Candidate,
    GraspPlanner,
    heading_unit,
    jaw_reach,
    opening_order,
    out_of_workspace,
)
from baselines.perceive_plan_pick.perception import BerryDetection, PerceptionError, SceneEstimate, perceive
from baselines.perceive_plan_pick.planner import (
    Plan,
    PlanningError,
    cartesian_line,
    plan_joint_motion,
    time_parameterize,
    tool_speed_plan,
)
from baselines.perceive_plan_pick.scene_model import NearTarget, SceneModels, arm_point_filter
from baselines.perceive_plan_pick.target import fused_views, looks_fragmented, match_target, target_problem
from baselines.perceive_plan_pick.transit import TransitPlanner
from baselines.perceive_plan_pick.viewpoints import Viewpoint, hidden_focus, plan_viewpoints
from robot.interface import Observation, make_action
from robot.kinematics import ScaraKinematics
from robot.model import DEFAULT_SPEC, ScaraSpec

__all__ = ["REASONS", "PerceivePlanPickPolicy", "PickConfig", "opening_order"]

log = logging.getLogger(__name__)

REASONS: tuple[str, ...] = ("completed", "no_camera", "no_depth", "no_ripe_berry", "target_not_visible",
                            "target_out_of_workspace",
                            "no_ik", "approach_blocked", "no_plan", "start_in_collision", "internal_error")

DEFAULT_CONFIG = PickConfig()


@dataclass
class _Phase:
    name: str
    plan: Plan
    t: float = 0.0
    settle: float = 0.0


class PerceivePlanPickPolicy:
    """Detect -> point cloud -> picking point -> OMPL plan -> Pinocchio IK -> execute.

    The episode state lives here; the scene's collision models (:mod:`scene_model`), target choice
    (:mod:`target`), approach and grasp planning (:mod:`grasp_planning`) and the transit
    (:mod:`transit`) are asked for what they find and hold none of it.
    """

    def __init__(self, spec: ScaraSpec = DEFAULT_SPEC, config: PickConfig = DEFAULT_CONFIG) -> None:
        self.spec = spec
        self.config = config
        self.kin = ScaraKinematics(spec)
        # Coarse sphere model for transit planning (fast), fine one for the final approach.
        self.models = SceneModels(spec, config)
        self.arm, self.arm_fine = self.models.arm, self.models.arm_fine
        self.grasps = GraspPlanner(spec, self.kin, config, self.models)
        self.transits = TransitPlanner(spec, self.kin, config, self.models, self._plan_motion)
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
        self.grasps.forget_scene()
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
        back = -heading_unit(float(pose[5]))
        try:
            line = cartesian_line(self.kin, q, pose[:3] + cfg.regrasp_backoff * back, float(pose[5]), step=0.005)
        except PlanningError:
            return
        self._queue = [_Phase("backoff", tool_speed_plan(self.kin, line, cfg.approach_speed, cfg.planner,
                                                         gripper=self.spec.gripper_max_opening, label="backoff"))]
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
            scene = perceive(frame, self.config.perception,
                             self_filter=arm_point_filter(self.arm, obs.qpos, float(obs.gripper)))
        except PerceptionError as exc:
            self.info["perception_s"] += time.perf_counter() - t0
            if fatal:
                self._give_up(exc.reason, str(exc))
            return None
        self.info["perception_s"] += time.perf_counter() - t0
        return scene

    # ---- the target ------------------------------------------------------------------------------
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
        check = target_problem(scene, self._start_pose, self.config)
        if check.axis_distance is not None:
            self.info["target_axis_distance_m"] = round(check.axis_distance, 4)
        return check.problem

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
            cc = self.models.look_checker(self._fused(), vp.focus)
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
        return fused_views(self._views, self._start_pose, self.config)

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

    # ---- planning the pick ---------------------------------------------------------------------
    def _plan_pick(self, obs: Observation, scene: SceneEstimate, pick: np.ndarray, transit: bool) -> bool:
        """Choose a heading, solve IK, plan the transit (if asked) and queue approach to retreat."""
        pick = np.asarray(pick, dtype=float)
        q_now = np.asarray(obs.qpos, dtype=float)
        if out_of_workspace(self.spec, self.config, pick):
            self._give_up("target_out_of_workspace", f"picking point {np.round(pick, 4).tolist()} out of reach")
            return False
        candidates = self._approach_candidates(scene, pick, q_now)
        if candidates is None:
            return False
        if transit:
            chosen, queue = self._plan_transit(scene, q_now, candidates)
        else:
            chosen, queue = self._plan_correction(q_now, candidates[0])
        if chosen is None:
            return False
        self._queue_pick(scene, pick, chosen, queue)
        return True

    def _approach_candidates(self, scene: SceneEstimate, pick: np.ndarray,
                             q_now: np.ndarray) -> list[Candidate] | None:
        """Every way in, best first: straight or push-down, else a separation primitive (recorded in
        ``info``); None after giving up (``no_ik``, ``approach_blocked``)."""
        cfg = self.config
        search = self.grasps.approach_candidates(scene, pick, q_now, self._missed_openings)
        self.info["planning_s"] += search.model_s
        self.info["near_stub"] = bool(search.near_stub)
        self.info.update(search.level)
        self.info["planning_s"] += search.check_s
        self.info["ik_s"] += search.ik_s
        if not search.any_ik:
            self._give_up("no_ik", f"no IK solution for a pre-grasp/grasp of {np.round(pick, 4).tolist()}")
            return None
        candidates = search.candidates
        if not candidates and cfg.push_aside:
            t1 = time.perf_counter()
            candidates = self.grasps.push_aside_candidates(scene, pick, q_now, search.headings[0], search.yaw_now)
            if not candidates and cfg.drag_target:
                candidates = self.grasps.drag_candidates(scene, pick, q_now, search.headings[0], search.yaw_now)
            self.info["planning_s"] += time.perf_counter() - t1
        if not candidates:
            self._give_up("approach_blocked", "every approach heading collides with a berry or the gutter")
            return None
        candidates.sort(key=lambda c: -c[0])
        return candidates

    def _plan_transit(self, scene: SceneEstimate, q_now: np.ndarray,
                      candidates: list[Candidate]) -> tuple[Candidate | None, list[_Phase]]:
        """The transit to the best reachable candidate's pre-grasp; (None, []) after giving up."""
        t_plan = time.perf_counter()
        found = self.transits.plan(scene, q_now, candidates)
        self.info["planning_s"] += time.perf_counter() - t_plan
        if found.failure is not None:
            self._give_up(*found.failure)
            return None, []
        return found.chosen, [_Phase(name, plan) for name, plan in found.phases]

    def _plan_correction(self, q_now: np.ndarray, best: Candidate) -> tuple[Candidate, list[_Phase]]:
        """Re-planned from the pre-grasp: a straight correction to the best candidate's pre-grasp."""
        t0 = time.perf_counter()
        name, plan = self.transits.correction(q_now, best)
        self.info["planning_s"] += time.perf_counter() - t0
        return best, [_Phase(name, plan)]

    def _queue_pick(self, scene: SceneEstimate, pick: np.ndarray, chosen: Candidate, queue: list[_Phase]) -> None:
        """Remember the planned target and queue ``queue``, then approach, close, pull and withdraw."""
        yaw, segments, prim = chosen.yaw, chosen.segments, chosen.primitive
        h = heading_unit(yaw)
        self._target = {"pick": pick.copy(), "yaw": yaw, "heading": h}
        if scene.target_berry is not None:
            self._target.update(centre=scene.target_berry.centre.copy(), radius=float(scene.target_berry.radius))
        self.info["heading"] = round(yaw, 4)
        self._opening = segments[-1][2]
        self.info["primitive"] = prim
        self.info["approach_opening"] = self._opening
        self.info.setdefault("plan_history", []).append(
            [prim, round(float(self._opening), 4), round(float(yaw), 3), self.info["near_stub"]])
        phases, notes = self.grasps.grasp_phases(segments, yaw, h, lift=prim == "push_down", scene=scene)
        self.info.update(notes)
        self._queue = queue + [_Phase(name, plan) for name, plan in phases]
        self._phase = "execute"
        self.info["phase"] = "transit"

    def _plan_motion(self, q_from: np.ndarray, q_to: np.ndarray, cc: CascadeChecker) -> np.ndarray:
        """An OMPL joint path from ``q_from`` to ``q_to`` valid for ``cc`` (its segments checked in batches),
        seeded by the episode's plan count."""
        res = self.config.planner.resolution
        self.info["plans"] += 1
        path, _ = plan_joint_motion(q_from, [q_to], cc.is_valid, self.spec.joint_lower, self.spec.joint_upper,
                                    self.config.planner,
                                    segment_valid=lambda a, b: cc.segment_valid(a, b, res),
                                    segments_valid=lambda segs: cc.segments_valid(segs, res),
                                    seed=self._plan_seed + self.info["plans"])
        return path

    # ---- verification at the pre-grasp -----------------------------------------------------------
    def _fragmented(self, scene: SceneEstimate, match: BerryDetection) -> bool:
        """True when the re-perceived target looks like a fragment of the planned one (:func:`target.looks_fragmented`)."""
        return looks_fragmented(scene, match, self._target.get("centre"), self._target.get("radius"), self.config)

    def _verify(self, obs: Observation) -> None:
        """From the pre-grasp, look again; if the target moved, re-plan the approach."""
        cfg = self.config
        scene = self._perceive(obs, fatal=False)
        self._phase = "execute"
        old = self._target.get("pick")
        if scene is None or scene.target_berry is None or old is None:
            # No view, or the target left it (occluded at close range): keep the original plan.
            self._queue = self._pending_grasp
            return
        i, b, moved = match_target(scene, old)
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
        self._plan_pick(obs, scene, b.picking_point, transit=False)

    # ---- the collaborators' answers under the names the tests know -----------------------------
    def _stub_spheres(self, scene: SceneEstimate) -> tuple[SphereObstacle, ...]:
        return self.models.stub_spheres(scene)

    def _transit_levels(self, scene: SceneEstimate) -> list[dict[str, bool]]:
        return self.models.transit_levels(scene)

    def _transit_checker(self, scene: SceneEstimate, exclude_target: bool, hard_only: bool = False,
                         stubs: bool = False) -> CascadeChecker:
        return self.models.transit_checker(scene, exclude_target, hard_only=hard_only, stubs=stubs)

    def _near_target(self, scene: SceneEstimate) -> NearTarget:
        return self.grasps.near_target(scene)

    def _jaw_reach(self, width: float, tip_margin: float = 0.005, half_height: float = 0.01) -> float:
        return jaw_reach(self.spec, width, tip_margin, half_height)
