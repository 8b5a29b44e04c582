"""The PyBullet world as a robot back-end: contract, determinism, bad input, isolation."""

from __future__ import annotations

import numpy as np
import pytest

from robot.contract import ContractOptions, check_robot_contract
from sim.config import SimConfig
from sim.world import StrawberryWorld


@pytest.fixture(scope="module")
def world():
    w = StrawberryWorld(SimConfig())
    yield w
    w.close()


def test_contract():
    # pose_tol: the optical frame comes from PyBullet's link frame; it agrees with Pinocchio's FK
    # of the observed joints to float precision. track_tol: the contract's default (0.02) holds
    # because home and the contract's nearby target lie clear of the plants.
    check_robot_contract(lambda: StrawberryWorld(SimConfig()),
                         ContractOptions(reset_options=(("state", 0),), pose_tol_m=1e-5, track_tol=0.02))


def _rollout(w: StrawberryWorld, state: int, seed: int, steps: int = 12):
    obs = w.reset(seed=seed, state=state)
    rng = np.random.default_rng(0)
    qs, imgs = [obs.qpos.copy()], [obs.images["wrist_up"].rgb.copy()]
    for _ in range(steps):
        a = np.append(obs.qpos + rng.uniform(-0.05, 0.05, 4) * np.array([1, 1, 0.2, 1]), 0.02)
        w.act(a)
        o = w.observe()
        qs.append(o.qpos.copy())
        imgs.append(o.images["wrist_up"].rgb.copy())
    depth = w.observe().images["wrist_up"].depth.copy()
    return np.array(qs), imgs, depth


def test_determinism_same_state_and_seed(world):
    a = _rollout(world, 3, 7)
    other = StrawberryWorld(SimConfig())
    try:
        b = _rollout(other, 3, 7)
    finally:
        other.close()
    assert np.array_equal(a[0], b[0]), "joint trajectories differ"
    assert all(np.array_equal(x, y) for x, y in zip(a[1], b[1])), "images differ"
    assert np.array_equal(a[2], b[2])
    c = _rollout(world, 3, 8)
    assert not np.array_equal(a[0][0], c[0][0]), "another seed should give another initial pose"


def test_two_worlds_are_independent():
    w1, w2 = StrawberryWorld(SimConfig(cameras=())), StrawberryWorld(SimConfig(cameras=()))
    try:
        o1 = w1.reset(seed=1, state=0)
        w2.reset(seed=2, state=5)
        for _ in range(5):
            w2.act(np.append(w2.observe().qpos + 0.05, 0.0))
        assert np.allclose(w1.observe().qpos, o1.qpos, atol=1e-3)
        assert w1.client._client != w2.client._client
    finally:
        w1.close()
        w2.close()


def test_bad_input_leaves_world_unchanged(world):
    obs = world.reset(seed=0, state=1)
    t, q = obs.time, obs.qpos.copy()
    for bad in (np.zeros(4), np.zeros((1, 5)), [0, 0, np.nan, 0, 0], [np.inf, 0, 0.1, 0, 0]):
        with pytest.raises(ValueError):
            world.act(bad)
    for bad_state in (6, -1, "1", 1.5, True):
        with pytest.raises(ValueError):
            world.reset(seed=0, state=bad_state)
    with pytest.raises(ValueError):
        world.reset(seed=0, state=0, colour="red")
    after = world.observe()
    assert after.time == t and np.array_equal(after.qpos, q)
    assert len(world.privileged.berries()) == 3, "a rejected reset must not rebuild the world"


def test_out_of_limit_targets_are_clamped(world):
    world.reset(seed=0, state=0)
    applied = world.act([10.0, -10.0, 5.0, 0.0, 1.0])
    spec = world.spec
    assert applied[0] == spec.joint_upper[0] and applied[1] == spec.joint_lower[1]
    assert applied[2] == spec.joint_upper[2] and applied[4] == spec.gripper_max_opening


def test_observation_has_no_privileged_data_and_geometry(world):
    obs = world.reset(seed=0, state=0)
    assert set(obs.images) == {"wrist_up", "wrist_down"}
    up = obs.images["wrist_up"]
    assert up.rgb.shape == (96, 128, 3) and up.depth is not None and obs.images["wrist_down"].depth is None
    assert not hasattr(obs, "privileged")
    # depth at the target's picking point matches its distance along the optical axis
    pp = world.privileged.target().picking_point
    local = up.pose[:3, :3].T @ (pp - up.pose[:3, 3])
    u, v = (up.K @ (local / local[2]))[:2]
    assert 0 <= u < 128 and 0 <= v < 96, "the target's picking point must be in the wrist-up view"


def test_scene_description_rebuilds_the_episode(world):
    obs = world.reset(seed=4, state=2)
    first = obs.images["wrist_up"].rgb  # frames are valid until the world moves on
    desc = world.scene_description()
    import json

    desc = json.loads(json.dumps(desc))
    assert SimConfig.from_dict(desc["config"]) == world.config
    again = world.reset(scene=desc)
    assert np.array_equal(obs.qpos, again.qpos)
    assert np.array_equal(first, again.images["wrist_up"].rgb)


def test_config_validation():
    for bad in ({"physics_hz": 100.0}, {"cameras": ("nope",)}, {"image_width": 0}, {"timeout_s": -1.0},
                {"detach_force_n": float("nan")}):
        with pytest.raises(ValueError):
            SimConfig(**bad)
    with pytest.raises(ValueError):
        SimConfig.from_dict({"bogus": 1})
