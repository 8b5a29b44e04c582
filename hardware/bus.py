"""The joint bus: servos addressed by joint name, in raw encoder counts.

:class:`JointBus` is the small contract the robot, the leader arm and calibration use: ping,
configure, torque on/off, read positions and velocities, write goal positions.
:class:`DynamixelBus` implements it on ROBOTIS ``dynamixel_sdk`` (Protocol 2.0, X-series
control table; the SDK is imported when the bus is opened). ``hardware.servo_sim`` has an
in-memory bus for dry runs, and ``hardware.dxl_sim`` a simulated device that speaks the wire
protocol behind the real SDK.
"""

from __future__ import annotations

import abc
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hardware.config import MotorConfig
from hardware.errors import BusError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ControlTable:
    """Addresses (and sizes) of the Dynamixel X-series control table that this package uses."""

    model_number: tuple[int, int] = (0, 2)
    operating_mode: tuple[int, int] = (11, 1)
    torque_enable: tuple[int, int] = (64, 1)
    hardware_error: tuple[int, int] = (70, 1)
    profile_acceleration: tuple[int, int] = (108, 4)
    profile_velocity: tuple[int, int] = (112, 4)
    goal_position: tuple[int, int] = (116, 4)
    present_velocity: tuple[int, int] = (128, 4)
    present_position: tuple[int, int] = (132, 4)
    resolution: int = 4096  # counts per servo turn
    velocity_unit_rpm: float = 0.229  # one unit of Present/Profile Velocity
    position_mode_range: tuple[int, int] = (0, 4095)
    multi_turn_range: tuple[int, int] = (-1_048_575, 1_048_575)

    def counts_per_s(self, units: float) -> float:
        """Velocity register units to encoder counts per second."""
        return units * self.velocity_unit_rpm * self.resolution / 60.0

    def velocity_units(self, counts_per_s: float) -> int:
        """Encoder counts per second to velocity register units (rounded, at least 1)."""
        return max(1, round(counts_per_s * 60.0 / (self.velocity_unit_rpm * self.resolution)))

    def goal_range(self, operating_mode: int) -> tuple[int, int]:
        return self.position_mode_range if operating_mode == 3 else self.multi_turn_range


X_SERIES = ControlTable()


def to_signed32(value: int) -> int:
    value &= 0xFFFFFFFF
    return value - (1 << 32) if value & 0x80000000 else value


def le_bytes(value: int, size: int) -> list[int]:
    """Little-endian bytes of a (possibly negative) integer, as the bus expects."""
    value &= (1 << (8 * size)) - 1
    return [(value >> (8 * i)) & 0xFF for i in range(size)]


class JointBus(abc.ABC):
    """Servos addressed by motor name (``j1..j4``, ``gripper``), values in raw counts."""

    table: ControlTable = X_SERIES

    def __init__(self, motors: Sequence[MotorConfig], port: str = "") -> None:
        if not motors:
            raise ValueError("a bus needs at least one motor")
        self.motors = tuple(motors)
        self.port_name = port
        self._open = False

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.motors)

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(m.id for m in self.motors)

    @property
    def is_open(self) -> bool:
        return self._open

    def describe(self, name: str) -> str:
        m = self.motors[self.names.index(name)]
        return f"{name} (id {m.id})"

    def _require_open(self) -> None:
        if not self._open:
            raise BusError(f"bus {self.port_name or type(self).__name__} is not open")

    def open(self) -> None:
        if not self._open:
            self._open_port()
            self._open = True

    def close(self) -> None:
        if self._open:
            self._open = False
            self._close_port()

    def torque_off_all(self) -> list[str]:
        """Disable torque on every servo that answers; return the names that did not."""
        failed = []
        for name in self.names:
            try:
                self.set_torque(False, (name,))
            except BusError as exc:
                log.error("torque off failed: %s", exc)
                failed.append(name)
        return failed

    @abc.abstractmethod
    def _open_port(self) -> None: ...

    @abc.abstractmethod
    def _close_port(self) -> None: ...

    @abc.abstractmethod
    def ping(self) -> dict[str, int]:
        """Model number of every servo; ``BusError`` naming each one that does not answer."""

    @abc.abstractmethod
    def configure(self, operating_modes: dict[str, int], profile_velocity: dict[str, float],
                  profile_acceleration: dict[str, float] | None = None) -> None:
        """Set modes and the servo-side velocity limits (counts/s). Torque must be off."""

    @abc.abstractmethod
    def set_torque(self, enabled: bool, names: Sequence[str] | None = None) -> None: ...

    @abc.abstractmethod
    def read_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Present positions (counts, int64) and velocities (counts/s) of all motors, in order."""

    @abc.abstractmethod
    def write_goal(self, counts: Sequence[int]) -> None:
        """Goal positions (counts) of all motors, in order, in one transaction."""


class DynamixelBus(JointBus):
    """A Protocol-2.0 Dynamixel chain (X-series) through ``dynamixel_sdk``.

    Reads use one Sync Read of Present Velocity + Present Position (8 bytes per servo), writes
    one Sync Write of Goal Position. ``port_factory`` builds the SDK ``PortHandler`` (tests
    and dry runs pass a virtual port speaking the protocol); by default the real serial port.
    """

    def __init__(self, motors: Sequence[MotorConfig], port: str, baudrate: int = 1_000_000,
                 port_factory: Callable[[str], Any] | None = None, retries: int = 1) -> None:
        super().__init__(motors, port)
        if retries < 0:
            raise ValueError("retries must not be negative")
        self.baudrate = int(baudrate)
        self.retries = int(retries)
        self._port_factory = port_factory
        self._sdk: Any = None
        self._port: Any = None
        self._ph: Any = None
        self._reader: Any = None
        self._writer: Any = None

    # ---- port ----------------------------------------------------------------------------
    def _open_port(self) -> None:
        try:
            import dynamixel_sdk as sdk  # deferred: the hardware extra
        except ImportError as exc:
            raise BusError("dynamixel-sdk is not installed; install the hardware extra: "
                           "pip install -e '.[hardware]'") from exc
        self._sdk = sdk
        port = self._port_factory(self.port_name) if self._port_factory else sdk.PortHandler(self.port_name)
        try:
            opened = port.openPort()
        except Exception as exc:  # pyserial raises SerialException (an OSError) for a missing device
            raise BusError(f"cannot open servo port {self.port_name}: {exc}") from exc
        if not opened:
            raise BusError(f"cannot open servo port {self.port_name}")
        if not port.setBaudRate(self.baudrate):
            port.closePort()
            raise BusError(f"servo port {self.port_name}: baud rate {self.baudrate} not supported")
        self._port = port
        self._ph = sdk.PacketHandler(2.0)
        vel_addr, vel_len = self.table.present_velocity
        pos_addr, pos_len = self.table.present_position
        if vel_addr + vel_len != pos_addr:
            raise BusError("control table: present velocity and position must be adjacent")
        self._reader = sdk.GroupSyncRead(port, self._ph, vel_addr, vel_len + pos_len)
        for m in self.motors:
            if not self._reader.addParam(m.id):
                raise BusError(f"cannot add servo {m.name} (id {m.id}) to the sync read")
        self._writer = sdk.GroupSyncWrite(port, self._ph, *self.table.goal_position)
        log.info("opened Dynamixel bus %s at %d baud", self.port_name, self.baudrate)

    def _close_port(self) -> None:
        try:
            self._port.closePort()
        except Exception as exc:  # noqa: BLE001 - closing must never mask the error that got us here
            log.warning("closing %s: %s", self.port_name, exc)

    def _check(self, name: str, what: str, result: int, error: int) -> None:
        if result != self._sdk.COMM_SUCCESS:
            raise BusError(f"servo {self.describe(name)} on {self.port_name}: {what} failed: "
                           f"{self._ph.getTxRxResult(result)}")
        if error:
            raise BusError(f"servo {self.describe(name)} on {self.port_name}: {what} returned an error: "
                           f"{self._ph.getRxPacketError(error)} (status error byte {error:#04x})")

    def _write(self, name: str, field: tuple[int, int], value: int, what: str) -> None:
        addr, size = field
        mid = self.motors[self.names.index(name)].id
        fn = {1: self._ph.write1ByteTxRx, 2: self._ph.write2ByteTxRx, 4: self._ph.write4ByteTxRx}[size]
        result, error = fn(self._port, mid, addr, int(value) & ((1 << (8 * size)) - 1))
        self._check(name, what, result, error)

    # ---- JointBus ------------------------------------------------------------------------
    def ping(self) -> dict[str, int]:
        self._require_open()
        models, missing = {}, []
        for m in self.motors:
            model, result, _error = self._ph.ping(self._port, m.id)
            if result != self._sdk.COMM_SUCCESS:
                missing.append(f"{m.name} (id {m.id}): {self._ph.getTxRxResult(result)}")
            else:
                models[m.name] = int(model)
        if missing:
            raise BusError(f"servos not answering on {self.port_name} at {self.baudrate} baud: "
                           + "; ".join(missing))
        return models

    def configure(self, operating_modes: dict[str, int], profile_velocity: dict[str, float],
                  profile_acceleration: dict[str, float] | None = None) -> None:
        self._require_open()
        for name in self.names:
            if name in operating_modes:
                self._write(name, self.table.operating_mode, operating_modes[name], "set operating mode")
            if name in profile_velocity:
                self._write(name, self.table.profile_velocity,
                            self.table.velocity_units(profile_velocity[name]), "set profile velocity")
            if profile_acceleration and name in profile_acceleration:
                # Profile acceleration unit: 214.577 rev/min^2.
                units = profile_acceleration[name] * 3600.0 / (214.577 * self.table.resolution)
                self._write(name, self.table.profile_acceleration, max(1, round(units)),
                            "set profile acceleration")

    def set_torque(self, enabled: bool, names: Sequence[str] | None = None) -> None:
        self._require_open()
        for name in names or self.names:
            self._write(name, self.table.torque_enable, 1 if enabled else 0,
                        "torque on" if enabled else "torque off")

    def _not_answering(self) -> list[str]:
        return [self.describe(m.name) for m in self.motors
                if self._ph.ping(self._port, m.id)[1] != self._sdk.COMM_SUCCESS]

    def read_state(self) -> tuple[np.ndarray, np.ndarray]:
        self._require_open()
        result = None
        for _ in range(1 + self.retries):
            result = self._reader.txRxPacket()
            if result == self._sdk.COMM_SUCCESS:
                break
        if result != self._sdk.COMM_SUCCESS:
            silent = self._not_answering()
            who = ", ".join(silent) if silent else "no single servo identified"
            raise BusError(f"sync read on {self.port_name} failed ({self._ph.getTxRxResult(result)}); "
                           f"not answering: {who}")
        vel_addr, vel_len = self.table.present_velocity
        pos_addr, pos_len = self.table.present_position
        pos = np.empty(len(self.motors), dtype=np.int64)
        vel = np.empty(len(self.motors), dtype=np.float64)
        for i, m in enumerate(self.motors):
            if not self._reader.isAvailable(m.id, pos_addr, pos_len):
                raise BusError(f"sync read on {self.port_name}: no data from servo {m.name} (id {m.id})")
            pos[i] = to_signed32(self._reader.getData(m.id, pos_addr, pos_len))
            vel[i] = self.table.counts_per_s(to_signed32(self._reader.getData(m.id, vel_addr, vel_len)))
        return pos, vel

    def write_goal(self, counts: Sequence[int]) -> None:
        self._require_open()
        counts = [int(c) for c in counts]
        if len(counts) != len(self.motors):
            raise ValueError(f"need {len(self.motors)} goal positions, got {len(counts)}")
        self._writer.clearParam()
        for m, c in zip(self.motors, counts):
            if not self._writer.addParam(m.id, le_bytes(c, self.table.goal_position[1])):
                raise BusError(f"cannot add servo {m.name} (id {m.id}) to the sync write")
        result = self._writer.txPacket()
        if result != self._sdk.COMM_SUCCESS:
            raise BusError(f"sync write of goal positions on {self.port_name} failed: "
                           f"{self._ph.getTxRxResult(result)}")
