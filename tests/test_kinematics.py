"""Kinematics: FK/IK round trips, DLS IK, torch FK against Pinocchio, bad input, the CLI."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from robot.kinematics import ScaraKinematics, wrap_angle
from robot.torch_fk import TorchFK


def _random_joints(kin: ScaraKinematics, n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(kin.lower, kin.upper, size=(n, 4))


def test_fk_is_planar_scara(kin):
    for q in _random_joints(kin, 20, 1):
        pose = kin.fk(q)
        assert abs(pose[3]) < 1e-12 and abs(pose[4]) < 1e-12
        assert pose[5] == pytest.approx(wrap_angle(q[0] + q[1] + q[3]), abs=1e-12)


def test_ik_round_trip_every_branch(kin):
    """≥1000 random reachable poses: each returned branch reproduces the pose within 1e-6."""
    joints = _random_joints(kin, 1200, 2)
    n_two_branch = 0
    for q in joints:
        pose = kin.fk(q)
        solutions = kin.ik(pose[0], pose[1], pose[2], pose[5])
        assert solutions, f"no IK for the pose of {q}"
        assert any(np.allclose(s, q, atol=1e-6) for s in solutions), "the original joints are not among the branches"
        n_two_branch += len(solutions) >= 2
        for s in solutions:
            assert kin.within_limits(s)
            back = kin.fk(s)
            assert np.abs(back[:3] - pose[:3]).max() < 1e-6
            assert abs(wrap_angle(back[5] - pose[5])) < 1e-6
    assert n_two_branch > 100, "elbow-left and elbow-right branches should both appear often"


def test_ik_unreachable_and_bad_input(kin):
    assert kin.ik(2.0, 0.0, 0.2, 0.0) == []  # beyond the arm's reach
    assert kin.ik(0.4, 0.0, 5.0, 0.0) == []  # beyond J3's travel
    with pytest.raises(ValueError):
        kin.ik(float("nan"), 0.0, 0.2, 0.0)
    with pytest.raises(ValueError):
        kin.fk([0.0, 0.0, 0.1])
    with pytest.raises(ValueError):
        kin.fk([0.0, 0.0, np.inf, 0.0])
    with pytest.raises(ValueError, match="outside limits"):
        kin.fk([0.0, 0.0, 1.0, 0.0])
    with pytest.raises(ValueError):
        kin.frame_transform([0, 0, 0.1, 0], "no_such_frame")


def test_dls_ik_converges(kin):
    rng = np.random.default_rng(3)
    for q in _random_joints(kin, 30, 4):
        target = kin.fk(q)
        q0 = np.clip(q + rng.normal(0, 0.2, 4) * np.array([1, 1, 0.1, 1]), kin.lower, kin.upper)
        sol = kin.ik_dls(target, q0=q0)
        back = kin.fk(sol)
        assert np.abs(back[:3] - target[:3]).max() < 1e-6
        assert abs(wrap_angle(back[5] - target[5])) < 1e-6
    with pytest.raises(ValueError):
        kin.ik_dls([3.0, 0.0, 0.2, 0.0])


def test_torch_fk_matches_pinocchio(kin):
    fk = TorchFK()
    q = _random_joints(kin, 256, 5)
    ours = fk(torch.tensor(q)).numpy()
    ref = np.stack([kin.fk(qi) for qi in q])
    assert np.abs(ours - ref).max() < 1e-6
    # Camera frames, batched with an extra leading dimension.
    cam = TorchFK(frame="wrist_up_optical_frame")
    T = cam.transform(torch.tensor(q[:8]).reshape(2, 4, 4)).reshape(8, 4, 4).numpy()
    for qi, Ti in zip(q[:8], T):
        assert np.abs(Ti - kin.frame_transform(qi, "wrist_up_optical_frame")).max() < 1e-6


def test_torch_fk_is_differentiable_and_float32():
    fk = TorchFK()
    q = torch.tensor([[0.1, 0.5, 0.1, -0.2]], requires_grad=True)
    pose = fk(q)
    assert pose.dtype == torch.float32 and pose.shape == (1, 6)
    pose[..., :3].sum().backward()
    assert q.grad is not None and torch.all(torch.isfinite(q.grad))
    assert q.grad[0, 2] == pytest.approx(1.0)  # z moves one-for-one with J3
    with pytest.raises(ValueError):
        fk(torch.zeros(3, 5))


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "robot.kinematics", *args], capture_output=True, text=True,
                          check=False)


def test_cli_fk_ik_round_trip():
    out = _cli("fk", "0.2", "0.8", "0.1", "-0.3")
    assert out.returncode == 0, out.stderr
    pose = json.loads(out.stdout)["end_pose"]
    assert len(pose) == 6
    out = _cli("ik", str(pose[0]), str(pose[1]), str(pose[2]), str(pose[5]))
    assert out.returncode == 0, out.stderr
    sols = json.loads(out.stdout)["solutions"]
    assert any(np.allclose(s, [0.2, 0.8, 0.1, -0.3], atol=1e-6) for s in sols)


def test_cli_errors():
    out = _cli("ik", "3", "0", "0.2", "0")
    assert out.returncode == 2 and "unreachable" in out.stderr and out.stdout == ""
    out = _cli("fk", "0", "0", "9", "0")
    assert out.returncode == 2 and "outside limits" in out.stderr
    out = _cli("fk", "nan", "0", "0.1", "0")
    assert out.returncode == 2
