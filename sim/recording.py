"""Record a policy's run in the world as an :class:`robot.episodes.Episode`."""

from __future__ import annotations

from typing import Any

import numpy as np

from robot.episodes import Episode
from robot.interface import Observation
from robot.kinematics import ScaraKinematics
from robot.rollout import Hook


class EpisodeRecorder(Hook):
    """Collects (observation, applied action) pairs, one per control step (a rollout hook).

    The observation at step t is the one the action at step t was chosen from, as in ACT's
    data: ``qpos[t]`` and ``images[t]`` precede ``action[t]``. ``verdict_step``: the number of
    steps recorded when the judge of ``world`` (if given) reached its verdict.
    """

    def __init__(self, kin: ScaraKinematics, cameras: tuple[str, ...], depth_cameras: tuple[str, ...] = (),
                 world: Any = None) -> None:
        self.kin = kin
        self.world = world
        self.verdict_step: int | None = None
        self._frames: tuple[dict[str, np.ndarray], dict[str, np.ndarray]] | None = None
        self.cameras = cameras
        self.depth_cameras = depth_cameras
        self.qpos: list[np.ndarray] = []
        self.qvel: list[np.ndarray] = []
        self.gripper: list[float] = []
        self.actions: list[np.ndarray] = []
        self.images: dict[str, list[np.ndarray]] = {c: [] for c in cameras}
        self.depth: dict[str, list[np.ndarray]] = {c: [] for c in depth_cameras}

    def on_observe(self, episode: Any, obs: Observation) -> None:
        self._frames = self._read_frames(obs)  # before the step: a sim frame is only valid until then

    def on_step(self, episode: Any, obs: Observation, action: np.ndarray) -> None:
        self.add(obs, action, self._frames)
        if self.verdict_step is None and self.world is not None and self.world.done:
            self.verdict_step = len(self)

    def _read_frames(self, obs: Observation) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        depth = {}
        for c in self.depth_cameras:
            d = obs.images[c].depth
            if d is None:
                raise ValueError(f"camera {c} gives no depth to record")
            depth[c] = d
        return {c: obs.images[c].rgb for c in self.cameras}, depth

    def add(self, obs: Observation, applied_action: np.ndarray,
            frames: tuple[dict[str, np.ndarray], dict[str, np.ndarray]] | None = None) -> None:
        """Record one step; ``frames`` (rgb, depth by camera) as read from ``obs`` before the step."""
        rgb, depth = frames if frames is not None else self._read_frames(obs)
        self.qpos.append(obs.qpos.copy())
        self.qvel.append(obs.qvel.copy())
        self.gripper.append(obs.gripper)
        self.actions.append(np.asarray(applied_action, dtype=np.float64).copy())
        for c in self.cameras:
            self.images[c].append(rgb[c])
        for c in self.depth_cameras:
            self.depth[c].append(depth[c])

    def __len__(self) -> int:
        return len(self.actions)

    def episode(self, attrs: dict[str, Any], sidecar: dict[str, Any]) -> Episode:
        if not self.actions:
            raise ValueError("nothing recorded")
        qpos = np.stack(self.qpos)
        return Episode(
            qpos=qpos, qvel=np.stack(self.qvel), action=np.stack(self.actions),
            end_pose=np.stack([self.kin.fk(q, check_limits=False) for q in qpos]),
            gripper=np.asarray(self.gripper, dtype=np.float64),
            images={c: np.stack(v) for c, v in self.images.items()},
            depth={c: np.stack(v) for c, v in self.depth.items()},
            attrs=attrs, sidecar=sidecar)
