"""Keyboard teleoperation in the PyBullet GUI, recording demonstrations in the episode format.

    python -m sim.teleop --state 2 --seed 5 --out data/teleop

Keys (hold to move the tool point; speeds in TeleopConfig):

    ←/→  or  A/D   tool left / right (base y)      ↑/↓  or  W/S   tool forward / back (base x)
    R / F          tool up / down                  Q / E          turn the gripper left / right
    G              close / open the gripper (toggle)
    ENTER          finish the episode and save it  BACKSPACE      discard it and restart
    N              save and start the next seed    ESC            quit

The world judges each episode as it does for every method; the outcome is stored with it.
Episodes go to ``--out`` as ``episode_{n}.hdf5`` (successes) or ``failed/`` like collected ones.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from robot.episodes import list_episodes, write_episode
from robot.files import writable_dir
from robot.interface import make_action
from robot.kinematics import ScaraKinematics, wrap_angle
from robot.seeds import seed_arg
from robot.validate import check_fields, image_size, seconds_or_zero

log = logging.getLogger(__name__)

# PyBullet's key codes (pybullet.B3G_* and ord() of letters); kept here to stay importable without a GUI.
KEY_LEFT, KEY_RIGHT, KEY_UP, KEY_DOWN = 65295, 65296, 65297, 65298
KEY_RETURN, KEY_BACKSPACE, KEY_ESCAPE = 65309, 65305, 27
KEY_IS_DOWN, KEY_WAS_TRIGGERED = 1, 2


@dataclass(frozen=True)
class TeleopConfig:
    linear_speed: float = 0.08  # m/s of the tool point while a key is held
    yaw_speed: float = 1.2  # rad/s
    gripper_open: float = 0.026  # opening (m) when "open"

    def __post_init__(self) -> None:
        check_fields(self)
        if self.linear_speed <= 0 or self.yaw_speed <= 0 or self.gripper_open <= 0:
            raise ValueError("speeds and opening must be positive")


class KeyboardTeleop:
    """Turns keyboard events into tool-point targets and then 5-D joint actions (closed-form IK)."""

    BINDINGS: ClassVar[dict[int, tuple[int, int]]] = {
        KEY_UP: (0, +1), ord("w"): (0, +1), KEY_DOWN: (0, -1), ord("s"): (0, -1),
        KEY_LEFT: (1, +1), ord("a"): (1, +1), KEY_RIGHT: (1, -1), ord("d"): (1, -1),
        ord("r"): (2, +1), ord("f"): (2, -1), ord("q"): (3, +1), ord("e"): (3, -1),
    }

    def __init__(self, kin: ScaraKinematics, dt: float, config: TeleopConfig = TeleopConfig()) -> None:
        self.kin = kin
        self.dt = dt
        self.config = config
        self.target: np.ndarray | None = None  # x, y, z, yaw
        self.q: np.ndarray | None = None
        self.closed = False
        self.command: str | None = None  # "save", "discard", "next", "quit"

    def start(self, qpos: np.ndarray) -> None:
        pose = self.kin.fk(qpos, check_limits=False)
        self.target = np.array([pose[0], pose[1], pose[2], pose[5]])
        self.q = np.asarray(qpos, dtype=float).copy()
        self.closed = False
        self.command = None

    def step(self, events: dict[int, int]) -> np.ndarray:
        """Apply one control period of key events; return the action (joints from IK, gripper)."""
        if self.target is None or self.q is None:
            raise RuntimeError("call start() first")
        velocity = np.zeros(4)
        for key, state in events.items():
            if key in self.BINDINGS and state & KEY_IS_DOWN:
                axis, sign = self.BINDINGS[key]
                velocity[axis] += sign
        triggered = {k for k, s in events.items() if s & KEY_WAS_TRIGGERED}
        if ord("g") in triggered:
            self.closed = not self.closed
        for key, cmd in ((KEY_RETURN, "save"), (KEY_BACKSPACE, "discard"), (ord("n"), "next"), (KEY_ESCAPE, "quit")):
            if key in triggered:
                self.command = cmd
        step = velocity * self.dt * np.array([self.config.linear_speed] * 3 + [self.config.yaw_speed])
        candidate = self.target + step
        candidate[3] = wrap_angle(candidate[3])
        sols = self.kin.ik(*candidate)
        if sols:  # out-of-reach motions are ignored; the tool stays where it was
            self.target = candidate
            self.q = min(sols, key=lambda q: float(np.abs(wrap_angle(q - self.q)).sum()))
        opening = 0.0 if self.closed else self.config.gripper_open
        return make_action(self.q, opening)


class _KeyPolicy:
    """The keyboard as a policy: each step's action from the key events of that control period."""

    def __init__(self, teleop: KeyboardTeleop, events: Callable[[], dict[int, int]]) -> None:
        self.teleop, self.events = teleop, events

    def reset(self) -> None:
        pass

    def act(self, obs: Any) -> np.ndarray:
        return self.teleop.step(self.events())


def run_teleop_episode(world: Any, state: int, seed: int, teleop: KeyboardTeleop,
                       events: Callable[[], dict[int, int]], max_steps: int | None = None,
                       follow_through_s: float = 0.5) -> tuple[str, Any, Any]:
    """Drive one episode from ``events()`` until a save/discard/quit key or the judge ends it.

    After the judge's verdict, recording goes on for ``follow_through_s`` (the operator's
    retreat, as in scripted demonstrations; see :class:`sim.collect.CollectConfig`) unless a key
    ends it first. Returns (command, episode or None, outcome). The episode holds every step driven.
    """
    from robot.rollout import MaxSteps, When, rollout
    from sim.episode import MAX_STEPS, FollowThrough, demonstration_outcome
    from sim.recording import EpisodeRecorder

    obs = world.reset(seed=seed, state=state)
    teleop.start(obs.qpos)
    rec = EpisodeRecorder(teleop.kin, tuple(world.camera_names), world=world)
    stop = [When(lambda: teleop.command is not None, "key"), FollowThrough(world, follow_through_s),
            MaxSteps(max_steps if max_steps is not None else MAX_STEPS)]
    rollout(world, _KeyPolicy(teleop, events), stop, [rec])
    outcome = world.outcome()
    command = teleop.command or ("save" if world.done else "timeout")
    if command in ("discard", "quit") or len(rec) == 0:
        return command, None, outcome
    category = demonstration_outcome(outcome)
    attrs = {"sim": True, "state": state, "seed": seed, "outcome": category, "source": "keyboard_teleop",
             "control_hz": world.control_hz, "done_step": rec.verdict_step if rec.verdict_step is not None else len(rec),
             "after_verdict": "; ".join(outcome.after_verdict)}
    sidecar = {"state": state, "seed": seed, "source": "keyboard_teleop", "outcome": outcome.to_dict(),
               "sim_config": dataclasses.asdict(world.config), "scene": world.scene_description()}
    return command, rec.episode(attrs, sidecar), outcome


def save_teleop_episode(out: Path, episode: Any) -> Path:
    """Successes become the next ``episode_{n}``; other outcomes go to ``failed/``."""
    out.mkdir(parents=True, exist_ok=True)
    if episode.attrs["outcome"] == "success":
        n = len(list_episodes(out))
        return write_episode(out / f"episode_{n}.hdf5", episode)
    failed = out / "failed"
    k = len(list(failed.glob("teleop_*.hdf5"))) if failed.exists() else 0
    return write_episode(failed / f"teleop_{k}.hdf5", episode)


def main(argv: list[str] | None = None) -> int:
    from sim.config import SimConfig
    from sim.world import StrawberryWorld

    p = argparse.ArgumentParser(prog="python -m sim.teleop", description=__doc__.split("\n")[0])
    p.add_argument("--state", type=int, default=1, choices=range(6), metavar="{0..5}")
    p.add_argument("--seed", type=seed_arg, default=0)
    p.add_argument("--out", default="data/teleop")
    p.add_argument("--image-size", type=image_size, default=None, help="WxH of the recorded camera images")
    p.add_argument("--follow-through", type=seconds_or_zero, default=0.5,
                   help="seconds still recorded after the judge's verdict: your retreat (default 0.5)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO)
    changes: dict[str, Any] = {"gui": True}
    if args.image_size:
        w, h = args.image_size
        changes.update(image_width=w, image_height=h)
    try:
        writable_dir(args.out, "--out folder")  # before the session: no demonstration is lost at its end
    except ValueError as exc:
        p.error(str(exc))
    try:
        cfg = dataclasses.replace(SimConfig(), **changes)
        world = StrawberryWorld(cfg)
    except Exception as exc:  # noqa: BLE001 - no display, bad size: say so plainly
        print(f"error: cannot open the PyBullet GUI ({exc}); teleoperation needs a display", file=sys.stderr)
        return 2
    out = Path(args.out)
    seed = args.seed
    with world:
        teleop = KeyboardTeleop(ScaraKinematics(world.spec), world.dt)
        print(__doc__)
        while True:
            command, episode, outcome = run_teleop_episode(world, args.state, seed, teleop,
                                                           world.client.getKeyboardEvents,
                                                           follow_through_s=args.follow_through)
            if command == "quit":
                break
            if episode is not None and command in ("save", "next", "timeout"):
                path = save_teleop_episode(out, episode)
                print(json.dumps({"saved": str(path), "outcome": outcome.category, "steps": episode.length}))
            if command in ("next", "save", "timeout"):
                seed += 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
