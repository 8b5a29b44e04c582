"""Classical baseline: collision model, OMPL planning, IK goals and time parameterisation."""

from __future__ import annotations

import numpy as np
import pytest

from baselines.perceive_plan_pick.collision import (
    ArmSpheres,
    CollisionChecker,
    CollisionConfig,
    SphereObstacle,
    VoxelObstacles,
)
from baselines.perceive_plan_pick.planner import (
    PlannerConfig,
    PlanningError,
    cartesian_line,
    ik_goals,
    plan_joint_motion,
    time_parameterize,
)
from robot.model import URDF_PATH

# A wall between the start and the goal: the arm must go around it.
WALL_CENTRE = np.array([0.45, 0.0, 0.30])
WALL_HALF = np.array([0.02, 0.05, 0.2])


@pytest.fixture(scope="module")
def arm():
    return ArmSpheres()


def _box_surface_points(centre: np.ndarray, half: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1, 1, (n, 3))
    face = rng.integers(0, 3, n)
    u[np.arange(n), face] = np.sign(u[np.arange(n), face])
    return centre + u * half


@pytest.fixture(scope="module")
def wall_checker(arm):
    pts = _box_surface_points(WALL_CENTRE, WALL_HALF, 12000)
    return CollisionChecker(arm, VoxelObstacles(pts, voxel_size=0.005))


@pytest.fixture(scope="module")
def bullet_wall():
    """PyBullet DIRECT client with the arm's URDF and the true wall, for replay checks."""
    import pybullet as pb
    from pybullet_utils import bullet_client as bc

    p = bc.BulletClient(pb.DIRECT)
    robot = p.loadURDF(str(URDF_PATH), useFixedBase=True)
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=WALL_HALF.tolist())
    wall = p.createMultiBody(baseMass=0, baseCollisionShapeIndex=col, basePosition=WALL_CENTRE.tolist())
    names = {p.getJointInfo(robot, j)[1].decode(): j for j in range(p.getNumJoints(robot))}
    yield p, robot, wall, names
    p.disconnect()


def _bullet_distance(bullet, q: np.ndarray, gripper: float) -> float:
    p, robot, wall, names = bullet
    for name, v in zip(("j1", "j2", "j3", "j4"), q):
        p.resetJointState(robot, names[name], float(v))
    for name in ("finger_left_joint", "finger_right_joint"):
        p.resetJointState(robot, names[name], gripper / 2)
    p.performCollisionDetection()
    pts = p.getClosestPoints(robot, wall, distance=0.2)
    return min((c[8] for c in pts), default=0.2)


def test_sphere_fk_matches_pinocchio(arm):
    rng = np.random.default_rng(1)
    for _ in range(50):
        q = rng.uniform(arm.spec.joint_lower, arm.spec.joint_upper)
        g = rng.uniform(0, 0.04)
        np.testing.assert_allclose(arm.centres(q, g), arm.centres_pinocchio(q, g), atol=1e-12)
        batch, _ = arm.centres_batch(q[None], g)
        np.testing.assert_allclose(batch[0], arm.centres(q, g), atol=1e-12)


def test_spheres_cover_the_urdf_geometry(arm, bullet_wall):
    """Every point of the arm's true collision shapes lies inside some sphere (sampled check)."""
    p, robot, _, names = bullet_wall
    rng = np.random.default_rng(2)
    q = np.array([0.3, -0.8, 0.1, 0.5])
    centres = arm.centres(q, 0.04)
    for name, v in zip(("j1", "j2", "j3", "j4"), q):
        p.resetJointState(robot, names[name], float(v))
    for name in ("finger_left_joint", "finger_right_joint"):
        p.resetJointState(robot, names[name], 0.02)
    # probe random points: if PyBullet says a probe sphere of radius 1 mm touches the arm,
    # the probe centre must be within the sphere covering (+1 mm).
    probe = p.createMultiBody(baseMass=0, baseCollisionShapeIndex=p.createCollisionShape(p.GEOM_SPHERE, radius=1e-3))
    lo, hi = centres.min(axis=0) - 0.05, centres.max(axis=0) + 0.05
    hits = 0
    for x in rng.uniform(lo, hi, (3000, 3)):
        p.resetBasePositionAndOrientation(probe, x.tolist(), [0, 0, 0, 1])
        p.performCollisionDetection()
        touching = [c for c in p.getClosestPoints(robot, probe, distance=0.0) if c[3] > 0 or c[3] == -1]
        if any(c[8] <= 0 for c in touching if c[3] >= 0):  # arm links, not the fixed base
            hits += 1
            assert np.min(np.linalg.norm(centres - x, axis=1) - arm.radii) <= 1e-3
    p.removeBody(probe)
    assert hits > 20  # the probe did find the arm


def test_voxel_distance_is_conservative():
    rng = np.random.default_rng(3)
    pts = rng.uniform(0, 0.1, (500, 3))
    vox = VoxelObstacles(pts, voxel_size=0.005, padding=0.05)
    queries = rng.uniform(-0.05, 0.15, (2000, 3))
    centres = vox.origin + (np.floor((pts - vox.origin) / 0.005) + 0.5) * 0.005
    to_centres = np.min(np.linalg.norm(queries[:, None] - centres[None], axis=2), axis=1)
    true = np.min(np.linalg.norm(queries[:, None] - pts[None], axis=2), axis=1)
    est = vox.distance(queries)
    assert np.all(est <= to_centres + 1e-9)  # a lower bound to the occupied voxel centres
    assert np.all(est <= true + 0.5 * np.sqrt(3) * 0.005 + 1e-9)
    assert np.mean(true - est) < 0.006  # and not uselessly loose


def test_checker_sees_obstacles_and_limits(arm):
    cc = CollisionChecker(arm)
    assert cc.is_valid(arm.spec.home())
    # folded fully with the gripper turned back to the column: the self checks run and stay clear
    q = np.array([0.0, 2.5, 0.0, 1.625])
    assert 0.0 < cc.clearance(q) < cc.clearance(arm.spec.home()) + 1.0
    high_floor = CollisionChecker(arm, config=CollisionConfig(floor_z=0.2))
    assert not high_floor.is_valid(np.array([0.0, 0.5, 0.0, 0.0]))  # wrist at 0.12 m, below the floor
    ball = SphereObstacle(tuple(arm.centres(arm.spec.home(), 0.04)[-1]), 0.01)
    assert not CollisionChecker(arm, spheres=(ball,)).is_valid(arm.spec.home())
    assert not cc.is_valid(np.array([np.nan, 0, 0, 0]))
    assert not cc.is_valid(arm.spec.joint_upper + 0.1)


def test_planned_path_around_wall_is_collision_free_when_replayed(arm, wall_checker, bullet_wall, kin):
    spec = arm.spec
    start = ik_goals(kin, 0.45, -0.16, 0.25, 0.0)[0]
    goals = ik_goals(kin, 0.45, 0.16, 0.25, 0.0)
    assert wall_checker.is_valid(start)
    assert not wall_checker.segment_valid(start, goals[0])  # the direct move would hit the wall
    # The solve ends at its first solution (tens of milliseconds with the batched checks); the
    # generous time limit only keeps a loaded machine from failing the test.
    path, _ = plan_joint_motion(start, goals, wall_checker.is_valid, spec.joint_lower, spec.joint_upper,
                                PlannerConfig(seed=3, time_limit_s=30.0),
                                segment_valid=lambda a, b: wall_checker.segment_valid(a, b),
                                segments_valid=wall_checker.segments_valid)
    assert len(path) >= 3
    plan = time_parameterize(path, spec.joint_velocity)
    np.testing.assert_allclose(plan.sample(0.0), start)
    assert any(np.allclose(plan.sample(plan.duration), g) for g in goals)
    dense = plan.dense(0.005)
    # within the velocity limits
    vel = np.abs(np.diff(dense, axis=0)) / 0.005
    assert np.all(vel <= spec.joint_velocity * 1.001)
    # replayed densely against the true wall in PyBullet: never touching it
    gaps = [_bullet_distance(bullet_wall, q, spec.gripper_max_opening) for q in dense[::2]]
    assert min(gaps) > 0.0


@pytest.mark.parametrize("simplifier", ["shortcut", "ompl"])
def test_planning_is_seeded(arm, wall_checker, kin, simplifier):
    spec = arm.spec
    start = ik_goals(kin, 0.45, -0.16, 0.25, 0.0)[0]
    goals = ik_goals(kin, 0.45, 0.16, 0.25, 0.0)
    runs = [plan_joint_motion(start, goals, wall_checker.is_valid, spec.joint_lower, spec.joint_upper,
                              PlannerConfig(seed=s, time_limit_s=30.0, simplifier=simplifier),
                              segment_valid=lambda a, b: wall_checker.segment_valid(a, b))[0] for s in (5, 5, 6)]
    np.testing.assert_array_equal(runs[0], runs[1])
    assert runs[0].shape != runs[2].shape or not np.allclose(runs[0], runs[2])
    assert all(wall_checker.path_valid(p) for p in runs)


def test_planner_selectable_and_failure_reasons(arm, wall_checker, kin):
    spec = arm.spec
    start = ik_goals(kin, 0.45, -0.16, 0.25, 0.0)[0]
    goals = ik_goals(kin, 0.45, 0.16, 0.25, 0.0)
    path, _ = plan_joint_motion(start, goals, wall_checker.is_valid, spec.joint_lower, spec.joint_upper,
                                PlannerConfig(planner="RRT", seed=1, time_limit_s=30.0),
                                segment_valid=lambda a, b: wall_checker.segment_valid(a, b))
    assert wall_checker.path_valid(path)
    with pytest.raises(ValueError, match="unknown planner"):
        PlannerConfig(planner="Dijkstra")
    with pytest.raises(ValueError, match="unknown simplifier"):
        PlannerConfig(simplifier="none")
    inside = ik_goals(kin, *WALL_CENTRE[:2], 0.25, 0.0)
    with pytest.raises(PlanningError) as e:
        plan_joint_motion(start, inside, wall_checker.is_valid, spec.joint_lower, spec.joint_upper)
    assert e.value.reason == "no_valid_goal"
    with pytest.raises(PlanningError) as e:
        plan_joint_motion(inside[0], goals, wall_checker.is_valid, spec.joint_lower, spec.joint_upper)
    assert e.value.reason == "start_invalid"


def test_ik_goal_reaches_picking_point_within_2mm(kin):
    pick = np.array([0.55, 0.03, 0.33])
    for yaw in (-0.3, 0.0, 0.4):
        sols = ik_goals(kin, *pick, yaw, q_ref=kin.spec.home())
        assert sols
        for q in sols:
            pose = kin.fk(q)
            assert np.linalg.norm(pose[:3] - pick) <= 0.002
            assert abs(pose[5] - yaw) < 1e-6
    assert ik_goals(kin, 1.5, 0.0, 0.3, 0.0) == []


def test_cartesian_line_is_straight(kin):
    q0 = ik_goals(kin, 0.47, 0.0, 0.3, 0.1)[0]
    line = cartesian_line(kin, q0, np.array([0.54, 0.007, 0.3]), 0.1, step=0.005)
    pts = np.array([kin.fk(q)[:3] for q in line])
    a, b = pts[0], pts[-1]
    d = np.linalg.norm(np.cross(pts - a, b - a), axis=1) / np.linalg.norm(b - a)
    assert d.max() < 1e-6
    assert np.max(np.abs(np.diff(line, axis=0))) < 0.1  # no branch flip
    with pytest.raises(PlanningError):
        cartesian_line(kin, q0, np.array([0.9, 0.0, 0.3]), 0.1)


def test_time_parameterisation_limits_and_validation(kin):
    spec = kin.spec
    w = np.array([spec.home(), spec.home() + [0.5, -0.3, 0.05, 1.0], spec.home() + [0.2, 0.1, 0.1, -0.5]])
    cfg = PlannerConfig(velocity_scale=0.5)
    plan = time_parameterize(w, spec.joint_velocity, cfg)
    dense = plan.dense(0.002)
    vel = np.abs(np.diff(dense, axis=0)) / 0.002
    assert np.all(vel <= 0.5 * spec.joint_velocity * 1.001)
    for i, t in enumerate(plan.times):
        np.testing.assert_allclose(plan.sample(t), w[i], atol=1e-9)
    with pytest.raises(ValueError):
        time_parameterize(np.zeros((3, 3)), spec.joint_velocity)
    with pytest.raises(ValueError):
        CollisionConfig(margin=-0.1)
