"""The hardware configuration: serial ports, servo IDs, cameras, calibration files, safety limits.

One frozen dataclass tree, loaded from and saved to JSON (relative paths in the file are taken
relative to the file's folder). The resolved config is written beside every recording and
deployment log. ``hardware/configs/`` holds a template for a real arm and a dry-run config.
"""

from __future__ import annotations

import json
import math
from dataclasses import MISSING, asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from robot.episodes import MAX_CONTROL_HZ
from robot.files import loads_json
from robot.model import CAMERA_NAMES, JOINT_NAMES
from robot.validate import check_fields

GRIPPER = "gripper"
MOTOR_NAMES: tuple[str, ...] = (*JOINT_NAMES, GRIPPER)
BUS_KINDS = ("dynamixel", "dynamixel-sim", "sim")
CAMERA_KINDS = ("opencv", "realsense", "synthetic")
OPERATING_MODES = {3: "position", 4: "extended position", 5: "current-based position"}


@dataclass(frozen=True)
class MotorConfig:
    """One servo: the joint it drives, its bus ID, its mode and the mechanics behind it.

    ``gear_ratio``: servo turns per joint turn (revolute joints). ``lead_mm_per_rev``: joint
    travel per servo turn for the prismatic J3 (lead screw). ``gripper_mm_per_rev``: change
    of the gripper opening per servo turn. These give the counts per unit at calibration.
    """

    name: str
    id: int
    operating_mode: int = 3
    gear_ratio: float = 1.0
    lead_mm_per_rev: float = 0.0
    gripper_mm_per_rev: float = 0.0
    model_number: int | None = None  # expected model (e.g. 1020 = XM430-W350); None: take the file's

    def __post_init__(self) -> None:
        check_fields(self)
        if self.name not in MOTOR_NAMES:
            raise ValueError(f"motor name {self.name!r} must be one of {MOTOR_NAMES}")
        if not 0 <= self.id <= 252:
            raise ValueError(f"motor {self.name}: servo id {self.id} must lie in 0..252")
        if self.operating_mode not in OPERATING_MODES:
            raise ValueError(f"motor {self.name}: operating_mode {self.operating_mode} must be one of "
                             f"{sorted(OPERATING_MODES)} ({OPERATING_MODES})")
        if self.gear_ratio <= 0:
            raise ValueError(f"motor {self.name}: gear_ratio must be positive")
        if self.name == "j3" and self.lead_mm_per_rev <= 0:
            raise ValueError("motor j3 (prismatic) needs lead_mm_per_rev > 0 (lead screw travel per servo turn)")
        if self.name == GRIPPER and self.gripper_mm_per_rev <= 0:
            raise ValueError("motor gripper needs gripper_mm_per_rev > 0 (opening change per servo turn)")

    def counts_per_unit(self, resolution: int) -> float:
        """Encoder counts per rad (revolute), per metre (J3) or per metre of opening (gripper)."""
        if self.name == "j3":
            return resolution / (self.lead_mm_per_rev * 1e-3)
        if self.name == GRIPPER:
            return resolution / (self.gripper_mm_per_rev * 1e-3)
        return resolution * self.gear_ratio / (2.0 * math.pi)


@dataclass(frozen=True)
class BusConfig:
    """A servo bus: ``dynamixel`` (a real port through dynamixel-sdk), ``dynamixel-sim`` (the
    real SDK talking to a simulated Protocol-2.0 device) or ``sim`` (in-memory servos)."""

    kind: str
    port: str
    calibration: str
    motors: tuple[MotorConfig, ...]
    baudrate: int = 1_000_000
    sim_motion: str = "none"  # sim leaders only: "none" or "sine" (a stand-in for the operator's hand)

    def __post_init__(self) -> None:
        check_fields(self)
        if self.kind not in BUS_KINDS:
            raise ValueError(f"bus kind {self.kind!r} must be one of {BUS_KINDS}")
        names = tuple(m.name for m in self.motors)
        if names != MOTOR_NAMES:
            raise ValueError(f"bus motors must be {MOTOR_NAMES} in this order, got {names}")
        ids = [m.id for m in self.motors]
        if len(set(ids)) != len(ids):
            raise ValueError(f"servo ids must be unique on a bus, got {ids}")
        if self.baudrate <= 0:
            raise ValueError("baudrate must be positive")
        if self.sim_motion not in ("none", "sine"):
            raise ValueError(f"sim_motion must be 'none' or 'sine', got {self.sim_motion!r}")
        if not self.calibration:
            raise ValueError("bus needs a calibration file path")

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(m.id for m in self.motors)


@dataclass(frozen=True)
class CameraConfig:
    """A wrist camera: ``opencv`` (device index or video path), ``realsense`` (serial number or
    "" for the first device) or ``synthetic`` (a test pattern for dry runs)."""

    name: str
    kind: str
    device: str = ""
    width: int = 128
    height: int = 96
    fps: int = 30
    intrinsics: str = ""  # JSON file with K (and its image size); "" uses the device's or the spec's
    depth: bool = False

    def __post_init__(self) -> None:
        check_fields(self)
        if self.name not in CAMERA_NAMES:
            raise ValueError(f"camera name {self.name!r} must be one of {CAMERA_NAMES}")
        if self.kind not in CAMERA_KINDS:
            raise ValueError(f"camera {self.name}: kind {self.kind!r} must be one of {CAMERA_KINDS}")
        if self.width <= 0 or self.height <= 0 or self.fps <= 0:
            raise ValueError(f"camera {self.name}: width, height and fps must be positive")
        if self.depth and self.kind == "opencv":
            raise ValueError(f"camera {self.name}: an opencv camera has no depth stream")


@dataclass(frozen=True)
class SafetyConfig:
    """Limits enforced on the real arm (see ``hardware.safety``)."""

    workspace_min: tuple[float, float, float] = (-0.70, -0.70, 0.0)  # TCP box in the base frame, m
    workspace_max: tuple[float, float, float] = (0.70, 0.70, 0.50)
    velocity_fraction: float = 0.5  # servo profile velocity as a fraction of the URDF limits
    velocity_tolerance: float = 1.5  # measured speed above this x the profile velocity: stop
    joint_margin: float = 0.05  # measured joints this far (rad / m) past a limit: stop
    action_tolerance: float = 0.05  # policy targets this far past a limit are refused, not clamped
    watchdog_s: float = 0.1  # no fresh command within this time: hold position
    stall_s: float = 2.0  # a policy call this long: stop
    max_consecutive_faults: int = 5  # refused actions / watchdog trips / dropped frames in a row: stop
    reset_speed_fraction: float = 0.25  # moves to home at this fraction of the velocity limits

    def __post_init__(self) -> None:
        check_fields(self)
        lo, hi = self.workspace_min, self.workspace_max
        if len(lo) != 3 or len(hi) != 3 or not all(a < b for a, b in zip(lo, hi)):
            raise ValueError(f"workspace box needs min < max on x, y, z; got {lo}, {hi}")
        for name in ("velocity_fraction", "reset_speed_fraction"):
            if not 0 < getattr(self, name) <= 1:
                raise ValueError(f"{name} must lie in (0, 1]")
        if self.velocity_tolerance < 1:
            raise ValueError("velocity_tolerance must be at least 1")
        for name in ("joint_margin", "action_tolerance"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must not be negative")
        if self.watchdog_s <= 0 or self.stall_s <= self.watchdog_s:
            raise ValueError("need 0 < watchdog_s < stall_s")
        if self.max_consecutive_faults < 1:
            raise ValueError("max_consecutive_faults must be at least 1")


@dataclass(frozen=True)
class HardwareConfig:
    """Everything needed to bring up the arm: follower bus, optional leader bus, cameras, safety."""

    follower: BusConfig
    leader: BusConfig | None = None
    cameras: tuple[CameraConfig, ...] = ()
    control_hz: float = 30.0
    max_camera_skew_s: float = 0.02
    max_consecutive_frame_drops: int = 3
    safety: SafetyConfig = field(default_factory=SafetyConfig)

    def __post_init__(self) -> None:
        check_fields(self)
        if not 0 < self.control_hz <= MAX_CONTROL_HZ:
            raise ValueError(f"control_hz must lie in (0, {MAX_CONTROL_HZ:g}] Hz, got {self.control_hz!r}")
        names = [c.name for c in self.cameras]
        if len(set(names)) != len(names):
            raise ValueError(f"camera names must be unique, got {names}")
        if self.max_camera_skew_s <= 0 or self.max_consecutive_frame_drops < 1:
            raise ValueError("max_camera_skew_s must be positive and max_consecutive_frame_drops >= 1")
        if self.leader is not None and self.leader.kind != "sim" and self.follower.kind != "sim" \
                and self.leader.port == self.follower.port:
            raise ValueError("leader and follower must be on different ports")

    # ---- JSON ------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def save(self, path: Path | str) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=2))
        return path

    @classmethod
    def from_dict(cls, data: dict[str, Any], base_dir: Path | str | None = None) -> HardwareConfig:
        """Build a config from plain data; relative file paths are resolved against ``base_dir``.

        Every mistake is a one-line ``ValueError`` naming the field (``follower.motors[2]:
        MotorConfig.id must be an integer, got 1.5``), raised before anything is connected.
        """
        base = Path(base_dir) if base_dir is not None else None

        def path(p: Any) -> Any:
            return str(base / p) if isinstance(p, str) and p and base is not None and not Path(p).is_absolute() else p

        def bus(d: Any, role: str) -> BusConfig | None:
            if d is None:
                return None
            d = _object(d, role)
            _check_keys(d, BusConfig, role)
            motors_data = d.get("motors")
            if not isinstance(motors_data, list):
                raise ValueError(  # noqa: TRY004 - bad file content: a ValueError naming the field
                    f"{role}.motors: missing, or not a list of motor objects")
            motors = tuple(_build(MotorConfig, m, f"{role}.motors[{i}]") for i, m in enumerate(motors_data))
            return _build(BusConfig, {**d, "motors": motors, "calibration": path(d.get("calibration", ""))}, role)

        data = _object(data, "config")
        _check_keys(data, cls, "config")
        if "follower" not in data:
            raise ValueError("config: missing 'follower' bus")
        cams_data = data.get("cameras", [])
        if not isinstance(cams_data, list):
            raise ValueError(  # noqa: TRY004 - bad file content: a ValueError naming the field
                "config.cameras must be a list of camera objects")
        cams = []
        for i, c in enumerate(cams_data):
            c = dict(_object(c, f"cameras[{i}]"))
            if c.get("intrinsics"):
                c["intrinsics"] = path(c["intrinsics"])
            if c.get("kind") == "opencv" and c.get("device") and not str(c["device"]).isdigit():
                c["device"] = path(str(c["device"]))
            cams.append(_build(CameraConfig, c, f"cameras[{i}]"))
        safety = dict(_object(data.get("safety", {}), "safety"))
        safety = {k: tuple(v) if isinstance(v, list) else v for k, v in safety.items()}
        rest = {k: v for k, v in data.items() if k not in ("follower", "leader", "cameras", "safety")}
        return _build(cls, {**rest, "follower": bus(data["follower"], "follower"),
                            "leader": bus(data.get("leader"), "leader"), "cameras": tuple(cams),
                            "safety": _build(SafetyConfig, safety, "safety")}, "config")

    @classmethod
    def load(cls, path: Path | str) -> HardwareConfig:
        """Read and validate a config file; ``ValueError`` naming the file and the field."""
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"no hardware config file {path}")
        try:
            data = loads_json(path.read_text(), path)  # a key given twice is refused, not resolved to the last
        except OSError as exc:
            raise ValueError(f"cannot read the hardware config {path}: {exc.strerror or exc}") from None
        try:
            return cls.from_dict(data, base_dir=path.parent)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None

    def with_safety(self, **changes: Any) -> HardwareConfig:
        return replace(self, safety=replace(self.safety, **changes))


def _check_keys(d: dict[str, Any], cls: type, where: str) -> None:
    known = {f.name for f in fields(cls)}
    unknown = set(d) - known
    if unknown:
        raise ValueError(f"{where}: unknown keys {sorted(unknown)}; known: {sorted(known)}")


def _object(d: Any, where: str) -> dict[str, Any]:
    if not isinstance(d, dict):
        raise ValueError(  # noqa: TRY004 - bad file content: a ValueError naming the field
            f"{where} must be a JSON object, got {type(d).__name__}: {d!r}")
    return d


def _build(cls: type, d: Any, where: str) -> Any:
    """``cls(**d)`` with unknown and missing keys and every field error named by ``where``."""
    d = _object(d, where)
    _check_keys(d, cls, where)
    missing = [f.name for f in fields(cls)
               if f.default is MISSING and f.default_factory is MISSING and f.name not in d]
    if missing:
        raise ValueError(f"{where}: missing {', '.join(repr(m) for m in missing)}")
    try:
        return cls(**d)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None
