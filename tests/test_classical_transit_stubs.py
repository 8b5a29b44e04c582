"""Other berries' stubs in the classical transit model (a finger sweeping past snags a thin stub)."""

from __future__ import annotations

import numpy as np
import pytest

from baselines.perceive_plan_pick.perception import BerryDetection, SceneEstimate
from baselines.perceive_plan_pick.policy import PerceivePlanPickPolicy, PickConfig
from robot.model import DEFAULT_SPEC

UP = np.array([0.0, 0.0, 1.0])


def _berry(centre, radius: float = 0.013, ripe: bool = False) -> BerryDetection:
    c = np.asarray(centre, dtype=float)
    return BerryDetection(ripe=ripe, centre=c, radius=radius, axis=UP, picking_point=c + (radius + 0.01) * UP,
                          mask=np.zeros((4, 4), bool), points=np.zeros((0, 3)), fit_rms=0.0, n_pixels=100)


def _scene(berries: list[BerryDetection], target: int = 0) -> SceneEstimate:
    empty = np.zeros((4, 4), bool)
    return SceneEstimate(berries=berries, target=target, points=np.zeros((0, 3)), point_labels=np.zeros(0, int),
                         ripe_mask=empty, unripe_mask=empty, green_mask=empty, camera_pose=np.eye(4))


@pytest.fixture(scope="module")
def policy():
    return PerceivePlanPickPolicy(DEFAULT_SPEC, PickConfig())


def test_balls_run_up_every_other_berrys_stub_and_none_up_the_targets(policy):
    target, other = _berry([0.55, 0.0, 0.33], ripe=True), _berry([0.51, -0.04, 0.34])
    balls = policy._stub_spheres(_scene([target, other]))
    centres = np.array([b.centre for b in balls])
    assert len(balls) >= 5 and all(b.radius == policy.config.transit_stub_radius for b in balls)
    np.testing.assert_allclose(centres[:, :2], np.tile(other.centre[:2], (len(balls), 1)))  # straight up its axis
    assert centres[:, 2].min() == pytest.approx(other.top[2])
    assert centres[:, 2].max() == pytest.approx(other.top[2] + policy.config.transit_stub_length)
    off = PerceivePlanPickPolicy(DEFAULT_SPEC, PickConfig(transit_stub_length=0.0))
    assert off._stub_spheres(_scene([target, other])) == ()
    with pytest.raises(ValueError):
        PickConfig(transit_stub_radius=0.0)


def test_transit_tries_the_model_with_stubs_first_and_the_one_without_them_after(policy):
    two = _scene([_berry([0.55, 0.0, 0.33], ripe=True), _berry([0.51, -0.04, 0.34])])
    levels = policy._transit_levels(two)
    assert [lv.get("stubs", False) for lv in levels] == [True, True, True, False, False, False]
    assert levels[:3] == [dict(lv, stubs=True) for lv in levels[3:]]
    assert levels[0] == {"exclude_target": False, "stubs": True}
    alone = _scene([_berry([0.55, 0.0, 0.33], ripe=True)])
    assert all("stubs" not in lv for lv in policy._transit_levels(alone))  # nobody else's stub to add


def test_a_pose_with_the_jaws_on_a_neighbours_stub_is_free_only_without_the_stubs(policy):
    q = np.array([-0.9, 1.6, 0.26, 0.3])
    tcp = policy.kin.fk(q, check_limits=False)[:3]
    arm = policy.arm.centres(q, policy.spec.gripper_max_opening)  # the arm's covering spheres at q
    hand = arm[np.linalg.norm(arm - tcp, axis=1) < 0.04]  # the hand's spheres
    tip = hand[np.argmin(hand[:, 2])]  # the lowest: a fingertip
    neighbour = _berry(tip - (0.013 + 0.02) * UP)  # its top 2 cm below the fingertip, its stub up through it
    target = _berry(tcp + np.array([0.0, 0.12, 0.0]), ripe=True)  # far from the arm
    scene = _scene([target, neighbour])
    without = policy._transit_checker(scene, exclude_target=False)
    with_stubs = policy._transit_checker(scene, exclude_target=False, stubs=True)
    assert np.linalg.norm(tip - neighbour.top) < policy.config.transit_stub_length
    gaps = np.linalg.norm(arm - neighbour.centre, axis=1) - neighbour.radius
    assert gaps.min() > 0.0  # the fruit itself is clear of the arm's spheres' centres
    assert with_stubs.is_valid(q) is False
    assert without.is_valid(q) is True
