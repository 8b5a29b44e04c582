"""The robot interface: value types, action validation and the contract on the fake back-end."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from robot.contract import ContractOptions, ContractViolation, check_robot_contract
from robot.fake import KinematicRobot
from robot.interface import CameraFrame, Observation, Policy, make_action, validate_action
from robot.model import DEFAULT_SPEC


def test_camera_frame_validation():
    rgb = np.zeros((4, 6, 3), np.uint8)
    frame = CameraFrame(rgb=rgb, K=np.eye(3), pose=np.eye(4), depth=np.ones((4, 6)))
    assert frame.width == 6 and frame.height == 4 and frame.depth.dtype == np.float32
    with pytest.raises(ValueError):
        CameraFrame(rgb=rgb.astype(np.float32), K=np.eye(3), pose=np.eye(4))
    with pytest.raises(ValueError):
        CameraFrame(rgb=rgb, K=np.eye(3), pose=np.eye(4), depth=np.ones((3, 6)))
    with pytest.raises(ValueError):
        CameraFrame(rgb=rgb, K=np.full((3, 3), np.nan), pose=np.eye(4))


def test_observation_validation():
    obs = Observation(qpos=[0, 0, 0.1, 0], gripper=0.01, time=0.0)
    assert obs.qpos.dtype == np.float64 and obs.qvel.shape == (4,)
    with pytest.raises(ValueError):
        Observation(qpos=[0, 0, 0.1], gripper=0.0, time=0.0)


def test_validate_action_clamps_and_rejects():
    a = validate_action([10, -10, 0.1, 0, 1.0])
    assert a[0] == DEFAULT_SPEC.joint_upper[0] and a[1] == DEFAULT_SPEC.joint_lower[1]
    assert a[4] == DEFAULT_SPEC.gripper_max_opening
    for bad in ([0, 0, 0, 0], [0, 0, np.nan, 0, 0], [[0, 0, 0, 0, 0]]):
        with pytest.raises(ValueError):
            validate_action(bad)
    assert make_action([0, 0, 0.1, 0], 0.02).shape == (5,)


def test_fake_backend_passes_contract():
    check_robot_contract(lambda: KinematicRobot(image_size=(32, 24)))


def test_contract_catches_a_broken_backend():
    """A back-end that ignores clamping fails the contract: the test can fail."""

    class NoClamp(KinematicRobot):
        def act(self, action):
            a = np.asarray(action, dtype=float)
            if a.shape != (5,) or not np.all(np.isfinite(a)):
                raise ValueError("bad action")
            self._apply(a)
            return a

    with pytest.raises(ContractViolation, match="limits"):
        check_robot_contract(lambda: NoClamp(image_size=(32, 24)), ContractOptions())


def test_contract_checks_hold_under_python_O():
    """``python -O`` strips ``assert`` statements; the contract's checks are explicit and still raise:
    the broken-back-end test above, run again in a ``python -O`` process."""
    test = f"{Path(__file__).name}::test_contract_catches_a_broken_backend"
    done = subprocess.run([sys.executable, "-O", "-c", "import sys; assert False; sys.exit(3)"], check=False)
    assert done.returncode == 3  # this interpreter really strips asserts under -O (the exit is reached)
    done = subprocess.run([sys.executable, "-O", "-m", "pytest", "-q", "-p", "no:cacheprovider", test],
                          cwd=Path(__file__).parent, capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0 and "1 passed" in done.stdout, done.stdout[-2000:] + done.stderr[-2000:]


def test_policy_protocol():
    class Hold:
        def reset(self) -> None:
            pass

        def act(self, obs):
            return make_action(obs.qpos, obs.gripper)

    assert isinstance(Hold(), Policy)
    with KinematicRobot(image_size=(16, 12)) as robot:
        obs = robot.reset(seed=0)
        applied = robot.act(Hold().act(obs))
        assert np.allclose(applied[:4], obs.qpos)
