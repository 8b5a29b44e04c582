"""Grasp and approach planning: headings, IK goals, approach candidates, the pick's phases.

:class:`GraspPlanner` finds the ways in to a picking point, best first (:meth:`GraspPlanner.approach_candidates`):
every heading in a span around the ray from the base (the wide sides only when none inside is
feasible), each pre-grasp's IK branches, a straight line to the grasp, under a preference cascade
(clear of other fruit, then tolerating slight contact; the opening order of :func:`opening_order`;
the lowest grasp on the stub first). A grasp that would trap another fruit or its stub between the
jaws is refused (:meth:`GraspPlanner.jaws_clutter`); stems between the jaws call for a push-down.
When every heading is blocked, the separation primitives' candidates (:meth:`GraspPlanner.push_aside_candidates`,
:meth:`GraspPlanner.drag_candidates`). :meth:`GraspPlanner.grasp_phases` turns the chosen candidate into
approach, close, pull (:meth:`GraspPlanner.pull_offset`) and withdrawal (:meth:`GraspPlanner.withdraw_line`).

Nothing here holds episode state but the per-scene crop the jaw checks read; the planner returns
what it found (and diagnostics) and the policy records it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Collection
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from baselines.perceive_plan_pick.collision import CollisionChecker
from baselines.perceive_plan_pick.config import PickConfig
from baselines.perceive_plan_pick.perception import SceneEstimate
from baselines.perceive_plan_pick.planner import (
    Plan,
    PlanningError,
    cartesian_line,
    ik_goals,
    tool_speed_plan,
)
from baselines.perceive_plan_pick.primitives import (
    ToolPath,
    drag_target,
    joint_path,
    points_in_jaws,
    push_aside,
    push_down,
)
from baselines.perceive_plan_pick.scene_model import NearTarget, SceneModels
from robot.kinematics import ScaraKinematics, wrap_angle
from robot.model import ScaraSpec

Segment = tuple[str, np.ndarray, float]  # (phase name, joint line, gripper opening)
NamedPlan = tuple[str, Plan]  # (phase name, its timed plan)


class Candidate(NamedTuple):
    """One way in: its score (higher first), heading, pre-grasp joints, the segments from the
    pre-grasp to the grasp, and the primitive (straight, push_down, push_aside, drag_target)."""

    score: float
    yaw: float
    q_pre: np.ndarray
    segments: list[Segment]
    primitive: str


@dataclass
class ApproachSearch:
    """What :meth:`GraspPlanner.approach_candidates` found: the straight and push-down candidates of
    the first feasible level of the cascade (``level``: its grasp height offset, opening, margin and
    heading set), whether any pre-grasp had an IK solution, and the time spent (s) building the
    models, solving IK and checking lines."""

    headings: list[np.ndarray]
    yaw_now: float
    near_stub: bool
    candidates: list[Candidate] = field(default_factory=list)
    any_ik: bool = False
    level: dict[str, Any] = field(default_factory=dict)
    model_s: float = 0.0
    ik_s: float = 0.0
    check_s: float = 0.0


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


def heading_sets(cfg: PickConfig, pick: np.ndarray) -> list[np.ndarray]:
    """The approach headings tried: ``heading_samples`` within ``heading_span_deg`` of the ray from the
    base to ``pick``, then (only when none of those is feasible) the sides out to ``wide_heading_span_deg``."""
    ray = math.atan2(pick[1], pick[0])
    span = math.radians(cfg.heading_span_deg)
    wide = math.radians(max(cfg.wide_heading_span_deg, cfg.heading_span_deg))
    n_wide = max(2, round(cfg.heading_samples * (wide - span) / max(span, 1e-6) / 2))
    yaw_sets = [ray + np.linspace(-span, span, cfg.heading_samples)]
    if wide > span:  # only when nothing within the normal span is feasible: the sides
        outer = np.linspace(span, wide, n_wide + 1)[1:]
        yaw_sets.append(ray + np.concatenate([outer, -outer]))
    return yaw_sets


def out_of_workspace(spec: ScaraSpec, cfg: PickConfig, pick: np.ndarray) -> bool:
    """True when ``pick`` is not finite, or outside the wrist's height range or the arm's reach
    (less ``workspace_margin``)."""
    r_xy = math.hypot(pick[0], pick[1])
    z_lo, z_hi = spec.wrist_z_range
    reach = spec.link1_length + spec.link2_length + spec.tcp_offset
    return not (z_lo + cfg.workspace_margin <= pick[2] <= z_hi - cfg.workspace_margin) or \
        r_xy > reach - cfg.workspace_margin or not np.all(np.isfinite(pick))


def has_near_stub(scene: SceneEstimate, pick: np.ndarray, radius: float) -> bool:
    """Another berry's stub (its picking point) within ``radius`` of the target's."""
    return scene.target_berry is not None and any(
        i != scene.target and float(np.linalg.norm(b.picking_point - pick)) < radius
        for i, b in enumerate(scene.berries))


def jaw_reach(spec: ScaraSpec, width: float, tip_margin: float = 0.005, half_height: float = 0.01) -> float:
    """Farthest a point between jaws of ``width`` (any inset, up to ``tip_margin`` past the tips) lies from the tool point."""
    x = max(spec.tcp_offset - spec.palm_length, spec.palm_length + spec.finger_length - spec.tcp_offset + tip_margin)
    return math.hypot(x, width / 2, half_height)


def heading_unit(yaw: float) -> np.ndarray:
    """The horizontal unit vector of heading ``yaw``."""
    return np.array([math.cos(yaw), math.sin(yaw), 0.0])


class GraspPlanner:
    """Approach candidates and the pick's phases for one arm (see the module's description)."""

    def __init__(self, spec: ScaraSpec, kin: ScaraKinematics, config: PickConfig, models: SceneModels) -> None:
        self.spec = spec
        self.kin = kin
        self.config = config
        self.models = models
        self._near: NearTarget | None = None

    def forget_scene(self) -> None:
        """Drop the cached crop of the last scene (a new episode)."""
        self._near = None

    def _heading_score(self, clear: float, yaw: float, yaw_now: float) -> float:
        """Clearance (capped at 2 cm) less ``heading_change_weight`` per radian of turn from now."""
        return min(clear, 0.02) - self.config.heading_change_weight * abs(float(wrap_angle(yaw - yaw_now)))

    # ---- the jaws at the grasp -----------------------------------------------------------------
    def near_target(self, scene: SceneEstimate) -> NearTarget:
        """What the jaw checks read of ``scene``, made once per scene."""
        if self._near is None or self._near.scene is not scene:
            self._near = NearTarget.of(scene)
        return self._near

    def jaws_clutter(self, scene: SceneEstimate, q_grasp: np.ndarray, yaw: float, opening: float) -> tuple[int, int]:
        """Perceived points between the jaws at the grasp: (other fruit, stems and leaves).

        The target's fruit and its own stub (a vertical column above the picking point) do not count.
        """
        t = scene.target_berry
        cfg = self.config
        tool = self.kin.fk(q_grasp, check_limits=False)[:3]
        m = cfg.stub_margin
        near = self.near_target(scene)
        points, labels = near.cloud(tool, jaw_reach(self.spec, max(opening + 2 * m, cfg.stem_check_opening)))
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

    # ---- straight and push-down approaches -----------------------------------------------------
    def approach_candidates(self, scene: SceneEstimate, pick: np.ndarray, q_now: np.ndarray,
                            missed_openings: Collection[float] = ()) -> ApproachSearch:
        """The straight (or push-down) approaches of the first feasible level, for each heading set in
        turn (the wide sides only when the normal span has none)."""
        cfg = self.config
        t_model = time.perf_counter()
        approach_cc = self.models.checker(scene, exclude_target=True, hard_only=cfg.soft_obstacles,
                                          margin=cfg.approach_margins[0], exact=True)
        # Foliage clearance only scores headings (brushing a leaf or stem is allowed).
        soft_cc = (self.models.checker(scene, exclude_target=True, hard_only=False, margin=0.0, exact=True)
                   if cfg.soft_obstacles and cfg.soft_clearance_weight > 0 else None)
        model_s = time.perf_counter() - t_model
        yaw_now = float(self.kin.fk(q_now, check_limits=False)[5])
        # Another berry's stub near the target's: fingers that brush it swing it into the jaws, so
        # narrower jaws (at most near_stub_opening) are tried before the wide ones.
        near_stub = has_near_stub(scene, pick, cfg.near_stub_radius)
        search = ApproachSearch(heading_sets(cfg, pick), yaw_now, near_stub, model_s=model_s)
        openings = opening_order(cfg, near_stub, missed_openings)
        for k, yaws in enumerate(search.headings):
            self._search_level(scene, pick, q_now, yaws, openings, approach_cc, soft_cc, search)
            if search.candidates:
                search.level["heading_set"] = "normal" if k == 0 else "wide"
                break
        return search

    def _search_level(self, scene: SceneEstimate, pick: np.ndarray, q_now: np.ndarray, yaws: np.ndarray,
                      openings: tuple[float, ...], approach_cc: CollisionChecker, soft_cc: CollisionChecker | None,
                      search: ApproachSearch) -> None:
        """One heading set's preference cascade, into ``search``: clear of other fruit if possible, else
        tolerating slight contact; then the opening order, then the lowest grasp on the stub. All
        headings are scored at each level and the first level with a feasible approach wins."""
        cfg = self.config
        lines_by_dz: dict[float, list[tuple[float, np.ndarray, np.ndarray]]] = {}
        clear_cache: dict[tuple[float, float, int], float] = {}
        for margin in cfg.approach_margins:
            for opening in openings:
                approach_cc.set_gripper(opening)
                if soft_cc is not None:
                    soft_cc.set_gripper(opening)
                for dz in cfg.grasp_height_offsets:
                    if dz not in lines_by_dz:
                        t0 = time.perf_counter()
                        lines_by_dz[dz] = self._approach_lines(pick, yaws, dz, q_now)
                        search.ik_s += time.perf_counter() - t0
                    t1 = time.perf_counter()
                    lines = lines_by_dz[dz]
                    # clearances do not depend on the margin level: each line's once, all in one call
                    missing = [k for k in range(len(lines)) if (opening, dz, k) not in clear_cache]
                    if missing:
                        found = approach_cc.clearance_lines([lines[k][2] for k in missing])
                        clear_cache.update({(opening, dz, k): float(v) for k, v in zip(missing, found)})
                    search.any_ik = search.any_ik or bool(lines)
                    search.candidates += self._line_candidates(
                        scene, lines, [clear_cache[(opening, dz, k)] for k in range(len(lines))], opening, margin,
                        q_now, search.yaw_now, approach_cc, soft_cc)
                    search.check_s += time.perf_counter() - t1
                    if search.candidates:
                        search.level.update(grasp_height_offset=dz, approach_opening=opening, approach_margin=margin)
                        return

    def _approach_lines(self, pick: np.ndarray, yaws: np.ndarray, dz: float,
                        q_now: np.ndarray) -> list[tuple[float, np.ndarray, np.ndarray]]:
        """(heading, pre-grasp joints, straight joint line to the grasp) for every heading and IK branch
        of its pre-grasp, the grasp ``dz`` up the stub from ``pick``."""
        cfg = self.config
        out = []
        for yaw in yaws:
            h = heading_unit(yaw)
            grasp_pt = pick + np.array([0.0, 0.0, dz])
            pre = grasp_pt - cfg.pregrasp_distance * h
            grasp = grasp_pt + cfg.approach_overshoot * h
            for q_pre in ik_goals(self.kin, *pre, float(yaw), q_ref=q_now):
                try:
                    line = cartesian_line(self.kin, q_pre, grasp, float(yaw), step=0.01)
                except PlanningError:
                    continue
                out.append((float(yaw), q_pre, line))
        return out

    def _line_candidates(self, scene: SceneEstimate, lines: list[tuple[float, np.ndarray, np.ndarray]],
                         clears: list[float], opening: float, margin: float, q_now: np.ndarray, yaw_now: float,
                         approach_cc: CollisionChecker, soft_cc: CollisionChecker | None) -> list[Candidate]:
        """The feasible candidates among ``lines`` at one level of the cascade, scored."""
        cfg = self.config
        out = []
        for (yaw, q_pre, line), clear in zip(lines, clears):
            fruit_in, stems_in = self.jaws_clutter(scene, line[-1], yaw, opening)
            if fruit_in > cfg.jaw_fruit_max:
                continue  # another fruit's stub would end between the jaws (multi-pick)
            prim = "straight"
            if stems_in > cfg.jaw_stem_max:
                # stems across the jaws: come in above them and press them down (the
                # straight line's clearance does not matter then, the descent's does)
                alt = self.push_down_line(q_now, line[-1], yaw, opening, approach_cc, margin)
                if alt is None:
                    continue
                clear = float(np.min(approach_cc.clearance_batch(alt)))
                q_pre, line, prim = alt[0], alt, "push_down"
            elif clear < margin:
                continue
            score = self._heading_score(clear, yaw, yaw_now)
            if soft_cc is not None:
                soft = float(np.min(soft_cc.clearance_batch(line)))
                score += cfg.soft_clearance_weight * min(max(soft, -0.02), 0.01)
            out.append(Candidate(score, yaw, q_pre, [("approach", line, opening)], prim))
        return out

    def push_down_line(self, q_ref: np.ndarray, q_grasp: np.ndarray, yaw: float, opening: float,
                       approach_cc: CollisionChecker, margin: float) -> np.ndarray | None:
        """Joints of the push-down approach to the grasp (None if unreachable or it hits fruit)."""
        grasp = self.kin.fk(q_grasp, check_limits=False)[:3]
        path = push_down(grasp, yaw, self.config.pregrasp_distance, opening, self.config.primitives,
                         stub_depth=self.config.approach_overshoot)
        found = self.joint_path(path, yaw, q_ref)
        if found is None:
            return None
        line, _ = found
        if float(np.min(approach_cc.clearance_batch(line))) < margin:
            return None
        return line

    def joint_path(self, path: ToolPath, yaw: float, q_ref: np.ndarray) -> tuple[np.ndarray, list[int]] | None:
        """Joints along a primitive's tool path from the IK solution nearest ``q_ref``, or None."""
        sols = ik_goals(self.kin, *path.points[0], yaw, q_ref=q_ref)
        if not sols:
            return None
        try:
            return joint_path(self.kin, sols[0], path, step=0.01)
        except PlanningError:
            return None

    # ---- separation primitives when every heading is blocked -----------------------------------
    def _corridor_blocker(self, scene: SceneEstimate, grasp_pt: np.ndarray, yaw: float) -> tuple[float, int] | None:
        """(side offset, index) of the one other berry hanging in the approach corridor at ``yaw``, or
        None when there is none or more than one (not a heading to sweep)."""
        cfg = self.config
        h = heading_unit(yaw)
        lat = np.array([-h[1], h[0], 0.0])
        blockers = []
        for i, b in enumerate(scene.berries):
            if i == scene.target:
                continue
            rel = b.centre - grasp_pt
            along, side = float(rel @ h), float(rel @ lat)
            if -cfg.pregrasp_distance < along < 0.0 and abs(side) < b.radius + 0.02 and \
                    abs(rel[2]) < b.radius + 0.012:
                blockers.append((side, i))
        return blockers[0] if len(blockers) == 1 else None

    def push_aside_candidates(self, scene: SceneEstimate, pick: np.ndarray, q_now: np.ndarray, yaws: np.ndarray,
                              yaw_now: float) -> list[Candidate]:
        """Every heading blocked: sweep the berry hanging in the corridor aside with the closed hand."""
        cfg = self.config
        out = []
        grasp_pt = pick + np.array([0.0, 0.0, cfg.grasp_height_offsets[0]])
        for yaw in sorted(yaws, key=lambda y: abs(float(wrap_angle(y - yaw_now)))):
            h = heading_unit(yaw)
            blocker = self._corridor_blocker(scene, grasp_pt, yaw)
            if blocker is None:
                continue  # nothing, or more than one berry to move: not this heading
            side, i = blocker
            b = scene.berries[i]
            blocker_free = self.models.checker(scene, exclude_target=True, hard_only=cfg.soft_obstacles,
                                               margin=cfg.approach_margins[-1], exact=True, exclude_berries=(i,))
            # push towards the side the berry already leans to first
            for direction in ((1.0, -1.0) if side >= 0 else (-1.0, 1.0)):
                for opening in cfg.approach_openings[::-1]:
                    path = push_aside(grasp_pt + cfg.approach_overshoot * h, float(yaw), cfg.pregrasp_distance,
                                      opening, b.centre, b.radius, direction, cfg.primitives)
                    found = self.joint_path(path, float(yaw), q_now)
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
                    fruit_in, _ = self.jaws_clutter(scene, app_line[-1], float(yaw), opening)
                    if fruit_in > cfg.jaw_fruit_max:
                        continue
                    out.append(Candidate(self._heading_score(clear, yaw, yaw_now), float(yaw), line[0],
                                         [("push", push_line, 0.0), ("approach", app_line, opening)], "push_aside"))
                    break
        out.sort(key=lambda c: -c[0])
        return out

    def drag_candidates(self, scene: SceneEstimate, pick: np.ndarray, q_now: np.ndarray, yaws: np.ndarray,
                        yaw_now: float) -> list[Candidate]:
        """Every heading blocked for open jaws: capture the stub loosely and drag it off its neighbour."""
        cfg = self.config
        t = scene.target_berry
        others = [(i, b) for i, b in enumerate(scene.berries) if i != scene.target]
        if not others:
            return []
        i, nb = min(others, key=lambda ib: float(np.linalg.norm(ib[1].centre - t.centre)) - ib[1].radius)
        near = np.array([b.centre for _, b in others if np.linalg.norm(b.centre - t.centre) - b.radius < 0.05]
                        or [nb.centre])
        free = self.models.checker(scene, exclude_target=True, hard_only=cfg.soft_obstacles,
                                   margin=cfg.approach_margins[-1], exact=True, exclude_berries=(i,))
        full = self.models.checker(scene, exclude_target=True, hard_only=cfg.soft_obstacles,
                                   margin=cfg.approach_margins[-1], exact=True)
        opening = cfg.primitives.drag_opening
        free.set_gripper(opening)
        full.set_gripper(opening)
        out = []
        grasp_pt = pick + np.array([0.0, 0.0, cfg.grasp_height_offsets[0]])
        for yaw in yaws:
            h = heading_unit(yaw)
            path = drag_target(grasp_pt + cfg.approach_overshoot * h, float(yaw), cfg.pregrasp_distance, near,
                               cfg.primitives)
            found = self.joint_path(path, float(yaw), q_now)
            if found is None:
                continue
            line, marks = found
            app, drag = line[:marks[1] + 1], line[marks[1]:]
            clear = float(np.min(full.clearance_batch(app)))
            if clear < cfg.approach_margins[-1] or float(np.min(free.clearance_batch(drag))) < cfg.approach_margins[-1]:
                continue
            out.append(Candidate(self._heading_score(clear, yaw, yaw_now), float(yaw), line[0],
                                 [("approach", app, opening), ("drag", drag, opening)], "drag_target"))
        out.sort(key=lambda c: -c[0])
        return out

    # ---- close, pull, withdraw -------------------------------------------------------------------
    def grasp_phases(self, segments: list[Segment], yaw: float, h: np.ndarray, lift: bool = False,
                     scene: SceneEstimate | None = None) -> tuple[list[NamedPlan], dict[str, Any]]:
        """Approach segments, close, pull (back and down; up and back with ``lift``: the stems a
        push-down pressed below the jaws stay below the held fruit), withdraw out of the plant
        (:meth:`withdraw_line`; the straight retreat without a ``scene``). Also the diagnostics of
        the pull and the withdrawal, for the episode's info."""
        cfg = self.config
        notes: dict[str, Any] = {}
        phases = [(name, self._line_plan(seg, cfg.approach_speed, g, name)) for name, seg, g in segments]
        line = segments[-1][1]
        q_grasp = line[-1]
        hold = Plan(waypoints=np.array([q_grasp, q_grasp]), times=np.array([0.0, cfg.close_time + cfg.close_dwell]),
                    gripper=0.0, seg_rate=np.array([1.0]), seg_accel=np.array([math.inf]), label="close")
        phases.append(("close", hold))
        p_grasp = self.kin.fk(q_grasp, check_limits=False)[:3]
        if lift:
            pull_end = p_grasp - cfg.lift_pull_back * h + np.array([0.0, 0.0, cfg.lift_pull_up])
        else:
            pull_end = p_grasp + self.pull_offset(scene, p_grasp, h, notes)
        try:
            pull = cartesian_line(self.kin, q_grasp, pull_end, yaw, step=0.005)
            speed = float(np.linalg.norm(pull_end - p_grasp)) / cfg.pull_time
            phases.append(("pull", self._line_plan(pull, speed, 0.0, "pull")))
            retreat = self.withdraw_line(pull[-1], pull_end, yaw, h, scene, lift=lift, notes=notes)
            length = float(np.linalg.norm(self.kin.fk(retreat[-1], check_limits=False)[:3] - pull_end))
            speed = max(cfg.retreat_distance / cfg.retreat_time, length / (2 * cfg.retreat_time))
            phases.append(("retreat", self._line_plan(retreat, speed, 0.0, "retreat")))
        except PlanningError:
            # Pull straight back along the heading only, within reach.
            back = cartesian_line(self.kin, q_grasp, p_grasp - cfg.pull_distance * h, yaw, step=0.005)
            phases.append(("pull", self._line_plan(back, cfg.pull_distance / cfg.pull_time, 0.0, "pull")))
        return phases, notes

    def _line_plan(self, line: np.ndarray, speed: float, gripper: float, label: str) -> Plan:
        return tool_speed_plan(self.kin, line, speed, self.config.planner, gripper=gripper, label=label)

    def pull_offset(self, scene: SceneEstimate | None, p_grasp: np.ndarray, h: np.ndarray,
                    notes: dict[str, Any] | None = None) -> np.ndarray:
        """The pull's displacement: back and down unless the held fruit would sweep into a neighbour.

        Candidates (back-down, back, back-up, back-left/right-down) are scored by the smallest gap
        between the held fruit (the target's fitted sphere, carried with the jaws) and the other
        perceived berries along the pull; the first with ``pull_clearance`` wins, else the best.
        The choice and its gap go into ``notes`` (``pull``, ``pull_gap_m``).
        """
        cfg = self.config
        d, drop = cfg.pull_distance, cfg.pull_drop
        lat = np.array([-h[1], h[0], 0.0])
        z = np.array([0.0, 0.0, 1.0])
        options = [-d * h - drop * z, -d * h, -d * h + 0.5 * drop * z,
                   -d * h + 0.5 * d * lat - 0.5 * drop * z, -d * h - 0.5 * d * lat - 0.5 * drop * z]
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
        if notes is not None:
            notes["pull"] = [round(float(v), 3) for v in best]
            notes["pull_gap_m"] = round(best_gap, 4)
        return best

    def withdraw_line(self, q_from: np.ndarray, p_from: np.ndarray, yaw: float, h: np.ndarray,
                      scene: SceneEstimate | None, lift: bool = False,
                      notes: dict[str, Any] | None = None) -> np.ndarray:
        """Joints of the withdrawal from the pull's end, out of the plant.

        Without ``lift``: the straight retreat along the heading when the perceived scene (the target left
        out, other stubs in) keeps ``withdraw_clearance`` along its second half and at its end (the start
        lies among the stems the pull left the arm in, so it does not count), else the candidate move
        (back, back-down, down, back-sideways at 6/9/12 cm) whose second half and end are clearest. After
        a push-down (``lift``) 6 cm up-and-back comes first: the stems the push pressed ride on the jaws,
        which the scene perceived before the pick cannot show (development episodes of State 3: 13 of 14
        retention successes withdrawn that way, none with the straight retreat). Raises PlanningError if
        the straight retreat is unreachable. A candidate chosen over the straight retreat goes into
        ``notes`` (``withdrawal``).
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
        exact = self.models.checker(scene, exclude_target=True, hard_only=False, exact=True,
                                    extra=self.models.stub_spheres(scene))
        exact.set_gripper(0.0)
        tails = exact.clearance_lines([ln[len(ln) // 2:] for ln in lines])
        ends = exact.clearance_lines([ln[-1:] for ln in lines])
        if min(tails[0], ends[0]) >= cfg.withdraw_clearance:
            return lines[0]
        lengths = [float(np.linalg.norm(self.kin.fk(ln[-1], check_limits=False)[:3] - p_from)) for ln in lines]
        score = (np.minimum(tails, cfg.withdraw_clearance) + 0.3 * np.minimum(ends, 2 * cfg.withdraw_clearance)
                 - 0.05 * np.asarray(lengths))
        best = int(np.argmax(score))
        if notes is not None:
            notes["withdrawal"] = {"candidate": best, "clearance": round(float(tails[best]), 4)}
        return lines[best]
