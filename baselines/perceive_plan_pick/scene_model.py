"""Collision models built from a perceived scene, and the arm's own points in a view.

:class:`SceneModels` holds the arm's two sphere coverings (a coarse one for transit planning, a
fine one for the final approach) and builds the checkers the planners ask: the scene around the
target as a voxel ESDF or an exact k-d tree (:meth:`SceneModels.checker`), the coarse-then-exact
transit cascade and the order of its levels, the balls up other berries' stubs, and the model of a
look towards a hidden target. :class:`NearTarget` is the crop of a scene that the jaw checks read.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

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
from baselines.perceive_plan_pick.config import PickConfig
from baselines.perceive_plan_pick.perception import SceneEstimate
from robot.model import ScaraSpec


def arm_point_filter(arm: ArmSpheres, qpos: np.ndarray, gripper: float) -> Callable[[np.ndarray], np.ndarray]:
    """``on_arm(points) -> bool mask``: points on the arm itself at ``qpos`` (the fingers are in the
    wrist-up view), from its sphere model inflated by 6 mm; perception drops them."""
    centres = arm.centres(np.asarray(qpos, dtype=float), float(gripper))
    radii = arm.radii + 0.006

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


@dataclass(frozen=True, eq=False)
class NearTarget:
    """A scene's points within ``radius`` of the target's picking point (and their labels), and the
    other berries' estimated stubs: what the jaw checks read, made once per scene."""

    scene: SceneEstimate
    centre: np.ndarray
    points: np.ndarray
    labels: np.ndarray
    stubs: np.ndarray
    radius: float = 0.1

    @classmethod
    def of(cls, scene: SceneEstimate, radius: float = 0.1) -> NearTarget:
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


def _box_around(points: np.ndarray, centre: np.ndarray, config: PickConfig) -> np.ndarray:
    """Points within the region of interest (``roi_half_xy``, ``roi_half_z``) around ``centre``."""
    rel = np.abs(points - centre)
    return (rel[:, 0] < config.roi_half_xy) & (rel[:, 1] < config.roi_half_xy) & (rel[:, 2] < config.roi_half_z)


class SceneModels:
    """The arm's sphere models and the collision checkers built from a perceived scene.

    ``arm``: the coarse covering for transit planning (fast); ``arm_fine``: the hand covered with
    ``approach_hand_cell`` cells, for the exact checks of the final approach.
    """

    def __init__(self, spec: ScaraSpec, config: PickConfig) -> None:
        self.config = config
        self.arm = ArmSpheres(spec, config=config.collision)
        fine = CollisionConfig(**{**asdict(config.collision), "hand_cell_min": config.approach_hand_cell,
                                  "hand_cell_max": max(config.approach_hand_cell, 0.008)})
        self.arm_fine = ArmSpheres(spec, config=fine)

    def checker(self, scene: SceneEstimate, exclude_target: bool, hard_only: bool,
                margin: float | None = None, exact: bool = False,
                exclude_berries: tuple[int, ...] = (), extra: tuple[SphereObstacle, ...] = ()) -> CollisionChecker:
        """The scene's collision model: voxel ESDF (transit) or exact k-d tree + fine arm (approach)."""
        cfg = self.config
        t = scene.target_berry
        assert t is not None
        pts = scene.points
        # Region of interest: the arm only moves near the target (it starts facing it).
        keep = _box_around(pts, t.picking_point, cfg)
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

    def transit_checker(self, scene: SceneEstimate, exclude_target: bool, hard_only: bool = False,
                        stubs: bool = False) -> CascadeChecker:
        """Coarse voxel model first, the fine exact one where it is in doubt (whole scene, or the
        fruit and gutter only with ``hard_only``; with ``stubs``, other berries' stubs too)."""
        extra = self.stub_spheres(scene) if stubs else ()
        return CascadeChecker(self.checker(scene, exclude_target=exclude_target, hard_only=hard_only, extra=extra),
                              self.checker(scene, exclude_target=exclude_target, hard_only=hard_only, exact=True,
                                           extra=extra))

    def stub_spheres(self, scene: SceneEstimate) -> tuple[SphereObstacle, ...]:
        """Balls along every other berry's expected stub, from its top up its axis."""
        cfg = self.config
        if cfg.transit_stub_length <= 0:
            return ()
        steps = np.linspace(0.0, cfg.transit_stub_length, int(np.ceil(cfg.transit_stub_length / cfg.transit_stub_radius)) + 1)
        return tuple(SphereObstacle(tuple(b.top + s * b.axis), cfg.transit_stub_radius)
                     for i, b in enumerate(scene.berries) if i != scene.target for s in steps)

    def transit_levels(self, scene: SceneEstimate) -> list[dict[str, bool]]:
        """The transit models in the order tried: the whole scene, then without the target berry, then
        (a side pre-grasp among leaves) brushing foliage as on the approach; each with other berries'
        stubs first, then without them."""
        levels = [{"exclude_target": False}, {"exclude_target": True}]
        if self.config.soft_obstacles:
            levels.append({"exclude_target": True, "hard_only": True})
        if self.config.transit_stub_length <= 0 or len(scene.berries) < 2:
            return levels
        return [dict(lv, stubs=True) for lv in levels] + levels

    def look_checker(self, scene: SceneEstimate, focus: np.ndarray) -> CascadeChecker:
        """The whole perceived scene around ``focus`` (nothing excluded), coarse then exact."""
        cfg = self.config
        pts = scene.points[_box_around(scene.points, focus, cfg)]
        spheres = tuple(SphereObstacle(tuple(b.centre), b.radius) for b in scene.berries)
        # the unseen region behind the occluder, where the target hangs, as a sphere too
        spheres += (SphereObstacle(tuple(focus), 0.02),)
        vox = VoxelObstacles(pts, voxel_size=cfg.collision.voxel_size, padding=0.05)
        return CascadeChecker(CollisionChecker(self.arm, vox, spheres=spheres, config=cfg.collision),
                              CollisionChecker(self.arm_fine, PointObstacles(pts), spheres=spheres,
                                               config=cfg.collision))
