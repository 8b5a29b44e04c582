"""RealScara on simulated servos and synthetic cameras: the interface contract, calibration
checks, safety limits, the deployment loop's watchdog and its safe stops."""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hardware.bus import X_SERIES
from hardware.calibration import calibrate
from hardware.calibration_file import Calibration, JointCalibration, nominal_calibration
from hardware.clock import MonotonicClock, SimClock
from hardware.config import HardwareConfig
from hardware.deploy import HoldPolicy, load_policy, run_policy
from hardware.errors import BusError, CalibrationError, CameraError, SafetyError
from hardware.factory import make_bus, make_robot
from hardware.safety import ActionGuard, EStop
from hardware.servo_sim import SimulatedBus
from robot.contract import ContractOptions, check_robot_contract
from robot.interface import make_action
from robot.model import DEFAULT_SPEC

CONFIG = Path(__file__).resolve().parents[1] / "hardware" / "configs" / "dry_run.json"


@pytest.fixture(scope="module")
def cfg() -> HardwareConfig:
    return HardwareConfig.load(CONFIG)


def small(cfg: HardwareConfig, **safety) -> HardwareConfig:
    cams = tuple(replace(c, width=32, height=24) for c in cfg.cameras)
    out = replace(cfg, cameras=cams)
    return out.with_safety(**safety) if safety else out


# ---- the contract -------------------------------------------------------------------------------
def test_contract_on_simulated_bus(cfg):
    # A real arm's reset does not depend on a seed and its images change: not deterministic.
    check_robot_contract(lambda: make_robot(small(cfg), DEFAULT_SPEC, SimClock()), ContractOptions(deterministic=False))


def test_contract_through_the_dynamixel_sdk(cfg):
    pytest.importorskip("dynamixel_sdk")
    sdk_cfg = replace(small(cfg), follower=replace(cfg.follower, kind="dynamixel-sim"))
    check_robot_contract(lambda: make_robot(sdk_cfg, DEFAULT_SPEC, SimClock()), ContractOptions(deterministic=False))


def test_contract_in_real_time(cfg):
    """With the wall clock the control period is kept by waiting (30 Hz)."""
    robot = make_robot(small(cfg), DEFAULT_SPEC, MonotonicClock())
    with robot:
        robot.reset()
        t = time.perf_counter()
        for _ in range(6):
            robot.act(make_action(robot.spec.home(), 0.02))
        # paced by waiting, not by work: at least five periods; the upper bound only catches a
        # runaway wait (it is loose so that a loaded machine cannot fail it)
        assert 5.5 / 30 < time.perf_counter() - t < 5.0
    assert robot.closed and not any(s.torque for s in robot.bus.servos.values())


# ---- calibration ----------------------------------------------------------------------------------
def test_calibration_round_trip_and_units(cfg, tmp_path):
    cal = Calibration.load(cfg.follower.calibration)
    q = np.array([0.3, -1.2, 0.25, 2.0, 0.03])
    np.testing.assert_allclose(cal.to_units(cal.to_counts(q)), q, atol=2e-3)
    j3 = cal.joints[2]
    assert j3.counts_per_unit == pytest.approx(4096 / 0.008)  # 8 mm lead screw
    flipped = Calibration("follower", tuple(replace(j, direction=-1) for j in cal.joints))
    assert np.all(np.sign(flipped.to_counts(q) - cal.to_counts(np.zeros(5))) == -np.sign(q))
    path = cal.save(tmp_path / "c.json")
    assert Calibration.load(path) == cal


def test_calibration_procedure_by_hand(cfg):
    """Offsets and directions measured from a zero pose and a positive nudge (sim servos by hand)."""
    clock = SimClock()
    true_zero = [1900, 2200, -1000, 2100, 900]
    bus = SimulatedBus(cfg.follower.motors, clock, initial_counts=[0, 0, 0, 0, 0])
    bus.open()
    directions = [1, -1, 1, -1, 1]
    steps = iter([lambda: [bus.servos[n].move_by_hand(z) for n, z in zip(bus.names, true_zero)],
                  lambda: [bus.servos[n].move_by_hand(z + 200 * d) for n, z, d in zip(bus.names, true_zero, directions)]])
    cal = calibrate(bus, cfg.follower, "follower", wait=lambda msg: next(steps)())
    assert [j.offset for j in cal.joints] == true_zero and [j.direction for j in cal.joints] == directions
    # A joint that did not move is named.
    steps = iter([lambda: None, lambda: bus.servos["j1"].move_by_hand(true_zero[0] + 500)])
    for n, z in zip(bus.names, true_zero):
        bus.servos[n].move_by_hand(z)
    with pytest.raises(CalibrationError, match="did not move.*j2"):
        calibrate(bus, cfg.follower, "follower", wait=lambda msg: next(steps)())


def test_mismatched_calibration_files_are_refused(cfg, tmp_path):
    cal = Calibration.load(cfg.follower.calibration)
    # The leader's file on the follower.
    lead = Calibration.load(cfg.leader.calibration)
    with pytest.raises(CalibrationError, match="leader arm"):
        lead.check_bus(cfg.follower, "follower")
    # Servo IDs that differ from the config.
    other = replace(cal, joints=(replace(cal.joints[0], id=9), *cal.joints[1:]))
    with pytest.raises(CalibrationError, match="j1: file id 9, config id 1"):
        other.check_bus(cfg.follower, "follower")
    # Model numbers that differ from what the servos report: refused at connect.
    path = replace(cal, joints=(*cal.joints[:3], replace(cal.joints[3], model_number=1060), cal.joints[4])).save(
        tmp_path / "wrong_model.json")
    bad_cfg = replace(small(cfg), follower=replace(cfg.follower, calibration=str(path)))
    bus = make_bus(bad_cfg.follower, SimClock(), DEFAULT_SPEC, cal)  # servos really are model 1020
    from hardware.robot import RealScara

    with pytest.raises(CalibrationError, match=r"j4 \(id 4\) answers as model 1020, calibrated as 1060"):
        RealScara(bus, bad_cfg.follower, Calibration.load(path), clock=SimClock())
    assert not bus.is_open
    # Wrong joint names or count, malformed files, a missing file.
    data = json.loads(Path(cfg.follower.calibration).read_text())
    data["joints"] = data["joints"][:4]
    (tmp_path / "four.json").write_text(json.dumps(data))
    with pytest.raises(CalibrationError, match="must list motors"):
        Calibration.load(tmp_path / "four.json")
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(CalibrationError, match="malformed"):
        Calibration.load(tmp_path / "junk.json")
    with pytest.raises(CalibrationError, match="no calibration file"):
        Calibration.load(tmp_path / "absent.json")
    with pytest.raises(CalibrationError, match="direction"):
        JointCalibration("j1", 1, 0.0, 2, 100.0, 1020)
    # Limits that do not fit the servo's single-turn range.
    off = replace(cal, joints=(replace(cal.joints[0], offset=100.0), *cal.joints[1:]))
    with pytest.raises(CalibrationError, match="j1: limits map to counts"):
        off.check_range(DEFAULT_SPEC, cfg.follower, X_SERIES)


def test_config_validation_names_the_problem(tmp_path):
    data = json.loads(CONFIG.read_text())
    data["follower"]["motors"][2]["lead_mm_per_rev"] = 0
    (tmp_path / "c.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match="lead_mm_per_rev"):
        HardwareConfig.load(tmp_path / "c.json")
    data = json.loads(CONFIG.read_text())
    data["follower"]["motors"][1]["id"] = 1
    with pytest.raises(ValueError, match="unique"):
        HardwareConfig.from_dict(data)
    data = json.loads(CONFIG.read_text())
    data["safety"] = {"watchdog": 0.1}
    with pytest.raises(ValueError, match="unknown keys"):
        HardwareConfig.from_dict(data)


# ---- connect-time and run-time safety -----------------------------------------------------------------
def test_connect_enables_torque_without_moving(cfg):
    clock = SimClock()
    robot = make_robot(small(cfg), DEFAULT_SPEC, clock)
    servos = robot.bus.servos
    before = {n: s.present_position() for n, s in servos.items()}
    assert all(s.torque for s in servos.values())
    assert all(s.goal == before[n] for n, s in servos.items())  # goal = present before torque on
    clock.advance(1.0)
    assert {n: s.present_position() for n, s in servos.items()} == before
    robot.close()
    assert not any(s.torque for s in servos.values())


def test_joint_outside_limits_at_connect_is_refused(cfg):
    clock = SimClock()
    cal = Calibration.load(cfg.follower.calibration)
    bus = make_bus(cfg.follower, clock, DEFAULT_SPEC, cal)
    bus.servos["j2"].position = cal.to_counts([0, 2.9, 0, 0, 0])[1]  # j2 limit is 2.5 rad
    from hardware.robot import RealScara

    with pytest.raises(SafetyError, match="j2=2.9"):
        RealScara(bus, cfg.follower, cal, clock=clock)
    assert not any(s.torque for s in bus.servos.values())


def test_servo_speed_is_limited_and_runaway_is_caught(cfg):
    clock = SimClock()
    robot = make_robot(small(cfg, velocity_fraction=0.5), DEFAULT_SPEC, clock)
    robot.reset()
    q0 = robot.observe().qpos
    target = q0 + np.array([1.0, 0, 0, 0])
    robot.act(make_action(target, 0.02))
    moved = robot.observe().qpos[0] - q0[0]
    assert 0 < moved <= DEFAULT_SPEC.joint_velocity[0] * 0.5 * robot.dt * 1.05  # servo profile velocity
    robot.bus.servos["j1"].profile_velocity = 2000  # a servo running away from its limit
    robot.act(make_action(target, 0.02))
    with pytest.raises(SafetyError, match="faster than allowed: j1"):
        robot.observe()
    robot.close()


def test_workspace_box_holds_position(cfg):
    clock = SimClock()
    robot = make_robot(small(cfg, workspace_min=(0.2, -0.3, 0.0), workspace_max=(0.6, 0.3, 0.5)),
                       DEFAULT_SPEC, clock)
    obs = robot.reset()
    outside = np.array([0.0, 0.0, 0.15, 0.0])  # arm stretched: TCP at x = 0.645
    sent = robot.act(make_action(outside, 0.02))
    np.testing.assert_allclose(sent[:4], obs.qpos, atol=1e-9)  # act returns the hold command
    assert robot.workspace_holds == 1
    with pytest.raises(ValueError, match="outside the workspace"):
        robot.reset(qpos=outside)
    robot.close()


def test_action_guard():
    guard = ActionGuard(DEFAULT_SPEC, tolerance=0.05)
    ok, _ = guard.check([0.0, 0.0, 0.31, 0.0, 0.02])
    assert ok is not None and ok[2] == DEFAULT_SPEC.joint_upper[2]  # small excess is clamped
    for bad, why in (([0, 0, np.nan, 0, 0], "NaN"), ([3.5, 0, 0.1, 0, 0], "j1=3.5"), ([0, 0, 0], "shape"),
                     ("x", "not numeric")):
        action, reason = guard.check(bad)
        assert action is None and why in reason


# ---- the deployment loop --------------------------------------------------------------------------
class SlowPolicy:
    """Returns a far target, but only after ``delay`` seconds (a stalled inference)."""

    def __init__(self, delay: float, target: np.ndarray) -> None:
        self.delay, self.target, self.calls = delay, target, 0

    def reset(self) -> None:
        pass

    def act(self, obs):
        self.calls += 1
        time.sleep(self.delay)
        return self.target


class ScriptedPolicy:
    def __init__(self, actions) -> None:
        self.actions, self.t = list(actions), 0

    def reset(self) -> None:
        self.t = 0

    def act(self, obs):
        a = self.actions[min(self.t, len(self.actions) - 1)]
        self.t += 1
        return a(obs) if callable(a) else a


def spy_goals(robot) -> list[np.ndarray]:
    goals: list[np.ndarray] = []
    write = robot.bus.write_goal

    def spy(counts):
        goals.append(robot.calibration.to_units(counts))
        write(counts)

    robot.bus.write_goal = spy
    return goals


def test_watchdog_holds_and_discards_late_actions(cfg):
    robot = make_robot(small(cfg, watchdog_s=0.05, stall_s=1.0, max_consecutive_faults=3), DEFAULT_SPEC,
                       MonotonicClock())
    robot.reset()
    home = robot.observe()
    far = make_action(home.qpos + np.array([0.3, 0.0, 0.0, 0.0]), 0.01)
    policy = SlowPolicy(0.12, far)
    goals = spy_goals(robot)
    stats = run_policy(robot, policy, max_steps=10, reset=False)
    assert stats.watchdog_trips == 3 and "watchdog" in stats.stop_reason
    assert goals and all(np.allclose(g[:4], home.qpos, atol=1e-3) for g in goals)  # only holds
    assert not any(np.allclose(g, far, atol=1e-3) for g in goals)  # the late actions were never sent
    assert not any(s.torque for s in robot.bus.servos.values())  # safe stop: torque off
    robot.close()


def test_invalid_actions_are_refused_then_stop(cfg):
    robot = make_robot(small(cfg, max_consecutive_faults=3), DEFAULT_SPEC, SimClock())
    good = lambda obs: make_action(obs.qpos, obs.gripper)
    nan = np.array([0.0, np.nan, 0.1, 0.0, 0.0])
    policy = ScriptedPolicy([good, nan, good, np.array([9.0, 0, 0.1, 0, 0]), nan, nan, good])
    stats = run_policy(robot, policy, max_steps=20)
    assert stats.refused_actions == 4 and stats.steps == 6  # 1 alone, then 3 in a row
    assert "3 faults in a row" in stats.stop_reason and "NaN" in stats.stop_reason
    assert any("j1=9" in r for r in stats.refusal_reasons)
    robot.close()


def test_servo_that_stops_answering_causes_a_safe_stop(cfg):
    clock = SimClock()
    robot = make_robot(small(cfg), DEFAULT_SPEC, clock)
    servos = robot.bus.servos

    def fail_later(obs):
        if obs.time > 0.2:
            servos["j2"].responding = False
        return make_action(obs.qpos, obs.gripper)

    stats = run_policy(robot, ScriptedPolicy([fail_later]), max_steps=100)
    assert stats.stop_reason.startswith("BusError") and "j2 (id 2)" in stats.stop_reason
    assert 5 < stats.steps < 100
    assert not any(s.torque for n, s in servos.items() if n != "j2")  # the others are torque-off
    robot.close()


def test_estop_and_completed_runs(cfg, tmp_path):
    robot = make_robot(small(cfg), DEFAULT_SPEC, SimClock())
    stats = run_policy(robot, HoldPolicy(), max_steps=30)
    assert stats.stop_reason == "completed" and stats.steps == 30
    assert stats.period_ms["mean"] == pytest.approx(1000 / 30, rel=1e-6) and stats.policy_ms["n"] == 30
    stop_file = tmp_path / "STOP"
    estop = EStop(stop_file)

    calls = {"n": 0}

    def press_after_five(obs):
        calls["n"] += 1
        if calls["n"] == 5:
            stop_file.touch()
        return make_action(obs.qpos, obs.gripper)

    stats = run_policy(robot, ScriptedPolicy([press_after_five]), max_steps=30, estop=estop)
    assert stats.stop_reason.startswith("e-stop") and stats.steps == 5
    assert not any(s.torque for s in robot.bus.servos.values())
    robot.close()


def test_dropped_frames_hold_then_stop(cfg):
    robot = make_robot(replace(small(cfg), max_consecutive_frame_drops=3), DEFAULT_SPEC, SimClock())
    cam = robot.cameras.cameras[1]
    grab = cam.grab
    pattern = iter([True] * 5 + [False, True] + [False] * 10)
    cam.grab = lambda: grab() and next(pattern, False)
    stats = run_policy(robot, HoldPolicy(), max_steps=50)
    # One isolated drop (held, then recovered), then two held drops; the third in a row stops.
    assert stats.frame_drops == 3 and robot.cameras.total_drops == 4 and stats.steps == 9
    assert "CameraError" in stats.stop_reason and "wrist_down dropped 3 frames in a row" in stats.stop_reason
    robot.close()


def test_bus_missing_device_and_bad_policy_specs(cfg):
    assert isinstance(load_policy("hold"), HoldPolicy)
    assert isinstance(load_policy("hardware.deploy:HoldPolicy"), HoldPolicy)
    with pytest.raises(ValueError, match="cannot import"):
        load_policy("hardware.deploy:NoSuchFactory")
    with pytest.raises(ValueError, match="no such checkpoint"):
        load_policy("runs/does_not_exist.pt")
    real = replace(cfg.follower, kind="dynamixel", port="/dev/ttyNO_SUCH_ADAPTER")
    pytest.importorskip("dynamixel_sdk")
    with pytest.raises(BusError, match="cannot open servo port /dev/ttyNO_SUCH_ADAPTER"):
        make_robot(replace(small(cfg), follower=real), DEFAULT_SPEC, SimClock())


def test_nominal_calibration_fits_every_mode(cfg):
    cal = nominal_calibration(cfg.follower, "follower", X_SERIES, 1020)
    cal.check_range(DEFAULT_SPEC, cfg.follower, X_SERIES)
    with pytest.raises(CameraError):
        from hardware.cameras import load_intrinsics

        load_intrinsics("/nonexistent/intrinsics.json")


def test_reset_captures_again_after_a_dropped_frame(cfg):
    robot = make_robot(small(cfg), DEFAULT_SPEC, SimClock())
    cam = robot.cameras.cameras[0]
    grab = cam.grab
    pattern = iter([False, True])
    cam.grab = lambda: grab() and next(pattern, True)
    obs = robot.reset()
    assert set(obs.images) == {"wrist_up", "wrist_down"} and robot.cameras.total_drops == 1
    robot.close()
