"""Classical baseline: the batched and certified collision checks give the per-state answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import ndimage
from scipy.spatial import cKDTree

from baselines.perceive_plan_pick.collision import (
    EXACT_BELOW,
    ArmSpheres,
    CascadeChecker,
    CollisionChecker,
    CollisionConfig,
    PointObstacles,
    SphereObstacle,
    VoxelObstacles,
    segments_valid,
)
from baselines.perceive_plan_pick.planner import PlannerConfig, ik_goals, plan_joint_motion, shortcut_path

WALL_CENTRE = np.array([0.45, 0.0, 0.30])
WALL_HALF = np.array([0.02, 0.05, 0.2])
BERRIES = (SphereObstacle((0.50, 0.10, 0.30), 0.02), SphereObstacle((0.40, -0.10, 0.25), 0.015))


def _wall_points(n: int = 12000, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1, 1, (n, 3))
    face = rng.integers(0, 3, n)
    u[np.arange(n), face] = np.sign(u[np.arange(n), face])
    return WALL_CENTRE + u * WALL_HALF


@pytest.fixture(scope="module")
def arms():
    fine = ArmSpheres(config=CollisionConfig(hand_cell_min=0.003, hand_cell_max=0.008))
    return ArmSpheres(), fine


@pytest.fixture(scope="module")
def checkers(arms):
    """The policy's three kinds: voxel ESDF (transit), exact k-d tree (approach), their cascade."""
    coarse, fine = arms
    pts = _wall_points()
    voxel = CollisionChecker(coarse, VoxelObstacles(pts, voxel_size=0.005, padding=0.05), spheres=BERRIES)
    exact = CollisionChecker(fine, PointObstacles(pts), spheres=BERRIES)
    return {"voxel": voxel, "exact": exact, "cascade": CascadeChecker(voxel, exact)}


def _random_states(arm: ArmSpheres, n: int, seed: int) -> np.ndarray:
    """Half anywhere in the joint box, half with the tool near the wall (where answers are close)."""
    rng = np.random.default_rng(seed)
    lo, hi = arm.spec.joint_lower, arm.spec.joint_upper
    anywhere = rng.uniform(lo, hi, (n // 2, 4))
    near = np.array([0.0, 0.3, 0.1, 0.0]) + rng.normal(0, [0.3, 0.6, 0.05, 1.0], (n - n // 2, 4))
    return np.vstack([anywhere, np.clip(near, lo, hi)])


def _random_segments(arm: ArmSpheres, n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    a = _random_states(arm, n, seed + 1)
    b = np.clip(a + rng.normal(0, 0.35, a.shape), arm.spec.joint_lower, arm.spec.joint_upper)
    return list(zip(a, b))


@pytest.mark.parametrize("kind", ["voxel", "exact"])
def test_batched_validity_agrees_with_per_state(checkers, kind):
    cc = checkers[kind]
    Q = _random_states(cc.arm, 1500, seed=1)
    per_state = np.array([cc.is_valid(q) for q in Q])
    np.testing.assert_array_equal(cc.valid_batch(Q), per_state)
    assert 0.2 < per_state.mean() < 0.98  # both answers occur
    # clearances agree where they matter (the per-state check skips far self checks above 2 cm)
    per = np.array([cc.clearance(q) for q in Q])
    np.testing.assert_allclose(np.minimum(cc.clearance_batch(Q), 0.02), np.minimum(per, 0.02), atol=1e-9)
    # one state or many: the same bits wherever gaps are exact (below EXACT_BELOW)
    one = np.concatenate([cc.sphere_gaps_batch(q[None]) for q in Q[:40]])
    np.testing.assert_array_equal(np.minimum(one, EXACT_BELOW), np.minimum(cc.sphere_gaps_batch(Q[:40]), EXACT_BELOW))


@pytest.mark.parametrize("kind", ["voxel", "exact", "cascade"])
def test_certified_segments_agree_with_the_dense_check(checkers, kind):
    cc = checkers[kind]
    segs = _random_segments(cc.checkers[0].arm if kind == "cascade" else cc.arm, 300, seed=2)
    dense = np.array([cc.segment_valid_dense(a, b, 0.01) for a, b in segs])
    single = np.array([cc.segment_valid(a, b, 0.01) for a, b in segs])
    np.testing.assert_array_equal(single, dense)
    np.testing.assert_array_equal(cc.segments_valid(segs, 0.01), dense)  # many at once
    assert 0.1 < dense.mean() < 0.95


def test_certified_segments_evaluate_few_states(checkers, kin):
    """The point of certification: a long motion is decided from a fraction of its states."""
    cc = checkers["voxel"]
    for p0, p1, free, most in (((0.25, -0.3, 0.2, -1.2), (0.25, 0.3, 0.2, 1.2), True, 0.5),  # clear of the wall
                               ((0.2, -0.4, 0.15, -1.5), (0.2, 0.4, 0.15, 1.5), False, 0.1)):  # through it
        a, b = ik_goals(kin, *p0)[0], ik_goals(kin, *p1)[0]
        n_dense = math.ceil(float(np.max(np.abs(b - a))) / 0.01) + 1
        cc.n_checks = 0
        assert cc.segment_valid_dense(a, b, 0.01) is free
        assert free is False or cc.n_checks == n_dense
        cc.n_checks = 0
        assert cc.segment_valid(a, b, 0.01) is free
        assert cc.n_checks <= most * n_dense, (cc.n_checks, n_dense)


def test_dense_flag_gives_the_same_answers(arms):
    pts = _wall_points()
    fast = CollisionChecker(arms[0], VoxelObstacles(pts), spheres=BERRIES)
    slow = CollisionChecker(arms[0], VoxelObstacles(pts), spheres=BERRIES,
                            config=CollisionConfig(certified_segments=False))
    segs = _random_segments(arms[0], 120, seed=3)
    np.testing.assert_array_equal(fast.segments_valid(segs), slow.segments_valid(segs))
    slow.n_checks = 0
    a, b = segs[0]
    slow.segment_valid(a, b)
    assert slow.n_checks == math.ceil(float(np.max(np.abs(b - a))) / 0.01) + 1


def test_motion_bound_bounds_how_far_spheres_travel(arms):
    rng = np.random.default_rng(4)
    for arm in arms:
        lo, hi = arm.spec.joint_lower, arm.spec.joint_upper
        for _ in range(40):
            q0 = rng.uniform(lo, hi)
            q1 = np.clip(q0 + rng.normal(0, 0.5, 4), lo, hi)
            g = rng.uniform(0, arm.spec.gripper_max_opening)
            t = np.linspace(0, 1, 400)[:, None]
            c, _ = arm.centres_batch(q0 + t * (q1 - q0), g)
            travelled = np.linalg.norm(np.diff(c, axis=0), axis=2).sum(axis=0)  # (N,) path lengths
            bound = arm.motion_bound @ np.abs(q1 - q0)
            assert np.all(travelled <= bound + 1e-9)
        assert np.all(arm.motion_bound >= 0)


def test_lazy_distance_transform_equals_the_full_one():
    rng = np.random.default_rng(5)
    pts = rng.uniform(0, 0.1, (800, 3))
    lazy = VoxelObstacles(pts, voxel_size=0.005, padding=0.05)
    occ = np.zeros(lazy.shape, dtype=bool)
    idx = np.floor((pts - lazy.origin) / 0.005).astype(int)
    occ[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    full = (ndimage.distance_transform_edt(~occ, sampling=0.005) - 0.5 * math.sqrt(3) * 0.005).astype(np.float32)
    q = rng.integers(0, full.size, 1500)  # under 1/32 of the grid: answered from the tree
    np.testing.assert_array_equal(lazy.lookup_flat(q), full.ravel()[q])
    assert not lazy._complete
    np.testing.assert_array_equal(lazy.dist, full)  # and the whole transform once asked for
    queries = rng.uniform(-0.1, 0.2, (500, 3))
    assert np.all(np.isfinite(lazy.distance(queries)))


def test_point_obstacle_screening_keeps_exact_distances():
    rng = np.random.default_rng(6)
    pts = rng.uniform(0, 0.2, (3000, 3)) * [1, 1, 0.2]
    obs = PointObstacles(pts, max_distance=0.03)
    q = rng.uniform(-0.1, 0.3, (5000, 3))
    d, _ = cKDTree(pts).query(q, k=1, distance_upper_bound=0.03)
    np.testing.assert_array_equal(obs.distance(q), d)
    assert 0.05 < np.isfinite(d).mean() < 0.9  # both kinds of query occur


def test_shortcut_simplifier_keeps_the_path_valid_and_shortens_it(arms, kin):
    pts = _wall_points()
    cc = CollisionChecker(arms[0], VoxelObstacles(pts))
    spec = arms[0].spec
    start = ik_goals(kin, 0.45, -0.16, 0.25, 0.0)[0]
    goals = ik_goals(kin, 0.45, 0.16, 0.25, 0.0)
    raw, _ = plan_joint_motion(start, goals, cc.is_valid, spec.joint_lower, spec.joint_upper,
                               PlannerConfig(seed=2, simplify=False, time_limit_s=10.0), segment_valid=cc.segment_valid)
    def length(p: np.ndarray) -> float:
        return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))

    short = shortcut_path(raw, cc.segment_valid, 24, np.random.default_rng(0), cc.segments_valid)
    again = shortcut_path(raw, cc.segment_valid, 24, np.random.default_rng(0))  # unbatched: same result
    np.testing.assert_array_equal(short, again)
    np.testing.assert_array_equal(short[0], raw[0])
    np.testing.assert_array_equal(short[-1], raw[-1])
    assert len(short) <= len(raw) and length(short) < length(raw)
    assert all(cc.segment_valid_dense(short[i], short[i + 1]) for i in range(len(short) - 1))


def test_segments_valid_of_nothing_and_of_many_checkers(checkers):
    assert segments_valid((checkers["voxel"],), []).shape == (0,)
    cas = checkers["cascade"]
    segs = _random_segments(checkers["voxel"].arm, 50, seed=7)
    np.testing.assert_array_equal(segments_valid(cas.checkers, segs), cas.segments_valid(segs))


def test_clearance_of_many_lines_at_once(checkers):
    cc = checkers["exact"]
    rng = np.random.default_rng(8)
    lines = [q + np.linspace(0, 1, int(rng.integers(1, 12)))[:, None] * rng.normal(0, 0.05, 4)
             for q in _random_states(cc.arm, 60, seed=9)]
    one_by_one = np.array([float(np.min(cc.clearance_batch(line))) for line in lines])
    np.testing.assert_array_equal(np.minimum(cc.clearance_lines(lines, chunk=50), EXACT_BELOW),
                                  np.minimum(one_by_one, EXACT_BELOW))
    assert cc.clearance_lines([]).shape == (0,)
