"""The common robot interface: observations, camera frames, actions, robots and policies.

A back-end (the PyBullet world in ``sim/``, the real arm in ``hardware/``, the kinematic
fake in ``robot/fake.py``) subclasses :class:`Robot`; a pipeline (classical, learned,
hybrid, scripted) implements :class:`Policy`. The harness treats them all alike.

Actions are 5-D: four joint targets (rad, rad, m, rad) and the gripper opening in metres.
End poses are 6-D ``{x, y, z, roll, pitch, yaw}`` of the tool point in the base frame.
"""

from __future__ import annotations

import abc
import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import TracebackType
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from robot.model import ACTION_DIM, DEFAULT_SPEC, JOINT_DIM, ScaraSpec
from robot.validate import finite_number, real_array

if TYPE_CHECKING:
    from typing_extensions import Self  # typing.Self needs Python 3.11; the package supports 3.10

log = logging.getLogger(__name__)


def _as_matrix(name: str, value: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    return real_array(name, value, shape)


@dataclass(frozen=True, eq=False)
class CameraFrame:
    """One camera image with the geometry needed to interpret it.

    ``rgb``: H×W×3 uint8. ``depth``: optional H×W float32 metres along the optical axis
    (NaN or 0 where unknown). ``K``: 3×3 intrinsics. ``pose``: 4×4 pose of the camera's
    optical frame (OpenCV convention: x right, y down, z forward) in the robot base frame.
    """

    rgb: np.ndarray
    K: np.ndarray
    pose: np.ndarray
    depth: np.ndarray | None = None
    timestamp: float = 0.0

    def __post_init__(self) -> None:
        rgb = np.asarray(self.rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"rgb must be an H×W×3 uint8 array, got {rgb.shape} {rgb.dtype}")
        object.__setattr__(self, "rgb", rgb)
        object.__setattr__(self, "K", _as_matrix("K", self.K, (3, 3)))
        object.__setattr__(self, "pose", _as_matrix("pose", self.pose, (4, 4)))
        if self.depth is not None:
            depth = np.asarray(self.depth, dtype=np.float32)
            if depth.shape != rgb.shape[:2]:
                raise ValueError(f"depth shape {depth.shape} must match rgb {rgb.shape[:2]}")
            object.__setattr__(self, "depth", depth)

    @property
    def height(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def width(self) -> int:
        return int(self.rgb.shape[1])


@dataclass(frozen=True, eq=False)
class Observation:
    """What a policy may see at one control step: proprioception and camera frames.

    ``images`` maps camera names to frames. A back-end may render them when first read (the
    simulator does, ``sim.frames``): read them before the robot's next ``act`` or ``reset``.
    """

    qpos: np.ndarray
    gripper: float
    time: float
    images: Mapping[str, CameraFrame] = field(default_factory=dict)
    qvel: np.ndarray = field(default_factory=lambda: np.zeros(JOINT_DIM))

    def __post_init__(self) -> None:
        qpos = np.asarray(self.qpos, dtype=np.float64)
        qvel = np.asarray(self.qvel, dtype=np.float64)
        if qpos.shape != (JOINT_DIM,) or qvel.shape != (JOINT_DIM,):
            raise ValueError(f"qpos and qvel must have shape ({JOINT_DIM},), got {qpos.shape}, {qvel.shape}")
        object.__setattr__(self, "qpos", qpos)
        object.__setattr__(self, "qvel", qvel)
        object.__setattr__(self, "gripper", float(self.gripper))
        object.__setattr__(self, "time", float(self.time))


def make_action(joints: np.ndarray, gripper: float) -> np.ndarray:
    """Build a 5-D action from 4 joint targets and a gripper opening (m)."""
    joints = np.asarray(joints, dtype=np.float64)
    if joints.shape != (JOINT_DIM,):
        raise ValueError(f"joint targets must have shape ({JOINT_DIM},), got {joints.shape}")
    return np.append(joints, float(gripper))


def validate_action(action: Any, spec: ScaraSpec = DEFAULT_SPEC) -> np.ndarray:
    """Check an action's shape and finiteness, then clamp it to the joint and gripper limits.

    Raises ``ValueError`` on a wrong shape, a NaN/inf entry or a non-real value (complex, text);
    returns the clamped copy, which is the action a back-end applies and reports back from
    :meth:`Robot.act`.
    """
    arr = real_array("action", action, (ACTION_DIM,))
    return np.clip(arr, spec.action_lower, spec.action_upper)


class Robot(abc.ABC):
    """A SCARA arm with gripper and wrist cameras, simulated or real.

    Sub-classes implement :meth:`_reset`, :meth:`observe`, :meth:`_apply` and
    :meth:`_close`. :meth:`act` validates and clamps the action, applies it for one
    control period and returns what was applied.
    """

    def __init__(self, spec: ScaraSpec = DEFAULT_SPEC, control_hz: float = 30.0,
                 camera_names: tuple[str, ...] = ()) -> None:
        finite_number("control_hz", control_hz, positive=True)
        for name in camera_names:
            spec.camera(name)  # raises on an unknown camera
        self.spec = spec
        self.control_hz = float(control_hz)
        self.camera_names = tuple(camera_names)
        self._closed = False

    @property
    def dt(self) -> float:
        return 1.0 / self.control_hz

    @property
    def closed(self) -> bool:
        return self._closed

    def reset(self, seed: int | None = None, **options: Any) -> Observation:
        """Start a new episode; the same seed (and options) gives the same episode."""
        self._check_open()
        return self._reset(seed=seed, **options)

    def act(self, action: Any) -> np.ndarray:
        """Apply a 5-D action for one control period; return the action after clamping."""
        self._check_open()
        applied = validate_action(action, self.spec)
        self._apply(applied)
        return applied

    def close(self) -> None:
        """Release the back-end (physics client, servo bus, cameras); safe to call twice."""
        if not self._closed:
            self._closed = True
            self._close()

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"{type(self).__name__} is closed")

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    @abc.abstractmethod
    def observe(self) -> Observation:
        """The current observation (never privileged simulator state)."""

    @abc.abstractmethod
    def _reset(self, seed: int | None, **options: Any) -> Observation: ...

    @abc.abstractmethod
    def _apply(self, action: np.ndarray) -> None: ...

    @abc.abstractmethod
    def _close(self) -> None: ...


@runtime_checkable
class Policy(Protocol):
    """Maps observations to 5-D actions; ``reset`` starts each episode."""

    def reset(self) -> None: ...

    def act(self, obs: Observation) -> np.ndarray: ...
