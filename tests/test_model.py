"""The SCARA model: spec validation, the URDF in step with the spec, both loaders agree."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from robot.model import DEFAULT_SPEC, URDF_PATH, CameraSpec, JointSpec, ScaraSpec, urdf_text


def test_committed_urdf_matches_spec():
    assert URDF_PATH.read_text() == urdf_text(DEFAULT_SPEC), "regenerate: python -m robot.model"


def test_spec_rejects_bad_values():
    with pytest.raises(ValueError):
        JointSpec("j1", "revolute", 1.0, -1.0, 1.0, 1.0)
    with pytest.raises(ValueError):
        JointSpec("j1", "spherical", -1.0, 1.0, 1.0, 1.0)
    with pytest.raises(ValueError):
        dataclasses.replace(DEFAULT_SPEC, link1_length=-0.1)
    with pytest.raises(ValueError):
        dataclasses.replace(DEFAULT_SPEC, joints=DEFAULT_SPEC.joints[::-1])
    with pytest.raises(ValueError):
        CameraSpec("c", (0, 0, 0), 0.0, fov_v_deg=200.0, has_depth=False, near=0.1, far=1.0)
    with pytest.raises(ValueError):
        DEFAULT_SPEC.camera("nope")


def test_intrinsics_follow_vertical_fov():
    cam = DEFAULT_SPEC.camera("wrist_up")
    K = cam.intrinsics(640, 480)
    assert K[1, 1] == pytest.approx(480 / (2 * np.tan(np.radians(cam.fov_v_deg) / 2)))
    assert K[0, 0] == K[1, 1] and K[0, 2] == pytest.approx(319.5) and K[1, 2] == pytest.approx(239.5)
    with pytest.raises(ValueError):
        cam.intrinsics(0, 10)


def test_action_limits_shape():
    spec = ScaraSpec()
    assert spec.action_lower.shape == (5,) and spec.action_upper.shape == (5,)
    assert spec.action_upper[4] == pytest.approx(2 * spec.finger_travel)
    assert np.all(spec.home() >= spec.joint_lower) and np.all(spec.home() <= spec.joint_upper)


def test_pybullet_and_pinocchio_agree(kin):
    """The same URDF gives the same tool and camera frames in PyBullet and Pinocchio."""
    import pybullet as pb

    cid = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(str(URDF_PATH), useFixedBase=True, physicsClientId=cid)
        index = {pb.getJointInfo(body, i, physicsClientId=cid)[12].decode(): i
                 for i in range(pb.getNumJoints(body, physicsClientId=cid))}
        rng = np.random.default_rng(0)
        frames = ["tcp", "wrist_up_optical_frame", "wrist_down_optical_frame"]
        for _ in range(50):
            q = rng.uniform(kin.lower, kin.upper)
            for j in range(4):
                pb.resetJointState(body, j, q[j], physicsClientId=cid)
            for frame in frames:
                state = pb.getLinkState(body, index[frame], computeForwardKinematics=1, physicsClientId=cid)
                pos, quat = np.array(state[4]), state[5]
                R = np.array(pb.getMatrixFromQuaternion(quat)).reshape(3, 3)
                T = kin.frame_transform(q, frame)
                assert np.abs(pos - T[:3, 3]).max() < 1e-6, frame
                assert np.abs(R - T[:3, :3]).max() < 1e-6, frame
    finally:
        pb.disconnect(cid)


def test_cameras_look_forward(kin):
    """At home both optical axes point along the gripper (+x), the upper one tilted down."""
    q = DEFAULT_SPEC.home()
    yaw = kin.fk(q)[5]
    heading = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    up = kin.frame_transform(q, "wrist_up_optical_frame")
    down = kin.frame_transform(q, "wrist_down_optical_frame")
    assert up[:3, 2] @ heading > 0.9 and up[2, 2] < 0
    assert down[:3, 2] @ heading > 0.9 and down[2, 2] > 0
    assert up[2, 3] > down[2, 3]
