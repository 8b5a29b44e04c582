"""Classical baseline: one fruit cut apart by a leaf or stem is one berry (perception and the
pre-grasp check), partly hidden pale berries are still obstacles, and an empty grip after the
pull starts a fresh attempt."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from baselines.perceive_plan_pick.perception import (
    BerryDetection,
    PerceptionConfig,
    _merge_fragments,
    fit_sphere,
    perceive,
)
from baselines.perceive_plan_pick.planner import Plan
from baselines.perceive_plan_pick.policy import PerceivePlanPickPolicy, PickConfig, _Phase
from robot.interface import Observation
from robot.model import DEFAULT_SPEC
from tests.test_classical_perception import _look_at, _render

CAM = np.array([0.3, 0.0, 0.35])


def _cap(centre: np.ndarray, radius: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """Points on the camera-facing half of a sphere."""
    d = rng.normal(size=(4 * n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = d[(d @ (CAM - centre)) > 0][:n]
    return centre + radius * d


def _detection(points: np.ndarray, ripe: bool = True) -> BerryDetection:
    c, r, rms = fit_sphere(points)
    return BerryDetection(ripe=ripe, centre=c, radius=r, axis=np.array([0.0, 0.0, 1.0]), picking_point=c.copy(),
                          mask=np.zeros((4, 4), bool), points=points, fit_rms=rms, n_pixels=len(points))


def test_fragments_of_one_fruit_are_joined():
    """Two halves of one cap (a leaf across it) fit as two overlapping smaller berries; joined, the
    refitted sphere is the fruit."""
    rng = np.random.default_rng(0)
    centre, radius = np.array([0.5, 0.0, 0.3]), 0.015
    pts = _cap(centre, radius, 400, rng)
    left, right = pts[pts[:, 1] > 0.003], pts[pts[:, 1] < -0.003]
    parts = [_detection(left), _detection(right)]
    d = np.linalg.norm(parts[0].centre - parts[1].centre)
    assert d < 0.9 * (parts[0].radius + parts[1].radius)  # interpenetrating: not two fruit
    joined = _merge_fragments(parts, PerceptionConfig(), CAM)
    assert len(joined) == 1
    assert np.linalg.norm(joined[0].centre - centre) < 0.002 and abs(joined[0].radius - radius) < 0.002
    assert joined[0].n_pixels == len(left) + len(right)


def test_touching_fruit_and_other_ripeness_stay_apart():
    rng = np.random.default_rng(1)
    a = _detection(_cap(np.array([0.5, 0.0, 0.3]), 0.015, 300, rng))
    b = _detection(_cap(np.array([0.5, 0.031, 0.3]), 0.015, 300, rng))  # touching neighbours
    assert len(_merge_fragments([a, b], PerceptionConfig(), CAM)) == 2
    c = _detection(_cap(np.array([0.5, 0.012, 0.3]), 0.015, 300, rng), ripe=False)  # overlapping, unripe
    assert len(_merge_fragments([a, c], PerceptionConfig(), CAM)) == 2


def test_pale_berry_half_hidden_by_foliage_is_detected():
    """An unripe berry with a leaf over half of it keeps its (fitted) sphere as an obstacle."""
    pale, green = (0.82, 0.86, 0.62, 1.0), (0.1, 0.45, 0.1, 1.0)
    target = np.array([0.5, 0.0, 0.3])
    spheres = [(tuple(target), 0.016, pale), ((0.455, 0.004, 0.3), 0.015, green)]
    frame = _render(spheres, _look_at(np.array([0.32, 0.0, 0.33]), target))
    unripe = [b for b in perceive(frame).berries if not b.ripe]
    assert len(unripe) == 1
    assert np.linalg.norm(unripe[0].centre - target) < 0.004 and abs(unripe[0].radius - 0.016) < 0.003
    # the ripe rule's extent bound (1.6) would drop this cap, and with it the obstacle
    strict = perceive(frame, PerceptionConfig(pale_radius_extent_max=1.6))
    assert not [b for b in strict.berries if not b.ripe]


@pytest.fixture(scope="module")
def policy():
    return PerceivePlanPickPolicy(DEFAULT_SPEC, PickConfig())


def test_pre_grasp_view_of_a_fragment_keeps_the_plan(policy):
    """At the pre-grasp, stems across the fruit can split it: a much smaller match, or two
    detections inside the planned sphere, is no reason to re-plan."""
    policy.reset()
    centre = np.array([0.55, 0.02, 0.32])
    policy._target = {"pick": centre + [0, 0, 0.02], "centre": centre, "radius": 0.015}
    def det(offset: list[float], radius: float, fragments: int = 1) -> SimpleNamespace:
        return SimpleNamespace(centre=centre + offset, radius=radius, fragments=fragments)

    whole = det([0.002, 0.0, 0.0], 0.014)
    assert not policy._fragmented(SimpleNamespace(berries=[whole]), whole)
    small = det([0.004, -0.006, 0.004], 0.008)
    assert policy._fragmented(SimpleNamespace(berries=[small]), small)
    a, b = det([0.0, 0.008, 0.0], 0.012), det([0.0, -0.008, 0.0], 0.011)
    assert policy._fragmented(SimpleNamespace(berries=[a, b]), a)
    joined = det([0.0, 0.003, 0.0], 0.019, fragments=2)  # perception joined the pieces: no better estimate
    assert policy._fragmented(SimpleNamespace(berries=[joined]), joined)
    neighbour = det([0.0, 0.04, 0.0], 0.015)
    assert not policy._fragmented(SimpleNamespace(berries=[whole, neighbour]), whole)


def test_empty_grip_after_the_pull_backs_off_for_a_fresh_attempt(policy):
    """The stub slipped out on the pull (the jaws read closed on nothing): no 'completed' retreat,
    the arm backs off and perceives again."""
    policy.reset()
    q = np.array([0.3, 0.9, 0.15, -1.2])
    pull = Plan(waypoints=np.array([q, q]), times=np.array([0.0, 0.01]), gripper=0.0, seg_rate=np.array([1.0]),
                seg_accel=np.array([np.inf]), label="pull")
    policy._queue = [_Phase("pull", pull), _Phase("retreat", pull)]
    policy._phase = "execute"
    policy.act(Observation(qpos=q, gripper=0.0, time=0.0, images={}))
    assert policy.info["missed_grasps"] == 1
    assert [ph.name for ph in policy._queue] == ["backoff"]
    assert not policy.done
