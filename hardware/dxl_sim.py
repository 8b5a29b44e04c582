"""A simulated Dynamixel Protocol-2.0 servo chain that speaks the wire protocol.

:class:`DynamixelChainSim` parses instruction packets (header, byte stuffing, CRC-16) and
answers with status packets for PING, READ, WRITE, SYNC READ and SYNC WRITE, over
:class:`~hardware.servo_sim.ServoModel` servos and an X-series control table. It is written
from the protocol description, independently of ``dynamixel_sdk``, so that driving it with
the real SDK checks our use of the SDK and the SDK against the protocol.

Two ways to put it behind the SDK:

* :func:`virtual_port` — a ``dynamixel_sdk.PortHandler`` whose serial I/O goes to the chain
  (the SDK's packet, timeout and group code all run; only the bytes never reach a wire);
* :class:`PtyChain` — a pseudo-terminal with the chain on the master side, so the stock
  ``PortHandler`` opens the slave with pyserial like a USB-serial adapter.
"""

from __future__ import annotations

import logging
import os
import select
import threading
from typing import TYPE_CHECKING, Any

from hardware.bus import X_SERIES, ControlTable, le_bytes
from hardware.servo_sim import ServoModel

if TYPE_CHECKING:
    from typing_extensions import Self  # typing.Self needs Python 3.11; the package supports 3.10

log = logging.getLogger(__name__)

HEADER = b"\xff\xff\xfd\x00"
BROADCAST = 0xFE
STATUS = 0x55
PING, READ, WRITE, SYNC_READ, SYNC_WRITE = 0x01, 0x02, 0x03, 0x82, 0x83
ERR_RESULT, ERR_INSTRUCTION, ERR_CRC, ERR_RANGE, ERR_LENGTH, ERR_LIMIT, ERR_ACCESS = 1, 2, 3, 4, 5, 6, 7
TABLE_SIZE = 147
EEPROM_END = 64
FIRMWARE = 45


def _crc_table() -> tuple[int, ...]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


CRC_TABLE = _crc_table()  # CRC-16 (polynomial 0x8005, initial 0, not reflected), as Protocol 2.0 uses


def crc16(data: bytes) -> int:
    crc = 0
    for b in data:
        crc = ((crc << 8) ^ CRC_TABLE[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def stuff(payload: bytes) -> bytes:
    """Insert 0xFD after every FF FF FD inside a packet body (instruction onwards)."""
    out = bytearray()
    for b in payload:
        out.append(b)
        if len(out) >= 3 and out[-3:] == b"\xff\xff\xfd":
            out.append(0xFD)
    return bytes(out)


def unstuff(payload: bytes) -> bytes:
    out = bytearray()
    i = 0
    while i < len(payload):
        out.append(payload[i])
        if len(out) >= 3 and out[-3:] == b"\xff\xff\xfd" and i + 1 < len(payload) and payload[i + 1] == 0xFD:
            i += 1  # skip the stuffing byte
        i += 1
    return bytes(out)


def status_packet(servo_id: int, error: int, params: bytes = b"") -> bytes:
    body = stuff(bytes([STATUS, error]) + params)
    length = len(body) + 2
    head = HEADER + bytes([servo_id, length & 0xFF, length >> 8])
    pkt = head + body
    crc = crc16(pkt)
    return pkt + bytes([crc & 0xFF, crc >> 8])


def instruction_packet(servo_id: int, instruction: int, params: bytes = b"") -> bytes:
    """Build an instruction packet (used by tests to talk to the chain without the SDK)."""
    body = stuff(bytes([instruction]) + params)
    length = len(body) + 2
    pkt = HEADER + bytes([servo_id, length & 0xFF, length >> 8]) + body
    crc = crc16(pkt)
    return pkt + bytes([crc & 0xFF, crc >> 8])


class DynamixelChainSim:
    """Servos on one bus, by ID; :meth:`handle` takes bytes from the host and returns the reply."""

    def __init__(self, servos: dict[int, ServoModel], table: ControlTable = X_SERIES) -> None:
        if not servos or any(not 0 <= i < BROADCAST for i in servos):
            raise ValueError(f"servo ids must lie in 0..252, got {sorted(servos)}")
        self.servos = dict(servos)
        self.table = table
        self._buf = bytearray()
        self.packets_seen = 0
        self.crc_errors = 0

    # ---- registers --------------------------------------------------------------------------
    def _registers(self, sid: int) -> bytearray:
        s, t = self.servos[sid], self.table
        regs = bytearray(TABLE_SIZE)

        def put(field: tuple[int, int], value: int) -> None:
            addr, size = field
            regs[addr:addr + size] = bytes(le_bytes(int(value), size))

        put(t.model_number, s.model_number)
        regs[6], regs[7], regs[8] = FIRMWARE, sid, 3  # firmware, id, baud rate index (1 Mbps)
        put(t.operating_mode, s.operating_mode)
        put(t.torque_enable, 1 if s.torque else 0)
        put(t.hardware_error, 0)
        put(t.profile_acceleration, s.profile_acceleration)
        put(t.profile_velocity, s.profile_velocity)
        put(t.goal_position, s.goal)
        pos = s.present_position()
        vel_units = round(s.present_velocity() * 60.0 / (t.velocity_unit_rpm * t.resolution))
        regs[122] = 1 if abs(s.goal - pos) > 1 else 0  # Moving
        put(t.present_velocity, vel_units)
        put(t.present_position, pos)
        regs[146] = 35  # present temperature, degC
        return regs

    def _write(self, sid: int, addr: int, data: bytes) -> int:
        """Apply a register write; return a Protocol 2.0 error number (0 = done)."""
        s, t = self.servos[sid], self.table
        end = addr + len(data)
        if addr < 0 or end > TABLE_SIZE or not data:
            return ERR_LENGTH
        if addr < EEPROM_END and s.torque:
            return ERR_ACCESS  # EEPROM is locked while torque is on
        writable = {t.operating_mode, t.torque_enable, t.profile_acceleration, t.profile_velocity,
                    t.goal_position, (65, 1)}  # 65: LED
        fields = [f for f in writable if addr <= f[0] and f[0] + f[1] <= end]
        covered = sum(f[1] for f in fields)
        if covered != len(data):
            return ERR_ACCESS  # part of the write hits a read-only or unmodelled register
        values = {f: int.from_bytes(data[f[0] - addr:f[0] - addr + f[1]], "little", signed=f[1] == 4)
                  for f in fields}
        if t.goal_position in values:
            lo, hi = t.goal_range(s.operating_mode)
            if not lo <= values[t.goal_position] <= hi:
                return ERR_LIMIT
        if t.operating_mode in values and values[t.operating_mode] not in (0, 1, 3, 4, 5, 16):
            return ERR_RANGE
        for f, v in values.items():
            if f == t.operating_mode:
                s.operating_mode = v
            elif f == t.torque_enable:
                s.set_torque(bool(v))
            elif f == t.profile_acceleration:
                s.profile_acceleration = v
            elif f == t.profile_velocity:
                s.profile_velocity = v
            elif f == t.goal_position:
                s.set_goal(v)
        return 0

    def _read(self, sid: int, addr: int, length: int) -> tuple[int, bytes]:
        if addr < 0 or length <= 0 or addr + length > TABLE_SIZE:
            return ERR_ACCESS, b""
        return 0, bytes(self._registers(sid)[addr:addr + length])

    # ---- packets ---------------------------------------------------------------------------
    def _alive(self, sid: int) -> bool:
        return sid in self.servos and self.servos[sid].responding

    def handle(self, data: bytes) -> bytes:
        """Feed bytes written by the host; return every status packet they call for."""
        self._buf += data
        out = bytearray()
        while True:
            start = self._buf.find(HEADER)
            if start < 0:
                del self._buf[:max(0, len(self._buf) - 3)]  # keep a possible partial header
                return bytes(out)
            del self._buf[:start]
            if len(self._buf) < 7:
                return bytes(out)
            length = self._buf[5] | (self._buf[6] << 8)
            total = 7 + length
            if length < 3:
                del self._buf[:4]
                continue
            if len(self._buf) < total:
                return bytes(out)
            pkt = bytes(self._buf[:total])
            del self._buf[:total]
            out += self._answer(pkt)

    def _answer(self, pkt: bytes) -> bytes:
        self.packets_seen += 1
        sid = pkt[4]
        crc = pkt[-2] | (pkt[-1] << 8)
        if crc16(pkt[:-2]) != crc:
            self.crc_errors += 1
            return status_packet(sid, ERR_CRC) if self._alive(sid) else b""
        body = unstuff(pkt[7:-2])
        inst, params = body[0], body[1:]
        if inst == PING:
            ids = sorted(self.servos) if sid == BROADCAST else [sid]
            return b"".join(status_packet(i, 0, bytes(le_bytes(self.servos[i].model_number, 2) + [FIRMWARE]))
                            for i in ids if self._alive(i))
        if inst == SYNC_WRITE:
            if len(params) < 4:
                return b""
            addr, size = params[0] | params[1] << 8, params[2] | params[3] << 8
            chunk = 1 + size
            for k in range(4, len(params) - chunk + 1, chunk):
                i = params[k]
                if self._alive(i):
                    self._write(i, addr, params[k + 1:k + chunk])  # no status packet for a broadcast
            return b""
        if inst == SYNC_READ:
            if len(params) < 5:
                return b""
            addr, size = params[0] | params[1] << 8, params[2] | params[3] << 8
            replies = []
            for i in params[4:]:
                if not self._alive(i):
                    break  # the next servo waits for this one's reply, which never comes
                err, data = self._read(i, addr, size)
                replies.append(status_packet(i, err, data))
            return b"".join(replies)
        if sid == BROADCAST or not self._alive(sid):
            if sid == BROADCAST and inst == WRITE and len(params) >= 2:
                for i in self.servos:
                    if self._alive(i):
                        self._write(i, params[0] | params[1] << 8, params[2:])
            return b""
        if inst == READ:
            if len(params) != 4:
                return status_packet(sid, ERR_LENGTH)
            err, data = self._read(sid, params[0] | params[1] << 8, params[2] | params[3] << 8)
            return status_packet(sid, err, data)
        if inst == WRITE:
            if len(params) < 3:
                return status_packet(sid, ERR_LENGTH)
            return status_packet(sid, self._write(sid, params[0] | params[1] << 8, params[2:]))
        return status_packet(sid, ERR_INSTRUCTION)


def virtual_port(chain: DynamixelChainSim, port_name: str = "sim://dynamixel") -> Any:
    """A ``dynamixel_sdk.PortHandler`` whose serial I/O is the simulated chain (needs the SDK)."""
    import dynamixel_sdk as sdk  # deferred: the hardware extra

    class VirtualPortHandler(sdk.PortHandler):
        def __init__(self) -> None:
            super().__init__(port_name)
            self._rx = bytearray()

        def setupPort(self, cflag_baud: int) -> bool:
            self.is_open = True
            self._rx.clear()
            self.tx_time_per_byte = (1000.0 / self.baudrate) * 10.0
            return True

        def closePort(self) -> None:
            self.is_open = False

        def clearPort(self) -> None:
            self._rx.clear()

        def getBytesAvailable(self) -> int:
            return len(self._rx)

        def readPort(self, length: int) -> bytes:
            out = bytes(self._rx[:length])
            del self._rx[:length]
            return out

        def writePort(self, packet: Any) -> int:
            data = bytes(packet)
            self._rx += chain.handle(data)
            return len(data)

    return VirtualPortHandler()


class PtyChain:
    """The chain on the master side of a pseudo-terminal; open :attr:`port` like a serial port.

    A background thread reads what the host writes and writes back the status packets.
    Use as a context manager; :meth:`close` stops the thread and closes both ends.
    """

    def __init__(self, chain: DynamixelChainSim) -> None:
        import tty

        self.chain = chain
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._serve, name="pty-dynamixel", daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self._master], [], [], 0.02)
            if not ready:
                continue
            try:
                data = os.read(self._master, 4096)
            except OSError:
                return
            with self._lock:
                reply = self.chain.handle(data)
            if reply:
                os.write(self._master, reply)

    def close(self) -> None:
        if not self._stop.is_set():
            self._stop.set()
            self._thread.join(timeout=1.0)
            for fd in (self._master, self._slave):
                try:
                    os.close(fd)
                except OSError:
                    pass

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
