"""Demonstrations: the scripted expert, collection with resumption, keyboard teleoperation."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from robot.episodes import list_episodes, read_episode
from sim.collect import CollectConfig, collect

ROOT = Path(__file__).resolve().parents[1]


def _run_expert(state: int, seed: int, size=(64, 48)):
    from sim.config import SimConfig
    from sim.expert import ScriptedExpert
    from sim.world import StrawberryWorld

    with StrawberryWorld(SimConfig(image_width=size[0], image_height=size[1])) as w:
        obs = w.reset(seed=seed, state=state)
        expert = ScriptedExpert(w.privileged, w.spec, seed=seed, control_hz=w.control_hz)
        while not w.done:
            w.act(expert.act(obs))
            obs = w.observe()
        return w.outcome(), expert.info


@pytest.mark.parametrize("state", [0, 1, 2, 3, 4, 5])
def test_expert_picks_every_state(state):
    outcome, info = _run_expert(state, seed=1)
    assert outcome.category == "success", (outcome.reason, info)


@pytest.mark.slow
@pytest.mark.parametrize("state", [0, 1, 2, 3, 4, 5])
def test_expert_picks_more_seeds(state):
    results = [_run_expert(state, seed)[0].category for seed in range(2, 7)]
    assert results.count("success") >= 4, results


def test_expert_demonstrations_vary():
    from sim.config import SimConfig
    from sim.expert import ScriptedExpert
    from sim.world import StrawberryWorld

    headings = set()
    with StrawberryWorld(SimConfig(image_width=32, image_height=24)) as w:
        for seed in range(4):
            w.reset(seed=seed, state=0)
            expert = ScriptedExpert(w.privileged, w.spec, seed=seed, control_hz=w.control_hz)
            expert.act(w.observe())
            headings.add(round(expert.info["heading"], 3))
    assert len(headings) >= 3, headings


def test_collect_writes_balanced_act_episodes(tmp_path):
    cfg = CollectConfig(states=(0, 5), episodes=3, out=str(tmp_path / "demos"), workers=1,
                        image_width=32, image_height=24)
    summary = collect(cfg, progress=False)
    files = list_episodes(tmp_path / "demos")
    assert [p.name for p in files] == ["episode_0.hdf5", "episode_1.hdf5", "episode_2.hdf5"]
    states = sorted(read_episode(p, load_images=False).attrs["state"] for p in files)
    assert states == [0, 0, 5] and summary["successes"] == {0: 2, 5: 1}
    ep = read_episode(files[0])
    assert ep.images["wrist_up"].shape[1:] == (24, 32, 3) and ep.attrs["outcome"] == "success"
    assert ep.sidecar["scene"]["scene"]["state"] == ep.attrs["state"]  # enough to rebuild the scene
    # A rerun finds everything done and adds nothing.
    again = collect(cfg, progress=False)
    assert again["new_episodes"] == 0 and len(list_episodes(tmp_path / "demos")) == 3


def test_collect_rejects_other_settings(tmp_path):
    out = tmp_path / "d"
    collect(CollectConfig(states=(0,), episodes=1, out=str(out), workers=1, image_width=32, image_height=24),
            progress=False)
    with pytest.raises(ValueError, match="other settings"):
        collect(CollectConfig(states=(0,), episodes=1, out=str(out), workers=1, image_width=64, image_height=48),
                progress=False)
    with pytest.raises(ValueError):
        CollectConfig(states=(1,), episodes=0)


def test_collect_records_the_pull_and_the_follow_through(tmp_path):
    """The record holds the pull (the judge's retention comes after the berry is off), then goes on
    past the verdict for the follow-through, still holding the berry."""
    from robot.model import ScaraSpec

    def one(out: str, follow: float):
        collect(CollectConfig(states=(1,), episodes=1, out=str(tmp_path / out), workers=1, image_width=32,
                              image_height=24, follow_through_s=follow), progress=False)
        return read_episode(list_episodes(tmp_path / out)[0], load_images=False)

    short, full = one("short", 0.0), one("full", 1.0)
    done = full.attrs["done_step"]
    assert short.length == short.attrs["done_step"] == done  # same seed: the same episode up to the verdict
    np.testing.assert_allclose(full.action[:done], short.action)
    assert full.attrs["outcome"] == "success" and full.length == done + 30 and not full.attrs["after_verdict"]
    closed = int(np.argmax(short.action[:, 4] <= 0.001))
    assert 0 < closed < done
    assert short.action[closed, 2] - short.action[closed:, 2].min() > 0.04  # the pull's 5 cm quill drop (j3)
    after = full.action[done:]
    assert np.all(after[:, 4] <= 0.001)  # still holding
    spec = ScaraSpec()
    assert after[:, 2].min() >= spec.joints[2].lower
    with pytest.raises(ValueError, match="follow_through_s"):
        CollectConfig(follow_through_s=-1.0)
    with pytest.raises(ValueError, match="follow_through_s"):  # the same folder, other settings
        collect(CollectConfig(states=(1,), episodes=1, out=str(tmp_path / "short"), workers=1, image_width=32,
                              image_height=24, follow_through_s=1.0), progress=False)


def test_collection_rejects_a_follow_through_that_drops_the_berry(tmp_path, monkeypatch):
    """An expert that opens its jaws once the judge has said success: the attempt is a failure."""
    from sim import expert as expert_mod
    from sim.collect import run_attempt

    act = expert_mod.ScriptedExpert.act

    def opens_after_the_verdict(self, obs):
        a = np.array(act(self, obs), dtype=float)
        if self.priv._w.done:
            a[4] = 0.03
        return a

    monkeypatch.setattr(expert_mod.ScriptedExpert, "act", opens_after_the_verdict)
    cfg = CollectConfig(states=(0,), episodes=1, out=str(tmp_path), workers=1, image_width=32, image_height=24,
                        follow_through_s=1.0)
    res = run_attempt(cfg, 0, 0)
    assert not res["success"] and res["outcome"] == "trajectory_error"
    assert any("left the jaws" in e or "dropped" in e for e in res["after_verdict"]), res


def test_collection_killed_and_resumed(tmp_path):
    out = tmp_path / "demos"
    cmd = [sys.executable, "-m", "sim.collect", "--states", "0", "--episodes", "3", "--out", str(out),
           "--workers", "1", "--image-size", "32x24"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    deadline = time.time() + 300  # generous: a loaded machine may take long for the first episode
    while time.time() < deadline and not list(out.glob("episode_*.hdf5")):
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)  # mid-way: one episode done, the next one in progress
    proc.wait()
    assert 1 <= len(list(out.glob("episode_*.hdf5"))) < 3
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr
    files = list_episodes(out)
    assert len(files) == 3 and not (out / ".pending").exists()
    attempts = [read_episode(p).attrs["attempt"] for p in files]  # complete, readable
    assert len(set(attempts)) == 3, attempts  # no duplicates
    assert json.loads((out / "collect_summary.json").read_text())["episodes"] == 3


def test_keyboard_teleop_records_a_readable_episode(tmp_path):
    from robot.kinematics import ScaraKinematics
    from sim.config import SimConfig
    from sim.teleop import (
        KEY_IS_DOWN,
        KEY_RETURN,
        KEY_WAS_TRIGGERED,
        KeyboardTeleop,
        run_teleop_episode,
        save_teleop_episode,
    )
    from sim.world import StrawberryWorld

    script = [{ord("w"): KEY_IS_DOWN}] * 10 + [{ord("r"): KEY_IS_DOWN}] * 5 + [{ord("g"): KEY_WAS_TRIGGERED}] \
        + [{}] * 3 + [{KEY_RETURN: KEY_WAS_TRIGGERED}]
    events = iter(script)
    with StrawberryWorld(SimConfig(image_width=32, image_height=24)) as w:
        teleop = KeyboardTeleop(ScaraKinematics(w.spec), w.dt)
        start_x = None

        def next_events():
            return next(events)

        command, episode, _ = run_teleop_episode(w, 0, 3, teleop, next_events)
        start_x = episode.end_pose[0, 0]
    assert command == "save" and episode.length == len(script)  # the step that pressed ENTER is kept
    assert episode.end_pose[-1, 0] > start_x + 0.01  # W moved the tool forward
    assert episode.action[-1, 4] == 0.0  # G closed the gripper
    path = save_teleop_episode(tmp_path, episode)
    back = read_episode(path)
    assert back.attrs["source"] == "keyboard_teleop" and np.allclose(back.action, episode.action)


def test_expert_tries_again_after_a_miss():
    """Hold the berry away from the closing jaws: the pull comes back empty, so the expert opens,
    backs off and picks it on a new try."""
    import math

    from sim.config import SimConfig
    from sim.expert import ScriptedExpert
    from sim.world import StrawberryWorld

    with StrawberryWorld(SimConfig(cameras=())) as w:
        obs = w.reset(seed=1, state=0)
        expert = ScriptedExpert(w.privileged, w.spec, seed=1, control_hz=w.control_hz)
        pushing = pushed = False
        while not w.done:
            w.act(expert.act(obs))
            obs = w.observe()
            seg = expert._segments[0] if expert._segments else None
            if not pushed and seg is not None and seg.kind == "grip" and seg.grip == 0.0:
                yaw = expert.info["heading"]  # push the berry on ahead of the jaws while they close
                w.privileged.push_berry(w.privileged.target_index, [1.2 * math.cos(yaw), 1.2 * math.sin(yaw), 0.0])
                pushing = pushed = True
            elif pushing and expert.info.get("regrasps"):
                w.privileged.push_berry(w.privileged.target_index, None)
                pushing = False
        outcome = w.outcome()
    assert pushed, outcome.reason
    assert expert.info.get("regrasps", 0) >= 1, outcome.reason
    assert outcome.category == "success", outcome.reason


def _expert_run(state: int, seed: int, miss_probability: float = 0.0, steps: int | None = None, **config):
    from sim.config import SimConfig
    from sim.expert import ExpertConfig, ScriptedExpert
    from sim.world import StrawberryWorld

    actions = []
    with StrawberryWorld(SimConfig(cameras=())) as w:
        obs = w.reset(seed=seed, state=state)
        expert = ScriptedExpert(w.privileged, w.spec, seed=seed, control_hz=w.control_hz,
                                config=ExpertConfig(miss_probability=miss_probability, **config))
        while not w.done and (steps is None or len(actions) < steps):
            actions.append(expert.act(obs))
            w.act(actions[-1])
            obs = w.observe()
        return w.outcome(), expert.info, np.array(actions)


def test_recovery_demonstration_misses_first_then_picks():
    """A deliberate near-miss closes on air beside the stub; the expert opens, backs off and picks,
    and ``recovery_start`` marks the first action of the recovery (the jaws open from there)."""
    outcome, info, actions = _expert_run(state=2, seed=27000, miss_probability=1.0)
    assert outcome.category == "success", (outcome.reason, info)
    assert 0.012 <= np.linalg.norm(info["deliberate_miss"]) <= 0.022
    start = info["recovery_start"]
    assert info["regrasps"] >= 1 and 0 < start < len(actions)
    assert actions[start - 1, 4] < 0.002 and actions[start - 1 - 5:start, 4].max() < 0.002  # shut, still
    assert actions[start + 9, 4] > actions[start - 1, 4] + 0.005  # opening


def test_no_miss_leaves_the_demonstration_unchanged():
    """The near-miss draws from its own seed stream: with probability 0 an episode is the default one."""
    _, info_default, a_default = _expert_run(state=1, seed=5, miss_probability=0.0, steps=90)
    from sim.expert import ExpertConfig

    assert ExpertConfig().miss_probability == 0.0 and "deliberate_miss" not in info_default
    _, info_miss, a_miss = _expert_run(state=1, seed=5, miss_probability=1.0, steps=90)
    assert info_miss["heading"] == info_default["heading"]  # same plan; only the aim differs
    assert not np.allclose(a_default, a_miss)


def test_collect_records_train_start_for_recovery_demos(tmp_path):
    cfg = CollectConfig(states=(2,), episodes=1, out=str(tmp_path / "rec"), workers=1, seed_base=7000,
                        image_width=32, image_height=24, miss_probability=1.0)
    summary = collect(cfg, progress=False)
    assert summary["episodes"] == 1
    ep = read_episode(list_episodes(tmp_path / "rec")[0], load_images=False)
    assert 0 < ep.attrs["train_start"] < ep.length
    assert ep.attrs["train_start"] == ep.sidecar["expert"]["recovery_start"]
    with pytest.raises(ValueError, match="miss_probability"):
        collect(CollectConfig(states=(2,), episodes=1, out=str(tmp_path / "rec"), workers=1, seed_base=7000,
                              image_width=32, image_height=24, miss_probability=0.5), progress=False)


def test_expert_avoids_dragging_the_hanging_leaf():
    """State 4, development seed 40473: with leaf pushes weighted like near passes (the old expert),
    the fingers push the hanging blade, which drags the stub until the berry tears off and drops;
    weighting pushes into a blade higher picks it."""
    old, _, _ = _expert_run(state=4, seed=40473, leaf_push_weight=0.5)
    assert old.category == "trajectory_error" and "dropped" in old.reason
    new, info, _ = _expert_run(state=4, seed=40473)
    assert new.category == "success", (new.reason, info)
