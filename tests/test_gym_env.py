"""The Gymnasium environment: the checker, the same episodes as the world, truncation and termination."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest

from sim.gym import ENV_ID, StrawberryPickEnv  # registers the id

SIZE = (32, 24)


def _make(**kw):
    return gymnasium.make(ENV_ID, image_size=SIZE, **kw)


def test_check_env_passes():
    from gymnasium.utils.env_checker import check_env

    env = _make(state=0, timeout_s=1.0)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env.unwrapped)
        # The physical (not [-1, 1]) action box is intended; nothing else may be flagged.
        flagged = [str(w.message) for w in caught if "symmetric and normalized" not in str(w.message)]
        assert not flagged, flagged
    finally:
        env.close()


def test_module_prefixed_id_and_spaces():
    env = gymnasium.make("sim.gym:StrawberryPick-v0", state=2, cameras="wrist_up", image_size=SIZE)
    try:
        obs, info = env.reset(seed=3)
        assert set(obs) == {"qpos", "qvel", "gripper", "images"}
        assert set(obs["images"]) == {"wrist_up"} and obs["images"]["wrist_up"].shape == (SIZE[1], SIZE[0], 3)
        assert env.observation_space.contains(obs)
        assert env.action_space.shape == (5,)
        assert info["state"] == 2 and info["seed"] == 3 and info["category"] is None
    finally:
        env.close()


def test_reset_gives_the_worlds_episode():
    from sim.world import StrawberryWorld

    env = _make(state=3)
    try:
        obs, _ = env.reset(seed=11)
        with StrawberryWorld(env.unwrapped.world.config) as world:
            ref = world.reset(seed=11, state=3)
            frames = {cam: ref.images[cam].rgb for cam in ref.images}  # read while the world is open
        np.testing.assert_array_equal(obs["qpos"], ref.qpos)
        np.testing.assert_array_equal(obs["qvel"], ref.qvel)
        assert set(frames) == set(obs["images"])
        for cam, rgb in frames.items():
            np.testing.assert_array_equal(obs["images"][cam], rgb)
        obs2, _ = env.reset(options={"state": 3}, seed=11)
        np.testing.assert_array_equal(obs2["images"]["wrist_up"], obs["images"]["wrist_up"])
        with pytest.raises(ValueError, match="unknown state"):
            env.reset(seed=1, options={"state": 9})
    finally:
        env.close()


def test_random_actions_end_truncated_at_the_timeout():
    env = _make(state=0, timeout_s=1.0)
    try:
        obs, _ = env.reset(seed=5)
        rng = np.random.default_rng(0)
        start = np.append(obs["qpos"], env.unwrapped.world.spec.gripper_max_opening)
        steps, rewards = 0, 0.0
        terminated = truncated = False
        while not (terminated or truncated):  # small random moves about the start pose: no contact
            action = start + rng.uniform(-0.02, 0.02, 5) * np.array([1, 1, 0.2, 1, 0])
            obs, reward, terminated, truncated, info = env.step(action)
            rewards += reward
            steps += 1
        assert truncated and not terminated and rewards == 0.0
        assert info["reason"].startswith("timeout") and not info["is_success"]
        assert steps == round(1.0 * env.unwrapped.world.control_hz)
        assert info["grasp"]["min_tcp_to_pick_m"] > 0
    finally:
        env.close()


def test_scripted_expert_through_the_env_terminates_with_reward_one():
    from sim.expert import ScriptedExpert

    env = _make(state=0)
    try:
        env.reset(seed=1)
        inner: StrawberryPickEnv = env.unwrapped
        world = inner.world
        expert = ScriptedExpert(world.privileged, world.spec, seed=1, control_hz=world.control_hz)
        total, terminated, truncated = 0.0, False, False
        while not (terminated or truncated):
            _, reward, terminated, truncated, info = env.step(expert.act(inner.robot_observation()))
            total += reward
        assert terminated and not truncated, info["reason"]
        assert total == 1.0 and info["is_success"] and info["category"] == "success"
        assert info["outcome"]["category"] == "success" and info["grasp"]["first_close"] is not None
    finally:
        env.close()


def test_render_and_bad_arguments():
    env = _make(state=0, render_mode="rgb_array")
    try:
        env.reset(seed=0)
        assert env.render().shape == (SIZE[1], 2 * SIZE[0], 3)
    finally:
        env.close()
    with pytest.raises(ValueError, match="unknown state"):
        StrawberryPickEnv(state=7)
    with pytest.raises(ValueError, match="render_mode"):
        StrawberryPickEnv(render_mode="human")
