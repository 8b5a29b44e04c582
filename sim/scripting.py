"""Scripted straight-line tool moves (closed-form IK per control step) for tests and tools.

Joint-space moves between two far-apart IK solutions curve through the scene (each joint
runs at its own velocity limit); these helpers interpolate the tool point instead.
"""

from __future__ import annotations

import math

import numpy as np

from robot.interface import Robot
from robot.kinematics import ScaraKinematics


def ik_near(kin: ScaraKinematics, point: np.ndarray, yaw: float, q_ref: np.ndarray) -> np.ndarray:
    """The IK solution (elbow as at home, j2 > 0, if possible) nearest to ``q_ref``."""
    sols = kin.ik(float(point[0]), float(point[1]), float(point[2]), float(yaw))
    if not sols:
        raise ValueError(f"tool pose {np.round(point, 4).tolist()} yaw {yaw:.3f} is unreachable")
    pref = [q for q in sols if q[1] > 0] or sols
    return min(pref, key=lambda q: float(np.abs(q - q_ref).sum()))


def heading_to(point: np.ndarray) -> float:
    """Radial heading from the base towards ``point`` (rad)."""
    return math.atan2(float(point[1]), float(point[0]))


class ToolMover:
    """Moves a robot's tool point along straight lines, ``step`` metres per control step."""

    def __init__(self, robot: Robot, kin: ScaraKinematics, q0: np.ndarray) -> None:
        self.robot = robot
        self.kin = kin
        self.q = np.asarray(q0, dtype=float)
        self.tcp = kin.fk(self.q, check_limits=False)[:3]

    def move(self, target: np.ndarray, yaw: float, gripper: float, step: float = 0.004, hold: int = 5,
             stop_when_done: bool = True) -> bool:
        """Go to ``target`` then hold ``hold`` steps; returns True if the episode ended on the way."""
        start = self.tcp.copy()
        target = np.asarray(target, dtype=float)
        n = max(1, math.ceil(np.linalg.norm(target - start) / step))
        for k in range(1, n + hold + 1):
            p = start + (target - start) * min(1.0, k / n)
            self.q = ik_near(self.kin, p, yaw, self.q)
            self.tcp = p
            self.robot.act(np.append(self.q, gripper))
            if stop_when_done and getattr(self.robot, "done", False):
                return True
        return False
