"""Leader-arm (twin-arm) teleoperation and demonstration recording, as in the paper.

The operator moves a leader arm (a kinematic twin with its own servo bus, torque off); each
control step the follower's joints, gripper and wrist cameras are observed, the leader's
joint angles and gripper are read and sent to the follower, and (observation, command) is
recorded. Episodes are written with :func:`robot.episodes.write_episode` in the same ACT
layout as the simulated demonstrations (``sim = False``; ``seed = -1``: a real episode has
none; ``state`` = the occlusion state the operator set up, -1 if not given).

Before each episode the follower moves slowly to the leader's pose, so recording never starts
with a jump. A dropped camera frame drops that step from the recording (the follower keeps
following; the count is saved in the attributes); too many in a row abort the episode.

Command line::

    python -m hardware.teleop --config hardware/configs/my_arm.json --out data/real_demos \\
        --episodes 10 --seconds 20 --state 2
"""

from __future__ import annotations

import argparse
import datetime as _dt
import logging
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hardware.bus import JointBus
from hardware.calibration_file import Calibration
from hardware.clock import Clock, MonotonicClock, SimClock
from hardware.config import BusConfig, HardwareConfig
from hardware.errors import FrameDropped, HardwareError
from hardware.robot import RealScara
from hardware.safety import EStop
from robot.episodes import Episode, episode_path, list_episodes, write_episode
from robot.files import writable_dir
from robot.interface import Observation, make_action
from robot.model import DEFAULT_SPEC, ScaraSpec
from robot.rollout import Hook, MaxSteps, When, rollout
from robot.validate import duration_s, positive_int

if TYPE_CHECKING:
    from typing_extensions import Self  # typing.Self needs Python 3.11; the package supports 3.10

log = logging.getLogger(__name__)


class LeaderArm:
    """The operator's twin arm: read-only joints and gripper in the follower's units."""

    def __init__(self, bus: JointBus, bus_cfg: BusConfig, calibration: Calibration) -> None:
        calibration.check_bus(bus_cfg, "leader")
        self.bus, self.bus_cfg, self.calibration = bus, bus_cfg, calibration
        bus.open()
        try:
            calibration.check_models(bus.ping(), f"calibration {bus_cfg.calibration}")
            bus.set_torque(False)  # the operator moves it by hand
        except BaseException:
            bus.close()
            raise

    def read(self) -> np.ndarray:
        """The 5-D command: four joint values and the gripper opening (not yet clamped)."""
        counts, _ = self.bus.read_state()
        v = self.calibration.to_units(counts)
        if not np.all(np.isfinite(v)):
            raise ValueError(f"leader reading is not finite: {v.tolist()}")
        return make_action(v[:4], float(v[4]))

    def close(self) -> None:
        try:
            self.bus.torque_off_all()
        finally:
            self.bus.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class Recording:
    """Steps recorded so far (observation first, then the command sent at that step)."""

    qpos: list[np.ndarray] = field(default_factory=list)
    qvel: list[np.ndarray] = field(default_factory=list)
    gripper: list[float] = field(default_factory=list)
    action: list[np.ndarray] = field(default_factory=list)
    images: dict[str, list[np.ndarray]] = field(default_factory=dict)
    depth: dict[str, list[np.ndarray]] = field(default_factory=dict)
    dropped_steps: int = 0
    periods: list[float] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.qpos)

    def episode(self, robot: RealScara, attrs: dict[str, Any], sidecar: dict[str, Any]) -> Episode:
        if not self.qpos:
            raise ValueError("nothing was recorded")
        qpos = np.array(self.qpos)
        end_pose = np.array([robot.kin.fk(q, check_limits=False) for q in qpos])
        return Episode(qpos=qpos, qvel=np.array(self.qvel), action=np.array(self.action), end_pose=end_pose,
                       gripper=np.array(self.gripper), images={c: np.stack(v) for c, v in self.images.items()},
                       depth={c: np.stack(v) for c, v in self.depth.items()}, attrs=attrs, sidecar=sidecar)


class _LeaderPolicy:
    """The leader arm as a policy: each step's command is the leader's pose."""

    def __init__(self, leader: LeaderArm) -> None:
        self.leader = leader

    def reset(self) -> None:
        pass

    def act(self, obs: Observation) -> np.ndarray:
        return self.leader.read()


class _Follower:
    """The follower as the rollout sees it: a dropped frame gives the last good observation, marked
    stale, so the follower keeps following and the step is left out of the recording."""

    def __init__(self, robot: RealScara, first: Observation) -> None:
        self.robot, self.last, self.fresh = robot, first, True

    def observe(self) -> Observation:
        try:
            self.last, self.fresh = self.robot.observe(), True
        except FrameDropped as exc:
            self.fresh = False
            log.warning("step not recorded: %s", exc)
        return self.last

    def act(self, action: np.ndarray) -> np.ndarray:
        return self.robot.act(action)


class _RecordHook(Hook):
    def __init__(self, rec: Recording, follower: _Follower) -> None:
        self.rec, self.follower = rec, follower
        self._last = follower.robot.clock.now()

    def on_step(self, episode: Any, obs: Observation, action: np.ndarray) -> None:
        rec = self.rec
        now = self.follower.robot.clock.now()
        rec.periods.append(now - self._last)
        self._last = now
        if not self.follower.fresh:
            rec.dropped_steps += 1
            return
        rec.qpos.append(obs.qpos)
        rec.qvel.append(obs.qvel)
        rec.gripper.append(obs.gripper)
        rec.action.append(action)
        for cam, frame in obs.images.items():
            rec.images.setdefault(cam, []).append(frame.rgb)
            if frame.depth is not None:
                rec.depth.setdefault(cam, []).append(frame.depth)


def record_episode(robot: RealScara, leader: LeaderArm, seconds: float, estop: EStop | None = None) -> Recording:
    """Align the follower to the leader, then follow and record for ``seconds`` at the control rate."""
    if seconds <= 0:
        raise ValueError("seconds must be positive")
    start = leader.read()
    first = robot.reset(qpos=np.clip(start[:4], robot.spec.joint_lower, robot.spec.joint_upper),
                        gripper=float(np.clip(start[4], 0.0, robot.spec.gripper_max_opening)))
    rec = Recording()
    follower = _Follower(robot, first)
    stop: list[Any] = [MaxSteps(round(seconds * robot.control_hz), reason="completed")]
    if estop is not None:
        stop.insert(0, When(lambda: estop.triggered, "e-stop"))
    episode = rollout(follower, _LeaderPolicy(leader), stop, [_RecordHook(rec, follower)])
    if episode.stop_reason == "e-stop":
        raise KeyboardInterrupt(estop.reason if estop is not None else "e-stop")
    return rec


def timing_summary(periods: list[float], dt: float) -> dict[str, float]:
    p = np.asarray(periods[1:] if len(periods) > 1 else periods, dtype=np.float64)
    if p.size == 0:
        return {}
    return {"period_mean_ms": float(p.mean() * 1e3), "period_p95_ms": float(np.percentile(p, 95) * 1e3),
            "period_max_ms": float(p.max() * 1e3), "rate_hz": float(1.0 / p.mean()) if p.mean() > 0 else 0.0,
            "late_steps": int(np.sum(p > 1.5 * dt))}


def run_session(cfg: HardwareConfig, out: Path | str, episodes: int, seconds: float, state: int = -1,
                spec: ScaraSpec = DEFAULT_SPEC, clock: Clock | None = None,
                prepare: Callable[[int], None] | None = None, label: Callable[[int], str] | None = None,
                estop: EStop | None = None) -> list[Path]:
    """Record ``episodes`` demonstrations into ``out``; returns the files written.

    ``prepare(i)`` runs before episode ``i`` (the operator sets up the scene); ``label(i)``
    after it returns its outcome ("success", "failure", ...; "" keeps "unlabelled").
    """
    from hardware.factory import make_bus, make_robot

    if cfg.leader is None:
        raise ValueError("the config has no leader bus: teleoperation needs a leader arm")
    if episodes < 1:
        raise ValueError("episodes must be at least 1")
    clock = clock or MonotonicClock()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg.save(out / "hardware_config.json")
    done = list_episodes(out)
    next_index = (max(int(p.stem.split("_")[1]) for p in done) + 1) if done else 0
    written: list[Path] = []
    lead_cal = Calibration.load(cfg.leader.calibration)
    with make_robot(cfg, spec, clock) as robot, \
            LeaderArm(make_bus(cfg.leader, clock, spec, lead_cal), cfg.leader, lead_cal) as leader:
        for i in range(episodes):
            if prepare is not None:
                prepare(i)
            started = _dt.datetime.now().isoformat(timespec="seconds")
            rec = record_episode(robot, leader, seconds, estop)
            outcome = (label(i) if label is not None else "") or "unlabelled"
            attrs = {"sim": False, "state": int(state), "seed": -1, "outcome": outcome,
                     "control_hz": robot.control_hz, "source": "teleop", "dropped_steps": rec.dropped_steps}
            sidecar = {"source": "leader-arm teleoperation", "started": started, "state": int(state),
                       "steps": len(rec), "dropped_steps": rec.dropped_steps,
                       "timing": timing_summary(rec.periods, robot.dt),
                       "workspace_holds": robot.workspace_holds, "overruns": robot.overruns,
                       "hardware_config": cfg.to_dict(),
                       "calibration": {"follower": cfg.follower.calibration, "leader": cfg.leader.calibration}}
            path = write_episode(episode_path(out, next_index + i), rec.episode(robot, attrs, sidecar))
            log.info("wrote %s (%d steps, %d dropped)", path, len(rec), rec.dropped_steps)
            written.append(path)
    return written


def _main(argv: list[str] | None = None) -> int:
    from hardware.factory import is_simulated

    p = argparse.ArgumentParser(prog="python -m hardware.teleop", description=__doc__.split("\n")[0])
    p.add_argument("--config", required=True, help="hardware config JSON (with a leader bus)")
    p.add_argument("--out", required=True, help="episode folder (continues after existing episodes)")
    p.add_argument("--episodes", type=positive_int, default=1)
    p.add_argument("--seconds", type=duration_s, default=20.0, help="length of each episode")
    p.add_argument("--state", type=int, default=-1, choices=range(-1, 6), metavar="{-1..5}",
                   help="occlusion state of the scene (0-5), -1 if none")
    p.add_argument("--no-prompt", action="store_true", help="do not wait for Enter between episodes")
    p.add_argument("--virtual-time", action="store_true", help="simulated devices only: run without waiting")
    p.add_argument("--stop-file", default="", help="creating this file stops the session (e-stop hook)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        cfg = HardwareConfig.load(args.config)
        if args.virtual_time and not is_simulated(cfg):
            raise ValueError("--virtual-time needs a config whose buses and cameras are all simulated")
        if cfg.leader is None:
            raise ValueError("the config has no leader bus: teleoperation needs a leader arm")
        writable_dir(args.out, "--out folder")  # before the arm moves: no demonstration is lost at its end
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    estop = EStop(args.stop_file or None)
    estop.install_signal_handlers()

    def prompt(text: str, on_eof: str | None = None) -> str:
        try:
            return input(text)
        except EOFError:  # no terminal: stop before the next episode, but keep one just recorded
            if on_eof is not None:
                return on_eof
            raise KeyboardInterrupt("no terminal input (stdin closed); pass --no-prompt to record unattended") from None

    def prepare(i: int) -> None:
        prompt(f"Set up the scene for episode {i + 1}/{args.episodes}, hold the leader, press Enter. ")

    def label(i: int) -> str:
        return prompt(f"Outcome of episode {i + 1} (success/failure, Enter to skip): ", on_eof="").strip()

    t = time.perf_counter()
    try:
        paths = run_session(cfg, args.out, args.episodes, args.seconds, args.state,
                            clock=SimClock() if args.virtual_time else None,
                            prepare=None if args.no_prompt else prepare, label=None if args.no_prompt else label,
                            estop=estop)
    except KeyboardInterrupt as exc:
        print(f"stopped ({exc}); the arm's torque is off; the unfinished episode was not saved")
        return 1
    except (HardwareError, ValueError, FileNotFoundError) as exc:
        print(f"error: {type(exc).__name__}: {exc}\nthe arm's torque is off; the unfinished episode was not saved",
              file=sys.stderr)
        return 2
    for path in paths:
        print(path)
    print(f"{len(paths)} episode(s) in {time.perf_counter() - t:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
