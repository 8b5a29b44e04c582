"""Obstacle-separation primitives on constructed sim scenes, and the policy choosing push_down."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from baselines.perceive_plan_pick.primitives import (
    PRIMITIVES,
    PrimitiveConfig,
    ToolPath,
    drag_target,
    joint_path,
    points_in_jaws,
    push_aside,
    push_down,
)
from robot.kinematics import ScaraKinematics
from robot.model import DEFAULT_SPEC
from sim.config import SimConfig
from sim.layouts import build_scene
from sim.scripting import ToolMover, heading_to, ik_near
from sim.world import StrawberryWorld

UNRIPE = (0.9, 0.92, 0.75, 1.0)


@pytest.fixture(scope="module")
def world():
    w = StrawberryWorld(SimConfig(cameras=()))
    yield w
    w.close()


def _scene_with_neighbour(world: StrawberryWorld, seed: int, du: float, dv: float, dz: float = 0.0):
    """State 0's scene (no leaves) plus an unripe copy of the target moved (du, dv, dz) in its approach frame."""
    scene = build_scene(0, seed, world.config, world.kin)
    t = scene.berries[0]
    h = heading_to(np.asarray(t.stem[-1]))
    off = np.array([du * math.cos(h) - dv * math.sin(h), du * math.sin(h) + dv * math.cos(h), dz])
    other = dataclasses.replace(t, stem=tuple(tuple(np.asarray(p) + off) for p in t.stem), ripe=False,
                                color=UNRIPE, role="extra")
    return dataclasses.replace(scene, berries=(t, other), leaves=())


def _go_to_start(world: StrawberryWorld, path: ToolPath) -> ToolMover:
    """Put the arm at the path's first waypoint (a free move from behind), gripper as the path's first."""
    mover = ToolMover(world, world.kin, world.observe().qpos)
    back = path.points[0] - 0.04 * path.heading
    assert not mover.move(back, path.yaw, path.openings[0])
    assert not mover.move(path.points[0], path.yaw, path.openings[0])
    return mover


def _run(world: StrawberryWorld, path: ToolPath, mover: ToolMover, upto: int) -> None:
    for k in range(1, upto + 1):
        assert not mover.move(path.points[k], path.yaw, path.openings[k - 1], step=0.002, hold=3)


def _approach_frame(world: StrawberryWorld, p: np.ndarray) -> tuple[float, float]:
    """(along, across) of a point relative to the target's picking point and radial heading."""
    t = world.privileged.berries()[0]
    yaw = heading_to(t.picking_point)
    h = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    lat = np.array([-h[1], h[0], 0.0])
    rel = np.asarray(p) - t.picking_point
    return float(rel @ h), float(rel @ lat)


def test_push_aside_moves_the_blocking_berry_out_of_the_corridor(world):
    world.reset(scene=_scene_with_neighbour(world, 0, du=-0.034, dv=0.0))
    pv = world.privileged
    target, blocker = pv.berries()
    yaw = heading_to(target.picking_point)
    opening = 0.022
    corridor = opening / 2 + 0.006 + blocker.radius  # a fruit centre closer than this meets the fingers
    _, across0 = _approach_frame(world, blocker.position)
    assert abs(across0) < corridor, "the constructed blocker starts in the corridor"
    path = push_aside(target.picking_point, yaw, 0.07, opening, blocker.position, blocker.radius, +1.0)
    assert path.openings[:2] == (0.0, 0.0) and path.openings[-1] == opening
    mover = _go_to_start(world, path)
    _run(world, path, mover, upto=2)  # the sweep with the closed hand
    _, across = _approach_frame(world, pv.berries()[1].position)
    assert across > corridor, f"pushed berry still in the corridor: {across:.4f} <= {corridor:.4f}"
    assert all(b.attached for b in pv.berries()), "pushing must not knock anything off"


def test_drag_target_ends_clear_of_its_neighbour(world):
    # a neighbour touching the target's side (2 mm gap), as in the wedged state
    r = build_scene(0, 1, world.config, world.kin).berries[0].radius
    world.reset(scene=_scene_with_neighbour(world, 1, du=0.0, dv=2 * r + 0.002))
    pv = world.privileged
    target, neighbour = pv.berries()
    gap0 = float(np.linalg.norm(target.position - neighbour.position)) - target.radius - neighbour.radius
    yaw = heading_to(target.picking_point)
    path = drag_target(target.picking_point + 0.004 * np.array([math.cos(yaw), math.sin(yaw), 0.0]), yaw, 0.07,
                       neighbour.position)
    mover = _go_to_start(world, path)
    _run(world, path, mover, upto=2)
    target, neighbour = pv.berries()
    gap = float(np.linalg.norm(target.position - neighbour.position)) - target.radius - neighbour.radius
    assert target.attached and neighbour.attached
    assert gap > gap0 + 0.01, f"dragged target not clear: gap {gap0:.4f} -> {gap:.4f}"


def test_push_down_path_and_jaw_volume():
    g = np.array([0.45, 0.05, 0.2])
    path = push_down(g, 0.3, 0.07, 0.03, PrimitiveConfig(push_down_lift=0.03))
    np.testing.assert_allclose(path.points[-1], g)
    np.testing.assert_allclose(path.points[1], g + [0, 0, 0.03])
    assert path.points[0][2] == pytest.approx(g[2] + 0.03)
    # between the fingers counts, beside them, above them or past the tips does not
    h = np.array([math.cos(0.3), math.sin(0.3), 0.0])
    lat = np.array([-h[1], h[0], 0.0])
    pts = np.array([g - 0.01 * h, g - 0.01 * h + 0.02 * lat, g - 0.01 * h + [0, 0, 0.02], g + 0.02 * h])
    np.testing.assert_array_equal(points_in_jaws(pts, g, 0.3, 0.03, DEFAULT_SPEC), [True, False, False, False])
    kin = ScaraKinematics(DEFAULT_SPEC)
    q0 = ik_near(kin, path.points[0], 0.3, DEFAULT_SPEC.home())
    qs, marks = joint_path(kin, q0, path)
    assert marks[0] == 0 and marks[-1] == len(qs) - 1
    np.testing.assert_allclose(kin.fk(qs[-1], check_limits=False)[:3], g, atol=1e-6)
    with pytest.raises(ValueError):
        ToolPath("bad", np.zeros((2, 3)), 0.0, (0.0, 0.0), 1)


def test_push_down_descends_short_of_the_grasp_by_the_stub_depth():
    """With the approach's overshoot the hand goes over and down beside the stub, not past it, and
    slides the last ``stub_depth`` at the grasp height (the palm would swing the raised peduncle)."""
    g = np.array([0.45, 0.05, 0.2])
    h = np.array([math.cos(0.3), math.sin(0.3), 0.0])
    path = push_down(g, 0.3, 0.07, 0.03, PrimitiveConfig(push_down_lift=0.03), stub_depth=0.012)
    over = g - 0.012 * h
    np.testing.assert_allclose(path.points, [over + [0, 0, 0.03] - 0.07 * h, over + [0, 0, 0.03], over, g], atol=1e-12)
    assert path.grasp_index == 3 and path.openings == (0.03, 0.03, 0.03)
    kin = ScaraKinematics(DEFAULT_SPEC)
    qs, marks = joint_path(kin, ik_near(kin, path.points[0], 0.3, DEFAULT_SPEC.home()), path)
    np.testing.assert_allclose(kin.fk(qs[marks[2]], check_limits=False)[:3], over, atol=1e-6)
    np.testing.assert_allclose(kin.fk(qs[-1], check_limits=False)[:3], g, atol=1e-6)


def test_policy_pushes_crossed_stems_down_and_picks():
    """State 3 (crossed peduncles, development seed): straight approaches would trap the stems."""
    from baselines.perceive_plan_pick.policy import PerceivePlanPickPolicy, PickConfig
    from sim.episode import run_judged_episode

    with StrawberryWorld(SimConfig(timeout_s=12.0)) as w:
        seed = 53000
        policy = PerceivePlanPickPolicy(w.spec, PickConfig(control_hz=w.control_hz, seed=seed))
        rec, _ = run_judged_episode(w, policy, 3, seed)
    assert policy.info["primitive"] == "push_down" and "push_down" in PRIMITIVES, policy.info
    assert rec["category"] == "success", rec["reason"]
