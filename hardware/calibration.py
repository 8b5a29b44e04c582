"""Calibration by hand: the operator's two steps that measure an arm's calibration file.

The file and its conversions (raw encoder counts <-> joint values in the URDF's conventions)
are :class:`hardware.calibration_file.Calibration`; :func:`calibrate` measures each motor's
``offset`` (the count at the URDF zero pose: arm stretched along +x, quill at the bottom of its
travel, gripper along link 2, fingers closed) and ``direction`` (positive values turn
counter-clockwise seen from above, lift the quill and open the gripper).

Command line (interactive; the arm's torque is off while you move it)::

    python -m hardware.calibration --config hardware/configs/my_arm.json --arm follower
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import logging
import sys
from collections.abc import Callable
from dataclasses import asdict

from hardware.bus import JointBus
from hardware.calibration_file import ARMS, Calibration, JointCalibration
from hardware.clock import MonotonicClock
from hardware.config import BusConfig, HardwareConfig
from hardware.errors import CalibrationError, HardwareError
from hardware.factory import make_bus
from robot.files import writable_file
from robot.model import DEFAULT_SPEC

log = logging.getLogger(__name__)
MIN_DIRECTION_COUNTS = 20  # a joint must move at least this far to tell its direction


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
