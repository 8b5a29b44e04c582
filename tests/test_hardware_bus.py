"""The servo bus at the lowest level: Protocol 2.0 packets, the real dynamixel_sdk against a
simulated servo chain (virtual port and pseudo-terminal), and the in-memory bus."""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest

from hardware.bus import X_SERIES, DynamixelBus, le_bytes, to_signed32
from hardware.clock import SimClock
from hardware.config import MotorConfig
from hardware.dxl_sim import (
    ERR_ACCESS,
    ERR_CRC,
    ERR_LIMIT,
    PING,
    READ,
    SYNC_READ,
    SYNC_WRITE,
    WRITE,
    DynamixelChainSim,
    crc16,
    instruction_packet,
    status_packet,
    stuff,
    unstuff,
)
from hardware.errors import BusError
from hardware.servo_sim import ServoModel, SimulatedBus

MOTORS = (MotorConfig("j1", 1), MotorConfig("j2", 2), MotorConfig("j3", 3, operating_mode=4, lead_mm_per_rev=8.0),
          MotorConfig("j4", 4), MotorConfig("gripper", 5, gripper_mm_per_rev=80.0))


def make_chain(clock: SimClock) -> DynamixelChainSim:
    servos = {m.id: ServoModel(clock, 2000 + 10 * m.id) for m in MOTORS}
    servos[3].operating_mode = 4
    return DynamixelChainSim(servos)


def parse_status(data: bytes) -> list[tuple[int, int, bytes]]:
    """Split status packets (id, error, params), checking header, instruction and CRC."""
    out = []
    while data:
        assert data[:4] == b"\xff\xff\xfd\x00"
        length = data[5] | data[6] << 8
        pkt, data = data[:7 + length], data[7 + length:]
        assert crc16(pkt[:-2]) == (pkt[-2] | pkt[-1] << 8)
        body = unstuff(pkt[7:-2])
        assert body[0] == 0x55
        out.append((pkt[4], body[1], body[2:]))
    return out


# ---- protocol details, no SDK needed ----------------------------------------------------------
def test_crc_and_packets_match_the_protocol_manual():
    # The ping example of the ROBOTIS Protocol 2.0 e-manual: instruction and status packets.
    assert instruction_packet(1, PING).hex() == "fffffd0001030001194e"
    assert status_packet(1, 0, bytes([0x06, 0x04, 0x26])).hex() == "fffffd0001070055000604266" + "55d"


def test_byte_stuffing_round_trip():
    raw = bytes([0x03, 0xFF, 0xFF, 0xFD, 0x01, 0xFF, 0xFF, 0xFD])
    stuffed = stuff(raw)
    assert stuffed.count(0xFD) == raw.count(0xFD) + 2
    assert unstuff(stuffed) == raw


def test_chain_answers_ping_read_write_sync():
    clock = SimClock()
    chain = make_chain(clock)
    [(sid, err, params)] = parse_status(chain.handle(instruction_packet(2, PING)))
    assert (sid, err, params[0] | params[1] << 8) == (2, 0, 1020)
    # Present position of servo 4 (address 132, 4 bytes).
    [(_, err, params)] = parse_status(chain.handle(instruction_packet(4, READ, bytes(le_bytes(132, 2) + le_bytes(4, 2)))))
    assert err == 0 and int.from_bytes(params, "little") == 2040
    # Torque on, then a goal; the servo moves at its profile velocity.
    assert parse_status(chain.handle(instruction_packet(4, WRITE, bytes(le_bytes(64, 2) + [1]))))[0][1] == 0
    chain.handle(instruction_packet(0xFE, SYNC_WRITE, bytes(le_bytes(116, 2) + le_bytes(4, 2) + [4] + le_bytes(2140, 4))))
    clock.advance(5.0)
    replies = parse_status(chain.handle(instruction_packet(
        0xFE, SYNC_READ, bytes(le_bytes(132, 2) + le_bytes(4, 2) + [1, 4]))))
    assert [(r[0], int.from_bytes(r[2], "little", signed=True)) for r in replies] == [(1, 2010), (4, 2140)]
    # EEPROM (operating mode) is locked with torque on; goals beyond the range are refused.
    assert parse_status(chain.handle(instruction_packet(4, WRITE, bytes(le_bytes(11, 2) + [4]))))[0][1] == ERR_ACCESS
    assert parse_status(chain.handle(instruction_packet(4, WRITE, bytes(le_bytes(116, 2) + le_bytes(5000, 4)))))[0][1] \
        == ERR_LIMIT
    # A corrupted packet gets a CRC error; a silent servo gets nothing.
    bad = bytearray(instruction_packet(2, PING))
    bad[-1] ^= 0xFF
    assert parse_status(chain.handle(bytes(bad)))[0][1] == ERR_CRC
    chain.servos[2].responding = False
    assert chain.handle(instruction_packet(2, PING)) == b""


def test_signed_conversions():
    assert to_signed32(0xFFFFFFFF) == -1 and to_signed32(5) == 5
    assert int.from_bytes(bytes(le_bytes(-76800, 4)), "little", signed=True) == -76800


# ---- the real SDK against the simulated chain ---------------------------------------------------
@pytest.fixture
def sdk():
    return pytest.importorskip("dynamixel_sdk")


def test_sdk_bus_through_virtual_port(sdk):
    from hardware.dxl_sim import virtual_port

    clock = SimClock()
    chain = make_chain(clock)
    bus = DynamixelBus(MOTORS, "sim://test", port_factory=lambda name: virtual_port(chain, name))
    bus.open()
    assert bus.ping() == {m.name: 1020 for m in MOTORS}
    pos, vel = bus.read_state()
    assert pos.tolist() == [2010, 2020, 2030, 2040, 2050] and np.all(vel == 0)
    speeds = {m.name: 500.0 for m in MOTORS}
    bus.configure({"j3": 4}, speeds)
    assert chain.servos[1].profile_velocity == X_SERIES.velocity_units(500.0)
    goal = [2110, 1920, -60000, 2040, 2050]
    bus.write_goal(goal)
    bus.set_torque(True)
    clock.advance(0.1)
    pos, vel = bus.read_state()
    step = X_SERIES.counts_per_s(X_SERIES.velocity_units(500.0)) * 0.1
    assert pos[0] == round(2010 + step) and vel[0] > 0 and vel[1] < 0  # speed-limited by the servo
    clock.advance(200.0)
    pos, _ = bus.read_state()
    assert pos.tolist() == goal  # negative multi-turn goal of the lead screw included
    with pytest.raises(BusError, match="operating mode"):
        bus.configure({"j1": 4}, {})  # EEPROM locked while torque is on: the status error is reported
    bus.set_torque(False)
    assert not any(s.torque for s in chain.servos.values())
    # A servo that stops answering is named.
    chain.servos[4].responding = False
    with pytest.raises(BusError, match=r"j4 \(id 4\)"):
        bus.read_state()
    with pytest.raises(BusError, match=r"j4 \(id 4\)"):
        bus.ping()
    bus.close()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="pseudo-terminals as serial ports: Linux")
def test_sdk_bus_through_pseudo_terminal(sdk):
    """The stock PortHandler opens a pty with pyserial, like a USB-serial adapter."""
    from hardware.dxl_sim import PtyChain

    clock = SimClock()
    chain = make_chain(clock)
    with PtyChain(chain) as pty:
        assert os.path.exists(pty.port)
        bus = DynamixelBus(MOTORS, pty.port, baudrate=1_000_000)
        bus.open()
        try:
            assert set(bus.ping().values()) == {1020}
            bus.write_goal([2100, 2020, 2030, 2040, 2050])
            bus.set_torque(True, ("j1",))
            clock.advance(10.0)
            pos, _ = bus.read_state()
            assert pos[0] == 2100 and pos[1] == 2020
        finally:
            bus.close()
    assert chain.crc_errors == 0 and chain.packets_seen > 5


def test_missing_port_is_a_clear_error(sdk):
    bus = DynamixelBus(MOTORS, "/dev/ttyDOES_NOT_EXIST")
    with pytest.raises(BusError, match="cannot open servo port /dev/ttyDOES_NOT_EXIST"):
        bus.open()


def test_bus_without_sdk_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "dynamixel_sdk", None)  # import fails as if not installed
    with pytest.raises(BusError, match="hardware extra"):
        DynamixelBus(MOTORS, "/dev/ttyUSB0").open()


# ---- the in-memory bus ----------------------------------------------------------------------------
def test_simulated_bus_follows_the_same_contract():
    clock = SimClock()
    bus = SimulatedBus(MOTORS, clock, initial_counts=[2000, 2000, 0, 2000, 1024])
    with pytest.raises(BusError, match="not open"):
        bus.read_state()
    bus.open()
    bus.configure({"j3": 4}, {n: 1000.0 for n in bus.names})
    bus.write_goal([2100, 1900, -5000, 2000, 1024])
    bus.set_torque(True)
    clock.advance(10.0)
    assert bus.read_state()[0].tolist() == [2100, 1900, -5000, 2000, 1024]
    with pytest.raises(BusError, match="refused goal"):
        bus.write_goal([5000, 1900, 0, 2000, 1024])  # beyond the position-mode range
    bus.servos["gripper"].responding = False
    with pytest.raises(BusError, match=r"gripper \(id 5\)"):
        bus.read_state()
    assert bus.torque_off_all() == ["gripper"]
