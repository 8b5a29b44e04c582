"""SCARA kinematics: Pinocchio forward kinematics, closed-form and damped-least-squares IK.

End poses are ``[x, y, z, roll, pitch, yaw]`` of the tool point (``tcp``) in the base
frame, with ``R = Rz(yaw) · Ry(pitch) · Rx(roll)`` (the URDF convention); for a SCARA roll
and pitch are zero and yaw is ``j1 + j2 + j4`` wrapped to (-π, π].

Command line::

    python -m robot.kinematics fk J1 J2 J3 J4     -> {"end_pose": [x, y, z, roll, pitch, yaw]}
    python -m robot.kinematics ik X Y Z YAW       -> {"solutions": [[j1, j2, j3, j4], ...]}

An unreachable pose or out-of-limit joints exit with status 2 and a one-line reason.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from robot.model import DEFAULT_SPEC, FINGER_JOINT_NAMES, JOINT_DIM, JOINT_NAMES, TCP_FRAME, URDF_PATH, ScaraSpec
from robot.validate import finite_float

_LIMIT_TOL = 1e-9


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to (-π, π]."""
    w = np.mod(np.asarray(a) + np.pi, 2.0 * np.pi) - np.pi
    w = np.where(w <= -np.pi, w + 2.0 * np.pi, w)
    return float(w) if np.ndim(w) == 0 else w


def _finite_vector(name: str, value: object, n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def _rpy_from_matrix(R: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw with R = Rz(yaw) Ry(pitch) Rx(roll) (same formula as the torch FK)."""
    pitch = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    roll = math.atan2(R[2, 1], R[2, 2])
    yaw = math.atan2(R[1, 0], R[0, 0])
    return np.array([roll, pitch, yaw])


def pose_from_matrix(T: np.ndarray) -> np.ndarray:
    """6-D end pose from a 4×4 homogeneous transform."""
    return np.concatenate([T[:3, 3], _rpy_from_matrix(T[:3, :3])])


class ScaraKinematics:
    """Kinematics of the SCARA from its URDF (Pinocchio) and its spec (closed form).

    Pinocchio loads the whole URDF; the finger joints are locked (reduced model) so that
    the configuration is exactly the four arm joints ``[j1, j2, j3, j4]``.
    """

    def __init__(self, spec: ScaraSpec = DEFAULT_SPEC, urdf_path: Path | str = URDF_PATH) -> None:
        import pinocchio as pin  # deferred: heavy import

        self._pin = pin
        self.spec = spec
        full = pin.buildModelFromUrdf(str(urdf_path))
        lock = [full.getJointId(n) for n in FINGER_JOINT_NAMES if full.existJointName(n)]
        self.model = pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full
        names = [self.model.names[i] for i in range(1, self.model.njoints)]
        if names != list(JOINT_NAMES):
            raise ValueError(f"URDF {urdf_path} has arm joints {names}, expected {list(JOINT_NAMES)}")
        self.data = self.model.createData()
        self.tcp_id = self.model.getFrameId(TCP_FRAME)
        self.lower = spec.joint_lower
        self.upper = spec.joint_upper
        self._lower_tol = (np.asarray(self.lower, dtype=np.float64) - _LIMIT_TOL).tolist()  # for the scalar check
        self._upper_tol = (np.asarray(self.upper, dtype=np.float64) + _LIMIT_TOL).tolist()
        self._check_urdf_limits()

    def _check_urdf_limits(self) -> None:
        lo = np.asarray(self.model.lowerPositionLimit)
        hi = np.asarray(self.model.upperPositionLimit)
        if not (np.allclose(lo, self.lower) and np.allclose(hi, self.upper)):
            raise ValueError("URDF joint limits differ from the spec; regenerate with robot.model.write_urdf")

    # ---- limits ------------------------------------------------------------------------
    def within_limits(self, q: np.ndarray, tol: float = _LIMIT_TOL) -> bool:
        """Whether every joint lies within its limits (``tol`` beyond them allowed); False for NaN."""
        q = np.asarray(q, dtype=np.float64)
        if tol != _LIMIT_TOL or q.shape != (JOINT_DIM,):
            return bool(np.all(q >= self.lower - tol) and np.all(q <= self.upper + tol))
        # the common case, called per IK branch: plain floats are several times faster than numpy here
        return all(a <= v <= b for v, a, b in zip(q.tolist(), self._lower_tol, self._upper_tol))

    def check_joints(self, q: object) -> np.ndarray:
        """Validate a joint vector: shape (4,), finite, within limits; else ``ValueError``."""
        arr = _finite_vector("joint vector", q, JOINT_DIM)
        if not self.within_limits(arr):
            bad = [f"{n}={v:.4g} not in [{lo:.4g}, {hi:.4g}]"
                   for n, v, lo, hi in zip(JOINT_NAMES, arr, self.lower, self.upper)
                   if not lo - _LIMIT_TOL <= v <= hi + _LIMIT_TOL]
            raise ValueError("joints outside limits: " + ", ".join(bad))
        return arr

    # ---- forward kinematics -------------------------------------------------------------
    def frame_transform(self, q: object, frame: str, check_limits: bool = True) -> np.ndarray:
        """4×4 pose of a URDF frame (link or fixed frame) in the base frame."""
        qq = self.check_joints(q) if check_limits else _finite_vector("joint vector", q, JOINT_DIM)
        if not self.model.existFrame(frame):
            raise ValueError(f"unknown frame {frame!r}")
        fid = self.model.getFrameId(frame)
        self._pin.framesForwardKinematics(self.model, self.data, qq)
        return np.asarray(self.data.oMf[fid].homogeneous).copy()

    def fk(self, q: object, check_limits: bool = True) -> np.ndarray:
        """6-D end pose of the tool point."""
        return pose_from_matrix(self.frame_transform(q, TCP_FRAME, check_limits))

    # ---- inverse kinematics -------------------------------------------------------------
    def ik(self, x: float, y: float, z: float, yaw: float) -> list[np.ndarray]:
        """Every closed-form solution (elbow left/right, J4 branches) within the limits.

        Returns an empty list if the pose is out of reach or every branch violates a limit.
        Raises ``ValueError`` on non-finite input.
        """
        x, y, z, yaw = _finite_vector("pose (x, y, z, yaw)", [x, y, z, yaw], 4)
        s = self.spec
        # The wrist axis sits tcp_offset behind the tool point along the tool's heading.
        wx = x - s.tcp_offset * math.cos(yaw)
        wy = y - s.tcp_offset * math.sin(yaw)
        l1, l2 = s.link1_length, s.link2_length
        r2 = wx * wx + wy * wy
        c2 = (r2 - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
        if c2 > 1.0 + 1e-12 or c2 < -1.0 - 1e-12:
            return []
        c2 = min(1.0, max(-1.0, c2))
        j3 = z - (s.column_height - s.quill_drop)
        solutions: list[np.ndarray] = []
        for sign in (1.0, -1.0):
            j2 = sign * math.acos(c2)
            j1 = math.atan2(wy, wx) - math.atan2(l2 * math.sin(j2), l1 + l2 * math.cos(j2))
            j1 = float(wrap_angle(j1))
            base_j4 = yaw - j1 - j2
            # J4 may reach the same heading on several turns; keep each one within limits.
            for turn in (-2, -1, 0, 1, 2):
                q = np.array([j1, j2, j3, base_j4 + 2.0 * math.pi * turn])
                if self.within_limits(q) and not any(np.allclose(q, p, atol=1e-12) for p in solutions):
                    solutions.append(np.clip(q, self.lower, self.upper))
        return solutions

    def ik_dls(self, target: object, q0: object | None = None, tol: float = 1e-9,
               max_iters: int = 200, damping: float = 1e-6) -> np.ndarray:
        """Damped-least-squares IK on (x, y, z, yaw) of the tool point with Pinocchio.

        ``target`` is ``[x, y, z, yaw]`` or a 6-D end pose (roll and pitch ignored: a
        4-DoF arm cannot change them). Raises ``ValueError`` if it does not converge to
        ``tol`` within the joint limits.
        """
        pin = self._pin
        t = np.asarray(target, dtype=np.float64)
        if t.shape == (6,):
            t = t[[0, 1, 2, 5]]
        t = _finite_vector("IK target (x, y, z, yaw)", t, 4)
        q = self.spec.home() if q0 is None else self.check_joints(q0)
        q = np.clip(q, self.lower, self.upper)
        rows = [0, 1, 2, 5]
        for _ in range(max_iters):
            pin.framesForwardKinematics(self.model, self.data, q)
            T = self.data.oMf[self.tcp_id]
            err = np.empty(4)
            err[:3] = t[:3] - T.translation
            err[3] = wrap_angle(t[3] - math.atan2(T.rotation[1, 0], T.rotation[0, 0]))
            if np.max(np.abs(err)) < tol:
                return q
            J = pin.computeFrameJacobian(self.model, self.data, q, self.tcp_id,
                                         pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[rows]
            dq = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(4), err)
            q = np.clip(q + dq, self.lower, self.upper)
        raise ValueError(f"IK did not converge to {t.tolist()} (residual {np.max(np.abs(err)):.3g})")


# ---- command line --------------------------------------------------------------------
def _main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m robot.kinematics", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    p_fk = sub.add_parser("fk", help="forward kinematics of joints J1 J2 J3 J4")
    p_fk.add_argument("joints", nargs=4, type=finite_float)
    p_ik = sub.add_parser("ik", help="every IK branch for tool point X Y Z and heading YAW")
    p_ik.add_argument("pose", nargs=4, type=finite_float, metavar="X Y Z YAW")
    args = parser.parse_args(argv)
    kin = ScaraKinematics()
    try:
        if args.cmd == "fk":
            print(json.dumps({"end_pose": [round(float(v), 12) for v in kin.fk(args.joints)]}))
            return 0
        solutions = kin.ik(*args.pose)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if not solutions:
        print("error: pose unreachable within the joint limits", file=sys.stderr)
        return 2
    print(json.dumps({"solutions": [[round(float(v), 12) for v in q] for q in solutions]}))
    return 0


if __name__ == "__main__":
    sys.exit(_main())
