"""The calibration file: raw encoder counts <-> joint values in the URDF's conventions.

For each motor ``value = direction * (counts - offset) / counts_per_unit``, with values in rad
(J1, J2, J4), metres (J3, through the lead screw) and metres of gripper opening. ``offset`` is
the count at the URDF zero pose (arm stretched along +x, quill at the bottom of its travel,
gripper along link 2, fingers closed); ``direction`` makes positive values turn
counter-clockwise seen from above, lift the quill and open the gripper.

The file (JSON) also records each servo's ID and model number; :meth:`Calibration.check_bus`
and :meth:`Calibration.check_models` refuse a file that belongs to another arm. The file is
measured by the procedure of :mod:`hardware.calibration` (``python -m hardware.calibration``).
"""

from __future__ import annotations

import datetime as _dt
import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from hardware.bus import ControlTable
from hardware.config import MOTOR_NAMES, BusConfig
from hardware.errors import CalibrationError
from robot.model import DEFAULT_SPEC, ScaraSpec

ARMS = ("follower", "leader")


@dataclass(frozen=True)
class JointCalibration:
    name: str
    id: int
    offset: float
    direction: int
    counts_per_unit: float
    model_number: int

    def __post_init__(self) -> None:
        if self.direction not in (-1, 1):
            raise CalibrationError(f"{self.name}: direction must be +1 or -1, got {self.direction}")
        if not np.isfinite(self.counts_per_unit) or self.counts_per_unit <= 0:
            raise CalibrationError(f"{self.name}: counts_per_unit must be positive, got {self.counts_per_unit}")
        if not np.isfinite(self.offset):
            raise CalibrationError(f"{self.name}: offset must be finite")


@dataclass(frozen=True)
class Calibration:
    """Per-motor offsets, directions and scales of one arm, in the order of ``MOTOR_NAMES``."""

    arm: str
    joints: tuple[JointCalibration, ...]
    created: str = ""
    note: str = ""

    def __post_init__(self) -> None:
        if self.arm not in ARMS:
            raise CalibrationError(f"calibration arm must be one of {ARMS}, got {self.arm!r}")
        names = tuple(j.name for j in self.joints)
        if names != MOTOR_NAMES:
            raise CalibrationError(f"calibration must list motors {MOTOR_NAMES} in order, got {names}")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    def _arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return (np.array([j.offset for j in self.joints]), np.array([j.direction for j in self.joints], float),
                np.array([j.counts_per_unit for j in self.joints]))

    def to_units(self, counts: Sequence[float]) -> np.ndarray:
        off, sign, cpu = self._arrays()
        return sign * (np.asarray(counts, dtype=np.float64) - off) / cpu

    def velocity_to_units(self, counts_per_s: Sequence[float]) -> np.ndarray:
        _, sign, cpu = self._arrays()
        return sign * np.asarray(counts_per_s, dtype=np.float64) / cpu

    def to_counts(self, values: Sequence[float]) -> np.ndarray:
        off, sign, cpu = self._arrays()
        v = np.asarray(values, dtype=np.float64)
        if v.shape != off.shape or not np.all(np.isfinite(v)):
            raise ValueError(f"need {off.size} finite joint values, got {v.tolist()}")
        return np.round(off + sign * v * cpu).astype(np.int64)

    def speed_to_counts(self, units_per_s: Sequence[float]) -> np.ndarray:
        return np.abs(np.asarray(units_per_s, dtype=np.float64)) * self._arrays()[2]

    # ---- checks against the arm ---------------------------------------------------------
    def check_bus(self, bus: BusConfig, arm: str) -> None:
        """The file must be this arm's: same role, same servo IDs."""
        if self.arm != arm:
            raise CalibrationError(f"calibration {bus.calibration} is for the {self.arm} arm, not the {arm}")
        wrong = [f"{j.name}: file id {j.id}, config id {m.id}" for j, m in zip(self.joints, bus.motors)
                 if j.id != m.id]
        if wrong:
            raise CalibrationError(f"calibration {bus.calibration} does not match the {arm} bus: " + "; ".join(wrong))
        expected = [f"{m.name}: config expects model {m.model_number}, file has {j.model_number}"
                    for j, m in zip(self.joints, bus.motors)
                    if m.model_number is not None and m.model_number != j.model_number]
        if expected:
            raise CalibrationError(f"calibration {bus.calibration}: " + "; ".join(expected))

    def check_models(self, models: dict[str, int], source: str = "calibration") -> None:
        """Model numbers read from the servos (ping) must be the calibrated ones."""
        wrong = [f"{j.name} (id {j.id}) answers as model {models.get(j.name)}, calibrated as {j.model_number}"
                 for j in self.joints if models.get(j.name) != j.model_number]
        if wrong:
            raise CalibrationError(f"{source} does not match the servos on the bus: " + "; ".join(wrong))

    def check_range(self, spec: ScaraSpec, bus: BusConfig, table: ControlTable) -> None:
        """Every joint limit must map to a goal the servo accepts in its operating mode."""
        lower = np.append(spec.joint_lower, 0.0)
        upper = np.append(spec.joint_upper, spec.gripper_max_opening)
        lo_c, hi_c = self.to_counts(lower), self.to_counts(upper)
        bad = []
        for j, m, a, b in zip(self.joints, bus.motors, lo_c, hi_c):
            rlo, rhi = table.goal_range(m.operating_mode)
            if not (rlo <= min(a, b) and max(a, b) <= rhi):
                bad.append(f"{j.name}: limits map to counts [{min(a, b)}, {max(a, b)}], outside the mode-"
                           f"{m.operating_mode} range [{rlo}, {rhi}] (re-mount the horn or use extended "
                           f"position mode 4)")
        if bad:
            raise CalibrationError(f"calibration {bus.calibration}: " + "; ".join(bad))

    # ---- files ------------------------------------------------------------------------------
    def save(self, path: Path | str) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(json.dumps(asdict(self), indent=2))
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: Path | str) -> Calibration:
        path = Path(path)
        if not path.is_file():
            raise CalibrationError(f"no calibration file {path}; run python -m hardware.calibration first")
        try:
            data = json.loads(path.read_text())
            joints = tuple(JointCalibration(**j) for j in data["joints"])
            return cls(arm=data["arm"], joints=joints, created=data.get("created", ""), note=data.get("note", ""))
        except CalibrationError as exc:
            raise CalibrationError(f"{path}: {exc}") from None
        except (json.JSONDecodeError, KeyError, TypeError) as exc:
            raise CalibrationError(f"{path}: malformed calibration file ({type(exc).__name__}: {exc})") from None


def nominal_calibration(bus: BusConfig, arm: str, table: ControlTable, model_number: int,
                        spec: ScaraSpec = DEFAULT_SPEC, zero_counts: Sequence[float] | None = None) -> Calibration:
    """A calibration with directions +1, the configured mechanics and given zero counts
    (default: each joint's range centred in its servo's goal range); for simulated arms."""
    if zero_counts is None:
        mid = np.append(0.5 * (spec.joint_lower + spec.joint_upper), 0.5 * spec.gripper_max_opening)
        zero_counts = []
        for m, v in zip(bus.motors, mid):
            lo, hi = table.goal_range(m.operating_mode)
            zero_counts.append(float(round(0.5 * (lo + hi) - v * m.counts_per_unit(table.resolution))))
    zero = list(zero_counts)
    joints = tuple(JointCalibration(m.name, m.id, float(z), 1, m.counts_per_unit(table.resolution), model_number)
                   for m, z in zip(bus.motors, zero))
    return Calibration(arm=arm, joints=joints, created=_dt.datetime.now().isoformat(timespec="seconds"),
                       note="nominal (not measured)")
