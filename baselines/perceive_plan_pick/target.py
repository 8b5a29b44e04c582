"""Target choice: the start-axis target rule, the views fused for it, and the checks at the pre-grasp.

The arm starts facing the target, so the target is the ripe berry nearest the start view's optical
axis, and one farther off it than ``target_axis_gate`` means the faced target is hidden
(:func:`target_problem`); further views are fused under the same rule (:func:`fused_views`). From the
pre-grasp the policy looks again: :func:`match_target` finds the planned target among the new
detections and :func:`looks_fragmented` tells a fragment of it (stems across the fruit, close up)
from a better estimate.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from baselines.perceive_plan_pick.config import PickConfig
from baselines.perceive_plan_pick.perception import BerryDetection, SceneEstimate, distance_to_ray, fuse_scenes


@dataclass(frozen=True)
class TargetCheck:
    """The target rule's verdict on a scene: ``problem`` (give-up reason, detail) or None when the
    scene has a usable target; ``axis_distance`` (m) of the target from the start axis, if any."""

    problem: tuple[str, str] | None
    axis_distance: float | None = None


def target_problem(scene: SceneEstimate, start_pose: np.ndarray | None, config: PickConfig) -> TargetCheck:
    """Why ``scene`` has no usable target under the start-axis rule (the start view's camera pose,
    or the scene's own before there is one)."""
    if scene.target_berry is None:
        return TargetCheck(("no_ripe_berry", "no ripe berry detected in the wrist-up view"))
    pose = start_pose if start_pose is not None else scene.camera_pose
    off_axis = float(distance_to_ray(scene.target_berry.picking_point[None], pose[:3, 3], pose[:3, 2])[0])
    if off_axis > config.target_axis_gate:
        detail = f"the nearest ripe berry is {off_axis:.3f} m off the optical axis; the faced target is hidden"
        return TargetCheck(("target_not_visible", detail), off_axis)
    return TargetCheck(None, off_axis)


def fused_views(views: Sequence[SceneEstimate], start_pose: np.ndarray, config: PickConfig) -> SceneEstimate:
    """Every view perceived so far as one scene, its target chosen on the start axis."""
    if len(views) == 1:
        return views[0]
    return fuse_scenes(views, start_pose, config.perception, target_gate=config.target_axis_gate)


def match_target(scene: SceneEstimate, planned_pick: np.ndarray) -> tuple[int, BerryDetection, float]:
    """The ripe detection nearest the planned picking point: (index, detection, distance moved)."""
    ripe = [(i, b) for i, b in enumerate(scene.berries) if b.ripe]
    i, b = min(ripe, key=lambda ib: float(np.linalg.norm(ib[1].picking_point - planned_pick)))
    return i, b, float(np.linalg.norm(b.picking_point - planned_pick))


def looks_fragmented(scene: SceneEstimate, match: BerryDetection, planned_centre: np.ndarray | None,
                     planned_radius: float | None, config: PickConfig) -> bool:
    """True when the re-perceived target looks like a fragment of the planned one: its fitted
    sphere much smaller (``verify_min_radius_ratio``), joined from fragments by perception, or
    another detection's centre inside the planned target's sphere (one fruit seen as two)."""
    if planned_centre is None or planned_radius is None:
        return False
    if match.radius < config.verify_min_radius_ratio * planned_radius or match.fragments > 1:
        return True
    inside = [b for b in scene.berries if float(np.linalg.norm(b.centre - planned_centre)) < planned_radius]
    return len(inside) > 1
