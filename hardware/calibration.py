"""Calibration: raw encoder counts <-> joint values in the URDF's conventions.

For each motor ``value = direction * (counts - offset) / counts_per_unit``, with values in rad
(J1, J2, J4), metres (J3, through the lead screw) and metres of gripper opening. ``offset`` is
the count at the URDF zero pose (arm stretched along +x, quill at the bottom of its travel,
gripper along link 2, fingers closed); ``direction`` makes positive values turn
counter-clockwise seen from above, lift the quill and open the gripper.

The file (JSON) also records each servo's ID and model number; :meth:`Calibration.check_bus`
and :meth:`Calibration.check_models` refuse a file that belongs to another arm.

Command line (interactive; the arm's torque is off while you move it)::

    python -m hardware.calibration --config hardware/configs/my_arm.json --arm follower
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import logging
import sys
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from hardware.bus import ControlTable, JointBus
from hardware.config import MOTOR_NAMES, BusConfig
from hardware.errors import CalibrationError, HardwareError
from robot.files import writable_file
from robot.model import DEFAULT_SPEC, ScaraSpec

log = logging.getLogger(__name__)
ARMS = ("follower", "leader")
MIN_DIRECTION_COUNTS = 20  # a joint must move at least this far to tell its direction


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


def calibrate(bus: JointBus, bus_cfg: BusConfig, arm: str, wait: Callable[[str], None]) -> Calibration:
    """Measure offsets and directions by hand: torque off, zero pose, then a positive nudge.

    ``wait(message)`` tells the operator what to do and returns when it is done (``input``
    on the command line). Counts per unit come from the configured mechanics.
    """
    if arm not in ARMS:
        raise ValueError(f"arm must be one of {ARMS}")
    models = bus.ping()
    bus.set_torque(False)
    wait("Move the arm to the zero pose: link 1 and link 2 in a straight line along +x, the quill at the "
         "bottom of its travel, the gripper pointing along link 2, the fingers closed. Then press Enter.")
    zero, _ = bus.read_state()
    wait("Now move EVERY joint a little in its positive direction: J1, J2 and J4 counter-clockwise seen "
         "from above, J3 up, the gripper open (each by at least a few degrees). Then press Enter.")
    moved, _ = bus.read_state()
    delta = moved - zero
    still = [n for n, d in zip(bus.names, delta) if abs(d) < MIN_DIRECTION_COUNTS]
    if still:
        raise CalibrationError(f"joints did not move (less than {MIN_DIRECTION_COUNTS} counts): {still}")
    joints = tuple(JointCalibration(m.name, m.id, float(z), 1 if d > 0 else -1,
                                    m.counts_per_unit(bus.table.resolution), models[m.name])
                   for m, z, d in zip(bus_cfg.motors, zero, delta))
    cal = Calibration(arm=arm, joints=joints, created=_dt.datetime.now().isoformat(timespec="seconds"),
                      note="measured by hardware.calibration")
    log.info("calibrated %s arm: offsets %s, directions %s", arm, [j.offset for j in joints],
             [j.direction for j in joints])
    return cal


def _terminal_wait(message: str) -> None:
    """Tell the operator ``message`` and wait for Enter; no terminal input is a :class:`CalibrationError`."""
    try:
        input(message + "\n")
    except EOFError:
        raise CalibrationError("calibration needs an operator at a terminal: no input (stdin is closed or "
                               "not a terminal)") from None


def _main(argv: list[str] | None = None) -> int:
    from hardware.clock import MonotonicClock
    from hardware.config import HardwareConfig
    from hardware.factory import make_bus

    p = argparse.ArgumentParser(prog="python -m hardware.calibration", description=__doc__.split("\n")[0])
    p.add_argument("--config", required=True, help="hardware config JSON")
    p.add_argument("--arm", choices=ARMS, default="follower")
    p.add_argument("--out", default="", help="where to write (default: the config's calibration path)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        cfg = HardwareConfig.load(args.config)
        bus_cfg = cfg.follower if args.arm == "follower" else cfg.leader
        if bus_cfg is None:
            raise ValueError("the config has no leader bus")
        # Test-written before the operator's two manual steps, so the offsets are never lost at the end.
        target = writable_file(args.out or bus_cfg.calibration, "calibration file")
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    bus = make_bus(bus_cfg, MonotonicClock(), DEFAULT_SPEC, calibration=None)
    try:
        bus.open()
        cal = calibrate(bus, bus_cfg, args.arm, wait=_terminal_wait)
        cal.check_range(DEFAULT_SPEC, bus_cfg, bus.table)
    except (HardwareError, CalibrationError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted; nothing was saved (the torque is off)", file=sys.stderr)
        return 130
    finally:
        if bus.is_open:
            bus.torque_off_all()
        bus.close()
    try:
        out = cal.save(target)
    except OSError as exc:  # checked writable at the start; never lose a measured calibration now
        print(json.dumps(asdict(cal), indent=2))
        print(f"error: cannot write {target} ({exc.strerror or exc}); the calibration is printed above",
              file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
