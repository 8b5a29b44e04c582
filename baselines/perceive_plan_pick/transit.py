"""Transit to the pre-grasp: out of a start pose that touches the scene, then direct, via a backed-off
point, or by OMPL, over the transit models of :meth:`SceneModels.transit_levels` in turn.

:class:`TransitPlanner` tries the best few approach candidates (``transit_candidates``) and returns
the phases to queue before the grasp, or why there is none. The OMPL call is the policy's
(``plan_motion``): it numbers the episode's plans, and each plan's seed follows from that number.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from baselines.perceive_plan_pick.collision import CascadeChecker, CollisionChecker
from baselines.perceive_plan_pick.config import PickConfig
from baselines.perceive_plan_pick.grasp_planning import Candidate, NamedPlan
from baselines.perceive_plan_pick.perception import SceneEstimate
from baselines.perceive_plan_pick.planner import (
    PlanningError,
    cartesian_line,
    ik_goals,
    time_parameterize,
    tool_speed_plan,
)
from baselines.perceive_plan_pick.scene_model import SceneModels
from robot.kinematics import ScaraKinematics
from robot.model import ScaraSpec

MotionPlanner = Callable[[np.ndarray, np.ndarray, CascadeChecker], np.ndarray]


@dataclass
class Transit:
    """The transit found: its phases (an escape first if the start touched the scene), the candidate
    it reaches, or ``failure`` (give-up reason, detail) when there is none."""

    phases: list[NamedPlan] = field(default_factory=list)
    chosen: Candidate | None = None
    failure: tuple[str, str] | None = None


class TransitPlanner:
    """Joint paths from the arm's pose to an approach candidate's pre-grasp, collision-checked
    against the perceived scene."""

    def __init__(self, spec: ScaraSpec, kin: ScaraKinematics, config: PickConfig, models: SceneModels,
                 plan_motion: MotionPlanner) -> None:
        self.spec = spec
        self.kin = kin
        self.config = config
        self.models = models
        self.plan_motion = plan_motion

    def plan(self, scene: SceneEstimate, q_now: np.ndarray, candidates: Sequence[Candidate]) -> Transit:
        """The first of the best ``transit_candidates`` candidates reachable from ``q_now``."""
        cfg = self.config
        out = Transit()
        levels = self.models.transit_levels(scene)
        transit_cc = self.models.transit_checker(scene, **levels[0])
        q_start = q_now
        if not transit_cc.is_valid(q_now):
            # The start pose touches the (inflated) perceived scene: back straight out first.
            escape = self.escape_line(q_now, transit_cc)
            if escape is None:
                transit_cc = self.models.transit_checker(scene, exclude_target=True)
                escape = self.escape_line(q_now, transit_cc)
            if escape is None:
                out.failure = ("start_in_collision", "the start pose collides with the perceived scene")
                return out
            if len(escape) > 1:
                out.phases.append(("escape", tool_speed_plan(self.kin, escape, 0.08, cfg.planner,
                                                             gripper=self.spec.gripper_max_opening, label="escape")))
            q_start = escape[-1]
        last_error: PlanningError | None = None
        # The full model first; if the pre-grasp or the path needs it, the lower levels of
        # transit_levels (the path ends 7 cm in front of the target).
        checkers = [transit_cc]
        for cand in candidates[:cfg.transit_candidates]:
            for k, level in enumerate(levels):
                if k == len(checkers):
                    checkers.append(self.models.transit_checker(scene, **level))
                cc = checkers[k]
                if not cc.is_valid(q_start):
                    continue
                path = self.via_path(q_start, cand.q_pre, cand.yaw, cc)
                if path is None:
                    try:
                        path = self.plan_motion(q_start, cand.q_pre, cc)
                    except PlanningError as exc:
                        last_error = exc
                        continue
                out.chosen = cand
                out.phases.append(("transit", time_parameterize(path, self.spec.joint_velocity, cfg.planner,
                                                                gripper=cand.segments[0][2], label="transit")))
                return out
        out.failure = ("no_plan", str(last_error))
        return out

    def correction(self, q_now: np.ndarray, cand: Candidate) -> NamedPlan:
        """From the current pose, a straight line to a re-planned pre-grasp (a short correction)."""
        try:
            corr = cartesian_line(self.kin, q_now, self.kin.fk(cand.q_pre, check_limits=False)[:3], cand.yaw,
                                  step=0.005)
        except PlanningError:
            corr = np.array([q_now, cand.q_pre])
        return "transit", tool_speed_plan(self.kin, corr, 0.08, self.config.planner, gripper=cand.segments[0][2],
                                          label="correct")

    def via_path(self, q_start: np.ndarray, q_pre: np.ndarray, yaw: float,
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

    def escape_line(self, q_now: np.ndarray, checker: CollisionChecker | CascadeChecker) -> np.ndarray | None:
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
