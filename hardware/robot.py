"""RealScara: the :class:`robot.interface.Robot` back-end for the physical arm.

One control step is ``observe()`` (sync-read joints and gripper, check them, capture the
wrist cameras, camera poses by forward kinematics of the joints just read) and ``act(a)``
(check the target against the workspace box, sync-write goal positions, wait for the next
tick of the control clock). The servos' own profile velocity limits every joint's speed
(set at connect from the URDF limits times ``safety.velocity_fraction``), so a far target is
approached at a safe speed; :meth:`act` returns what was really sent (the clamped target,
or the hold command if the target left the workspace).

Construction connects: it opens the bus, pings every servo, checks the calibration file
against the servo IDs and model numbers, sets modes and speed limits with torque off,
writes the present position as goal and only then enables torque, so the arm never jumps.
:meth:`close` (also on leaving a ``with`` block) turns torque off.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from hardware.bus import JointBus
from hardware.calibration_file import Calibration
from hardware.cameras import CameraRig
from hardware.clock import Clock, MonotonicClock
from hardware.config import BusConfig, SafetyConfig
from hardware.errors import FrameDropped, HardwareError, SafetyError
from hardware.safety import WorkspaceBox, check_state
from robot.interface import Observation, Robot, validate_action
from robot.kinematics import ScaraKinematics
from robot.model import DEFAULT_SPEC, ScaraSpec

log = logging.getLogger(__name__)
SETTLE_TOL = np.array([0.01, 0.01, 0.002, 0.01, 0.002])  # rad, rad, m, rad, m (gripper)


class RealScara(Robot):
    """The physical SCARA over a :class:`~hardware.bus.JointBus` with a :class:`CameraRig`."""

    def __init__(self, bus: JointBus, bus_cfg: BusConfig, calibration: Calibration,
                 cameras: CameraRig | None = None, spec: ScaraSpec = DEFAULT_SPEC, control_hz: float = 30.0,
                 safety: SafetyConfig | None = None, clock: Clock | None = None,
                 settle_timeout_s: float = 10.0) -> None:
        super().__init__(spec, control_hz, cameras.names if cameras else ())
        if bus.names != tuple(m.name for m in bus_cfg.motors):
            raise ValueError(f"bus motors {bus.names} differ from the config's {[m.name for m in bus_cfg.motors]}")
        calibration.check_bus(bus_cfg, "follower")
        calibration.check_range(spec, bus_cfg, bus.table)
        for cam in cameras.cameras if cameras else ():
            if spec.camera(cam.name).has_depth and not cam.has_depth:
                raise ValueError(f"camera {cam.name} has depth in the robot spec; configure its device with depth")
        self.bus, self.bus_cfg, self.calibration, self.cameras = bus, bus_cfg, calibration, cameras
        self.safety = safety = safety or SafetyConfig()
        self.clock = clock or MonotonicClock()
        self.settle_timeout_s = float(settle_timeout_s)
        self.kin = ScaraKinematics(spec)
        self.workspace = WorkspaceBox(safety.workspace_min, safety.workspace_max)
        self.profile_speed = np.append(spec.joint_velocity, spec.gripper_velocity) * safety.velocity_fraction
        quantum = bus.table.counts_per_s(1) / np.array([j.counts_per_unit for j in calibration.joints])
        self.speed_limit = (self.profile_speed * safety.velocity_tolerance + 2 * quantum)[:4]
        self.workspace_holds = 0
        self.overruns = 0
        self._q = spec.home()
        self._gripper = 0.0
        self._last_sent: np.ndarray | None = None
        self._t0 = self.clock.now()
        self._next_tick = self._t0 + self.dt
        self._connect()

    # ---- connection -------------------------------------------------------------------------
    def _connect(self) -> None:
        bus, cal = self.bus, self.calibration
        bus.open()
        try:
            cal.check_models(bus.ping(), f"calibration {self.bus_cfg.calibration}")
            bus.set_torque(False)
            speeds = cal.speed_to_counts(self.profile_speed)
            bus.configure({m.name: m.operating_mode for m in self.bus_cfg.motors},
                          dict(zip(bus.names, speeds.tolist())))
            counts, _ = bus.read_state()
            self._read(counts_vel=(counts, np.zeros(len(counts))))  # joints must be within limits
            bus.write_goal(counts)  # torque on must not move the arm
            bus.set_torque(True)
            if self.cameras is not None:
                self.cameras.open()
        except BaseException:
            if bus.is_open:
                bus.torque_off_all()
            bus.close()
            raise
        log.info("connected to the %s arm on %s", self.bus_cfg.kind, bus.port_name)

    # ---- state ------------------------------------------------------------------------------
    def _read(self, counts_vel: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray, float]:
        counts, vel = counts_vel if counts_vel is not None else self.bus.read_state()
        values = self.calibration.to_units(counts)
        speeds = self.calibration.velocity_to_units(vel)
        q, qd, g = values[:4], speeds[:4], float(values[4])
        check_state(q, qd, self.spec, self.safety.joint_margin, self.speed_limit)
        self._q, self._gripper = q, g
        return q, qd, g

    def observe(self) -> Observation:
        self._check_open()
        q, qd, g = self._read()
        images = {}
        if self.cameras is not None:
            poses = {n: self.kin.frame_transform(q, self.spec.camera(n).optical_frame, check_limits=False)
                     for n in self.cameras.names}
            images = self.cameras.capture(poses, self._t0)
        g = float(np.clip(g, 0.0, self.spec.gripper_max_opening))
        return Observation(qpos=q, qvel=qd, gripper=g, time=self.clock.now() - self._t0, images=images)

    # ---- commands ---------------------------------------------------------------------------
    def _send(self, target: np.ndarray) -> np.ndarray:
        """Write one 5-D target (already clamped); hold instead if the TCP would leave the box."""
        xyz = self.kin.fk(target[:4], check_limits=False)[:3]
        if not self.workspace.contains(xyz):
            self.workspace_holds += 1
            log.warning("target outside the workspace box (%s): holding", self.workspace.describe(xyz))
            target = np.append(self._q, np.clip(self._gripper, 0.0, self.spec.gripper_max_opening))
        self.bus.write_goal(self.calibration.to_counts(target))
        self._last_sent = np.asarray(target, dtype=np.float64).copy()
        return self._last_sent

    def wait_for_tick(self) -> None:
        """Wait for the next control tick; count an overrun if the step took too long."""
        now = self.clock.now()
        if now > self._next_tick + 0.5 * self.dt:
            self.overruns += 1
            self._next_tick = now
        else:
            self.clock.sleep_until(self._next_tick)
        self._next_tick += self.dt

    def _apply(self, action: np.ndarray) -> None:
        self._send(action)
        self.wait_for_tick()

    def act(self, action: Any) -> np.ndarray:
        """Apply one target for one control period; return what was sent after the safety checks."""
        super().act(action)
        assert self._last_sent is not None
        return self._last_sent.copy()

    def hold(self) -> np.ndarray:
        """Command the present position (joints and gripper); returns the hold command."""
        self._check_open()
        q, _, g = self._read()
        target = np.append(q, np.clip(g, 0.0, self.spec.gripper_max_opening))
        self.bus.write_goal(self.calibration.to_counts(target))
        self._last_sent = target
        return target.copy()

    def safe_stop(self, reason: str) -> None:
        """Hold if the bus still answers, then torque off every servo that does."""
        log.error("safe stop: %s", reason)
        if self.closed:
            return
        try:
            self.hold()
        except (HardwareError, ValueError) as exc:
            log.error("hold failed during safe stop: %s", exc)
        failed = self.bus.torque_off_all()
        if failed:
            log.error("torque could not be turned off on %s: cut the power", failed)

    def move_to(self, qpos: np.ndarray, gripper: float, speed_fraction: float | None = None) -> None:
        """Move along a straight joint-space line at a fraction of the velocity limits, then settle."""
        target = validate_action(np.append(qpos, gripper), self.spec)
        xyz = self.kin.fk(target[:4])[:3]
        if not self.workspace.contains(xyz):
            raise ValueError(f"move target outside the workspace box: {self.workspace.describe(xyz)}")
        frac = self.safety.reset_speed_fraction if speed_fraction is None else speed_fraction
        q0, _, g0 = self._read()
        start = np.append(q0, np.clip(g0, 0.0, self.spec.gripper_max_opening))
        speed = np.append(self.spec.joint_velocity, self.spec.gripper_velocity) * frac
        duration = float(np.max(np.abs(target - start) / speed))
        n = max(1, math.ceil(duration / self.dt))
        t = self.clock.now()
        for k in range(1, n + 1):
            self._send(start + (target - start) * k / n)
            self.clock.sleep_until(t + k * self.dt)
            self._read()
        deadline = self.clock.now() + self.settle_timeout_s
        while True:
            q, _, g = self._read()
            err = np.abs(np.append(q, g) - target)
            if np.all(err <= SETTLE_TOL):
                return
            if self.clock.now() > deadline:
                raise SafetyError(f"arm did not reach {np.round(target, 4).tolist()} within "
                                  f"{self.settle_timeout_s} s (error {np.round(err, 4).tolist()})")
            self.clock.sleep_until(self.clock.now() + self.dt)

    def _reset(self, seed: int | None = None, **options: Any) -> Observation:
        """Move to ``qpos`` (default: the spec's home) with the gripper at ``gripper`` (default
        open) and restart the episode clock. A real arm has no seed: it is only logged."""
        unknown = set(options) - {"qpos", "gripper"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; known: qpos, gripper")
        qpos = self.spec.home() if options.get("qpos") is None else np.asarray(options["qpos"], dtype=np.float64)
        gripper = float(options.get("gripper", self.spec.gripper_max_opening))
        log.info("reset (seed %s has no effect on hardware): moving to %s", seed, np.round(qpos, 3).tolist())
        self.move_to(qpos, gripper)
        self._t0 = self.clock.now()
        self._next_tick = self._t0 + self.dt
        while True:  # the rig raises CameraError once a camera has dropped too many frames in a row
            try:
                return self.observe()
            except FrameDropped as exc:
                log.warning("reset: %s; capturing again", exc)
                self.clock.sleep_until(self.clock.now() + self.dt)

    def _close(self) -> None:
        try:
            failed = self.bus.torque_off_all()
            if failed:
                log.error("torque could not be turned off on %s: cut the power", failed)
        finally:
            try:
                if self.cameras is not None:
                    self.cameras.close()
            finally:
                self.bus.close()
