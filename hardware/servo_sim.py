"""Simulated position-controlled servos and an in-memory joint bus for dry runs and tests.

:class:`ServoModel` behaves like a Dynamixel X-series servo in a position mode: with torque on
it moves towards its goal at no more than its profile velocity; with torque off it stays
where it is or where a hand (``motion``) puts it; a goal outside its range is refused; it can
be told to stop answering. Time comes from a :mod:`hardware.clock` clock.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from hardware.bus import X_SERIES, ControlTable, JointBus
from hardware.clock import Clock
from hardware.config import MotorConfig
from hardware.errors import BusError

DEFAULT_MODEL_NUMBER = 1020  # XM430-W350
NO_LOAD_SPEED_UNITS = 200  # about 46 rev/min: the speed with profile velocity 0 ("no limit")


class ServoModel:
    """One servo's motion and registers; positions in counts, velocities in counts/s."""

    def __init__(self, clock: Clock, position: float = 2048.0, model_number: int = DEFAULT_MODEL_NUMBER,
                 table: ControlTable = X_SERIES, motion: Callable[[float], float] | None = None) -> None:
        self.clock = clock
        self.table = table
        self.model_number = int(model_number)
        self.position = float(position)
        self.goal = round(self.position)
        self.velocity = 0.0
        self.torque = False
        self.operating_mode = 3
        self.profile_velocity = 0  # register units; 0 = as fast as it can
        self.profile_acceleration = 0
        self.responding = True
        self.motion = motion  # position (counts) as a function of time while torque is off
        self._t = clock.now()

    def update(self) -> None:
        now = self.clock.now()
        dt = now - self._t
        if dt <= 0:
            return
        self._t = now
        if self.torque:
            units = self.profile_velocity or NO_LOAD_SPEED_UNITS
            vmax = self.table.counts_per_s(units)
            step = float(np.clip(self.goal - self.position, -vmax * dt, vmax * dt))
            self.position += step
            self.velocity = step / dt
        elif self.motion is not None:
            new = float(self.motion(now))
            self.velocity = (new - self.position) / dt
            self.position = new
        else:
            self.velocity = 0.0

    def present_position(self) -> int:
        self.update()
        return round(self.position)

    def present_velocity(self) -> float:
        self.update()
        return self.velocity

    def set_goal(self, counts: int) -> bool:
        """Accept a goal within the mode's range (True) or refuse it (False, a data-limit error)."""
        self.update()
        lo, hi = self.table.goal_range(self.operating_mode)
        if not lo <= counts <= hi:
            return False
        self.goal = int(counts)
        return True

    def set_torque(self, enabled: bool) -> None:
        self.update()  # like the real servo, torque on drives to the goal register as it stands
        self.torque = bool(enabled)

    def move_by_hand(self, counts: float) -> None:
        """Put the servo somewhere by hand (torque must be off), as during calibration."""
        self.update()
        if self.torque:
            raise RuntimeError("cannot move a servo by hand while its torque is on")
        self.position = float(counts)


class SimulatedBus(JointBus):
    """In-memory servos behind the :class:`JointBus` contract; no SDK, no packets."""

    def __init__(self, motors: Sequence[MotorConfig], clock: Clock,
                 initial_counts: Sequence[float] | None = None, model_number: int = DEFAULT_MODEL_NUMBER,
                 motions: dict[str, Callable[[float], float]] | None = None, port: str = "sim",
                 servos: Sequence[ServoModel] | None = None) -> None:
        super().__init__(motors, port)
        if servos is not None:
            if len(servos) != len(self.motors):
                raise ValueError(f"need {len(self.motors)} servos, got {len(servos)}")
            self.servos = {m.name: s for m, s in zip(self.motors, servos)}
            return
        init = list(initial_counts) if initial_counts is not None else [2048.0] * len(self.motors)
        if len(init) != len(self.motors):
            raise ValueError(f"need {len(self.motors)} initial positions, got {len(init)}")
        motions = motions or {}
        self.servos = {m.name: ServoModel(clock, p, model_number, self.table, motions.get(m.name))
                       for m, p in zip(self.motors, init)}

    def _open_port(self) -> None:
        pass

    def _close_port(self) -> None:
        pass

    def _answering(self, name: str) -> ServoModel:
        servo = self.servos[name]
        if not servo.responding:
            raise BusError(f"servo {self.describe(name)} on {self.port_name} is not answering")
        return servo

    def ping(self) -> dict[str, int]:
        self._require_open()
        missing = [self.describe(n) for n, s in self.servos.items() if not s.responding]
        if missing:
            raise BusError(f"servos not answering on {self.port_name}: {', '.join(missing)}")
        return {n: s.model_number for n, s in self.servos.items()}

    def configure(self, operating_modes: dict[str, int], profile_velocity: dict[str, float],
                  profile_acceleration: dict[str, float] | None = None) -> None:
        self._require_open()
        for name in self.names:
            servo = self._answering(name)
            if servo.torque and (name in operating_modes):
                raise BusError(f"servo {self.describe(name)}: operating mode can change only with torque off")
            if name in operating_modes:
                servo.operating_mode = int(operating_modes[name])
            if name in profile_velocity:
                servo.profile_velocity = self.table.velocity_units(profile_velocity[name])

    def set_torque(self, enabled: bool, names: Sequence[str] | None = None) -> None:
        self._require_open()
        for name in names or self.names:
            self._answering(name).set_torque(enabled)

    def read_state(self) -> tuple[np.ndarray, np.ndarray]:
        self._require_open()
        servos = [self._answering(n) for n in self.names]
        return (np.array([s.present_position() for s in servos], dtype=np.int64),
                np.array([s.present_velocity() for s in servos], dtype=np.float64))

    def write_goal(self, counts: Sequence[int]) -> None:
        self._require_open()
        counts = [int(c) for c in counts]
        if len(counts) != len(self.motors):
            raise ValueError(f"need {len(self.motors)} goal positions, got {len(counts)}")
        for name, c in zip(self.names, counts):
            if not self.servos[name].responding:
                continue  # a sync write gets no reply: a silent servo shows up at the next read
            if not self.servos[name].set_goal(c):
                raise BusError(f"servo {self.describe(name)} refused goal {c}: outside its range "
                               f"{self.table.goal_range(self.servos[name].operating_mode)}")
