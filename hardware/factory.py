"""Build buses, cameras, the robot and the leader arm from a :class:`HardwareConfig`.

Simulated buses (``sim``, ``dynamixel-sim``) start at the spec's home pose in the counts of
their calibration file; a simulated leader with ``sim_motion = "sine"`` moves by itself,
standing in for the operator's hand in dry runs.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from hardware.bus import X_SERIES, DynamixelBus, JointBus
from hardware.calibration_file import Calibration
from hardware.cameras import CameraRig, make_camera
from hardware.clock import Clock
from hardware.config import BusConfig, HardwareConfig
from hardware.servo_sim import DEFAULT_MODEL_NUMBER, ServoModel, SimulatedBus
from robot.model import ScaraSpec


def sine_motion(spec: ScaraSpec, calibration: Calibration) -> dict[str, Callable[[float], float]]:
    """Slow sine waves around home (counts as functions of time), one period per joint."""
    centre = np.append(spec.home(), 0.5 * spec.gripper_max_opening)
    amp = np.array([0.25, 0.25, 0.03, 0.3, 0.4 * spec.gripper_max_opening])
    period = np.array([6.0, 5.0, 4.0, 7.0, 3.0])
    out = {}
    for i, j in enumerate(calibration.joints):
        def f(t: float, i: int = i, j=j) -> float:
            v = centre[i] + amp[i] * math.sin(2 * math.pi * t / period[i])
            return j.offset + j.direction * v * j.counts_per_unit
        out[j.name] = f
    return out


def _sim_servos(bus_cfg: BusConfig, clock: Clock, spec: ScaraSpec,
                calibration: Calibration | None) -> list[ServoModel]:
    if calibration is not None:
        home = calibration.to_counts(np.append(spec.home(), spec.gripper_max_opening))
        models = [j.model_number for j in calibration.joints]
    else:
        home = [X_SERIES.resolution // 2] * len(bus_cfg.motors)
        models = [DEFAULT_MODEL_NUMBER] * len(bus_cfg.motors)
    motions = sine_motion(spec, calibration) if (bus_cfg.sim_motion == "sine" and calibration) else {}
    servos = []
    for m, p, model in zip(bus_cfg.motors, home, models):
        s = ServoModel(clock, float(p), model, X_SERIES, motions.get(m.name))
        s.operating_mode = m.operating_mode
        servos.append(s)
    return servos


def make_bus(bus_cfg: BusConfig, clock: Clock, spec: ScaraSpec, calibration: Calibration | None) -> JointBus:
    """The bus a config describes (not yet opened)."""
    if bus_cfg.kind == "dynamixel":
        return DynamixelBus(bus_cfg.motors, bus_cfg.port, bus_cfg.baudrate)
    servos = _sim_servos(bus_cfg, clock, spec, calibration)
    if bus_cfg.kind == "dynamixel-sim":
        from hardware.dxl_sim import DynamixelChainSim, virtual_port

        chain = DynamixelChainSim({m.id: s for m, s in zip(bus_cfg.motors, servos)})
        return DynamixelBus(bus_cfg.motors, bus_cfg.port or "sim://dynamixel", bus_cfg.baudrate,
                            port_factory=lambda name: virtual_port(chain, name))
    return SimulatedBus(bus_cfg.motors, clock, port=bus_cfg.port or "sim", servos=servos)


def make_rig(cfg: HardwareConfig, spec: ScaraSpec, clock: Clock) -> CameraRig | None:
    if not cfg.cameras:
        return None
    return CameraRig([make_camera(c, spec, clock) for c in cfg.cameras], cfg.max_camera_skew_s,
                     cfg.max_consecutive_frame_drops)


def is_simulated(cfg: HardwareConfig) -> bool:
    """True if no real device is involved (then a virtual clock may drive the run)."""
    buses = [cfg.follower] + ([cfg.leader] if cfg.leader else [])
    return all(b.kind != "dynamixel" for b in buses) and all(c.kind == "synthetic" for c in cfg.cameras)


def make_robot(cfg: HardwareConfig, spec: ScaraSpec, clock: Clock | None = None):  # -> RealScara
    """Connect to the follower arm and its cameras (one clock for both; default: wall clock)."""
    from hardware.clock import MonotonicClock
    from hardware.robot import RealScara

    clock = clock or MonotonicClock()
    cal = Calibration.load(cfg.follower.calibration)
    bus = make_bus(cfg.follower, clock, spec, cal)
    return RealScara(bus, cfg.follower, cal, make_rig(cfg, spec, clock), spec, cfg.control_hz, cfg.safety, clock)
