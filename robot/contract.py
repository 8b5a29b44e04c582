"""The robot interface contract: checks every back-end (sim, hardware, fakes) must pass.

Use it from a test::

    from robot.contract import check_robot_contract
    def test_my_backend():
        check_robot_contract(lambda: MyRobot(...))

or on a real arm (it moves the arm a little, within limits, around its home pose).
Each check raises :class:`ContractViolation` (an ``AssertionError``, so pytest reports it as a
failed check) with a message naming the broken promise. The checks are explicit, not ``assert``
statements, so they also hold under ``python -O``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from robot.interface import CameraFrame, Observation, Robot
from robot.kinematics import ScaraKinematics
from robot.model import ACTION_DIM, JOINT_DIM


class ContractViolation(AssertionError):
    """A back-end broke a promise of the robot interface (the message names it)."""


def _require(condition: bool, message: str) -> None:
    """Raise :class:`ContractViolation` with ``message`` unless ``condition`` holds."""
    if not condition:
        raise ContractViolation(message)


@dataclass(frozen=True)
class ContractOptions:
    """Tolerances for back-ends that are not exact (a real arm's encoders, physics lag)."""

    deterministic: bool = True  # the same reset seed gives the same observation
    pose_tol_m: float = 1e-4  # camera pose vs forward kinematics of the observed joints
    track_tol: float = 0.02  # joint tracking error after settling (rad / m)
    settle_steps: int = 90
    reset_options: tuple[tuple[str, object], ...] = ()


def _check_frame(name: str, frame: CameraFrame) -> None:
    _require(isinstance(frame, CameraFrame), f"image {name} is not a CameraFrame")
    h, w = frame.rgb.shape[:2]
    _require(frame.rgb.dtype == np.uint8 and frame.rgb.shape == (h, w, 3), f"{name}: rgb must be H×W×3 uint8")
    K = frame.K
    _require(K[0, 0] > 0 and K[1, 1] > 0, f"{name}: focal lengths must be positive")
    _require(0 <= K[0, 2] <= w and 0 <= K[1, 2] <= h, f"{name}: principal point outside the image")
    R = frame.pose[:3, :3]
    _require(np.allclose(R @ R.T, np.eye(3), atol=1e-6), f"{name}: pose rotation is not orthonormal")
    _require(abs(np.linalg.det(R) - 1.0) < 1e-6, f"{name}: pose rotation is not right-handed")
    _require(np.allclose(frame.pose[3], [0, 0, 0, 1]), f"{name}: pose is not homogeneous")
    if frame.depth is not None:
        d = frame.depth
        _require(d.shape == (h, w), f"{name}: depth shape differs from rgb")
        finite = d[np.isfinite(d)]
        _require(np.all(finite >= 0), f"{name}: negative depth")


def _check_observation(robot: Robot, obs: Observation, kin: ScaraKinematics, opts: ContractOptions) -> None:
    _require(isinstance(obs, Observation), "observe()/reset() must return an Observation")
    _require(obs.qpos.shape == (JOINT_DIM,) and np.all(np.isfinite(obs.qpos)), "qpos must be 4 finite values")
    _require(kin.within_limits(obs.qpos, tol=1e-3), f"qpos {obs.qpos} outside the joint limits")
    _require(0.0 - 1e-3 <= obs.gripper <= robot.spec.gripper_max_opening + 1e-3, "gripper opening out of range")
    _require(set(obs.images) == set(robot.camera_names),
             f"images {sorted(obs.images)} differ from the robot's cameras {sorted(robot.camera_names)}")
    for name, frame in obs.images.items():
        _check_frame(name, frame)
        cam = robot.spec.camera(name)
        expected = kin.frame_transform(obs.qpos, cam.optical_frame, check_limits=False)
        err = np.abs(frame.pose[:3, 3] - expected[:3, 3]).max()
        _require(err <= opts.pose_tol_m, f"{name}: camera pose differs from FK by {err:.3g} m")
        if cam.has_depth:
            _require(frame.depth is not None, f"{name}: this camera has depth but the frame carries none")


def check_robot_contract(make_robot: Callable[[], Robot], opts: ContractOptions = ContractOptions()) -> None:
    """Run every contract check on fresh robots from ``make_robot``."""
    reset_kwargs = dict(opts.reset_options)
    robot = make_robot()
    kin = ScaraKinematics(robot.spec)
    try:
        _require(robot.control_hz > 0 and abs(robot.dt - 1.0 / robot.control_hz) < 1e-12,
                 f"control_hz {robot.control_hz} must be positive and dt {robot.dt} its inverse")
        obs = robot.reset(seed=3, **reset_kwargs)
        _check_observation(robot, obs, kin, opts)
        obs2 = robot.observe()
        _check_observation(robot, obs2, kin, opts)

        # Bad actions raise ValueError and leave the robot where it was.
        before = robot.observe().qpos
        for bad in (np.zeros(ACTION_DIM - 1), np.zeros((1, ACTION_DIM)), np.full(ACTION_DIM, np.nan),
                    np.array([0.0, 0.0, np.inf, 0.0, 0.0]), "not an action"):
            try:
                robot.act(bad)
            except ValueError:
                pass
            else:
                raise ContractViolation(f"act({bad!r}) did not raise ValueError")
        after = robot.observe().qpos
        _require(np.allclose(before, after, atol=opts.track_tol), "a rejected action moved the robot")

        # Out-of-limit targets are clamped, and act returns what was applied.
        wild = np.append(robot.spec.joint_upper + 10.0, 1.0)
        applied = robot.act(wild)
        _require(applied.shape == (ACTION_DIM,), "act must return the 5-D applied action")
        _require(np.all(applied <= robot.spec.action_upper + 1e-12), "applied action exceeds the limits")
        _require(np.allclose(applied, robot.spec.action_upper), "out-of-limit targets must clamp to the limits")

        # Time advances by one control period per act().
        t0 = robot.observe().time
        robot.act(np.append(robot.observe().qpos, robot.spec.gripper_max_opening))
        t1 = robot.observe().time
        _require(abs((t1 - t0) - robot.dt) < 0.5 * robot.dt, f"time advanced {t1 - t0:.4f} s, expected {robot.dt:.4f}")

        # A reachable target near home is tracked.
        robot.reset(seed=4, **reset_kwargs)
        target = robot.spec.home() + np.array([0.15, -0.15, 0.03, 0.2])
        target = np.clip(target, robot.spec.joint_lower, robot.spec.joint_upper)
        action = np.append(target, 0.5 * robot.spec.gripper_max_opening)
        for _ in range(opts.settle_steps):
            robot.act(action)
        obs = robot.observe()
        _check_observation(robot, obs, kin, opts)
        err = np.abs(obs.qpos - target).max()
        _require(err <= opts.track_tol, f"joints did not reach a reachable target (error {err:.3g})")
        _require(abs(obs.gripper - action[4]) <= max(opts.track_tol, 2e-3), "gripper did not reach its target")

        if opts.deterministic:
            a = robot.reset(seed=11, **reset_kwargs)
            first = {name: frame.rgb for name, frame in a.images.items()}  # frames are valid until the next reset
            b = robot.reset(seed=11, **reset_kwargs)
            _require(np.array_equal(a.qpos, b.qpos), "the same seed gave different initial joints")
            for name, rgb in first.items():
                _require(np.array_equal(rgb, b.images[name].rgb), f"{name}: same seed, other image")
    finally:
        robot.close()
    robot.close()  # idempotent
    try:
        robot.act(np.zeros(ACTION_DIM))
    except RuntimeError:
        pass
    else:
        raise ContractViolation("act() after close() must raise RuntimeError")
    with make_robot() as r:
        r.reset(seed=0, **reset_kwargs)
    _require(r.closed, "leaving the context manager must close the robot")
