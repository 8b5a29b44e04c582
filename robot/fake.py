"""A kinematic fake back-end: no physics, no scene, perfect joint tracking within velocity limits.

It exists for tests, for dry runs of policies and deployment loops without a simulator or an
arm, and as the smallest example of a :class:`~robot.interface.Robot` back-end. Its camera
images are flat grey frames with true intrinsics and poses from forward kinematics.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from robot.interface import CameraFrame, Observation, Robot
from robot.kinematics import ScaraKinematics
from robot.model import CAMERA_NAMES, DEFAULT_SPEC, ScaraSpec


class KinematicRobot(Robot):
    """Joints move towards their targets at no more than their velocity limits."""

    def __init__(self, spec: ScaraSpec = DEFAULT_SPEC, control_hz: float = 30.0,
                 camera_names: tuple[str, ...] = CAMERA_NAMES,
                 image_size: tuple[int, int] | None = None) -> None:
        super().__init__(spec, control_hz, camera_names)
        self.kin = ScaraKinematics(spec)
        self.image_size = image_size  # (width, height); None uses each camera's default
        self._q = spec.home()
        self._qvel = np.zeros(4)
        self._gripper = spec.gripper_max_opening
        self._time = 0.0

    def _reset(self, seed: int | None = None, **options: Any) -> Observation:
        q0 = options.get("qpos")
        rng = np.random.default_rng(seed)
        if q0 is None:
            span = self.spec.joint_upper - self.spec.joint_lower
            q0 = self.spec.home() + rng.uniform(-0.02, 0.02, 4) * span
        self._q = np.clip(np.asarray(q0, dtype=np.float64), self.spec.joint_lower, self.spec.joint_upper)
        self._qvel = np.zeros(4)
        self._gripper = self.spec.gripper_max_opening
        self._time = 0.0
        return self.observe()

    def _apply(self, action: np.ndarray) -> None:
        step = self.spec.joint_velocity * self.dt
        q_new = self._q + np.clip(action[:4] - self._q, -step, step)
        self._qvel = (q_new - self._q) / self.dt
        self._q = q_new
        g_step = self.spec.gripper_velocity * self.dt
        self._gripper += float(np.clip(action[4] - self._gripper, -g_step, g_step))
        self._time += self.dt

    def _frame(self, name: str) -> CameraFrame:
        cam = self.spec.camera(name)
        w, h = self.image_size or (cam.width, cam.height)
        rgb = np.full((h, w, 3), 128, dtype=np.uint8)
        depth = np.full((h, w), cam.far, dtype=np.float32) if cam.has_depth else None
        pose = self.kin.frame_transform(self._q, cam.optical_frame)
        return CameraFrame(rgb=rgb, K=cam.intrinsics(w, h), pose=pose, depth=depth, timestamp=self._time)

    def observe(self) -> Observation:
        self._check_open()
        return Observation(qpos=self._q.copy(), qvel=self._qvel.copy(), gripper=self._gripper,
                           time=self._time, images={n: self._frame(n) for n in self.camera_names})

    def _close(self) -> None:
        pass
