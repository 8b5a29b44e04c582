"""Judged outcomes: every category from a scripted action sequence, plus the judge's own rules."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sim.config import SimConfig
from sim.judge import OUTCOMES, EpisodeOutcome, Judge, JudgeConfig, StepFacts
from sim.layouts import build_scene
from sim.scripting import ToolMover, heading_to
from sim.world import StrawberryWorld


@pytest.fixture(scope="module")
def world():
    w = StrawberryWorld(SimConfig(cameras=()))
    yield w
    w.close()


def pick(w: StrawberryWorld, index: int, grasp_offset: float = 0.002) -> None:
    """Approach berry ``index``'s picking point straight from its front, close, pull down and back."""
    pv = w.privileged
    pp = pv.berries()[index].picking_point
    yaw = heading_to(pp)
    d = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    mover = ToolMover(w, w.kin, w.observe().qpos)
    if mover.move(pp - 0.06 * d, yaw, 0.04):
        return
    if mover.move(pp + grasp_offset * d, yaw, 0.04):
        return
    if mover.move(pp + grasp_offset * d, yaw, 0.0, hold=15):
        return
    if mover.move(pp - 0.05 * d + np.array([0.0, 0.0, -0.04]), yaw, 0.0, step=0.003):
        return
    mover.move(mover.tcp, yaw, 0.0, hold=30)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_success_state0(world, seed):
    world.reset(seed=seed, state=0)
    pick(world, world.privileged.target_index)
    out = world.outcome()
    assert world.done and out.category == "success", out
    assert out.detached == (0,) and 0 < out.time_s < 5 and not out.bruised
    assert out.collisions == {"gutter": 0, "table": 0}
    tgt = world.privileged.target()
    assert tgt.held and not tgt.attached


def _with_extra_berry(world: StrawberryWorld, seed: int, du: float, dv: float, radius: float | None = None):
    """State 0's scene plus a copy of the target moved (du, dv) in the approach frame (no leaves)."""
    scene = build_scene(0, seed, world.config, world.kin)
    t = scene.berries[0]
    h = heading_to(np.asarray(t.stem[-1]))
    off = np.array([du * math.cos(h) - dv * math.sin(h), du * math.sin(h) + dv * math.cos(h), 0.0])
    size = {} if radius is None else {"radius": radius, "height": 2.2 * radius}
    t2 = dataclasses.replace(t, **size)
    other = dataclasses.replace(t2, stem=tuple(tuple(np.asarray(p) + off) for p in t.stem), ripe=False,
                                color=(0.9, 0.92, 0.75, 1.0), role="extra")
    return dataclasses.replace(scene, berries=(t2, other), leaves=())


def test_misidentified(world):
    world.reset(scene=_with_extra_berry(world, 0, 0.0, 0.08))
    pick(world, 1)
    out = world.outcome()
    assert out.category == "misidentified" and out.detached == (1,), out


def test_multi_pick(world):
    # a second berry directly in front of the target at the same height: both stubs end up in the jaws
    world.reset(scene=_with_extra_berry(world, 1, -0.027, 0.0, radius=0.0125))
    pick(world, 0, grasp_offset=-0.008)
    out = world.outcome()
    assert out.category == "multi_pick" and set(out.detached) == {0, 1}, out


def test_trajectory_error_on_timeout():
    with StrawberryWorld(SimConfig(cameras=(), timeout_s=1.0)) as w:
        obs = w.reset(seed=0, state=2)
        steps = 0
        while not w.done:
            w.act(np.append(obs.qpos, 0.04))
            steps += 1
        out = w.outcome()
        assert out.category == "trajectory_error" and "timeout" in out.reason and steps == 30
        assert abs(out.time_s - 1.0) < 1e-6 and out.detached == ()


def test_trajectory_error_when_target_dropped(world):
    world.reset(seed=0, state=0)
    world.privileged.push_berry(0, np.array([0.0, 0.0, -8.0]))  # rip it off without a grasp
    q = world.observe().qpos
    while not world.done:
        world.act(np.append(q, 0.04))
        world.privileged.push_berry(0, None)
    out = world.outcome()
    assert out.category == "trajectory_error" and "target" in out.reason and out.detached == (0,)


def test_bruise_when_squeezing_the_fruit(world):
    world.reset(seed=0, state=0)
    tgt = world.privileged.target()
    yaw = heading_to(tgt.picking_point)
    d = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    mover = ToolMover(world, world.kin, world.observe().qpos)
    mover.move(tgt.position - 0.06 * d, yaw, 0.04)
    mover.move(tgt.position, yaw, 0.04)
    mover.move(tgt.position, yaw, 0.0, hold=20)
    out = world.outcome()
    assert out.peak_target_force_n > world.config.bruise_force_n and out.bruised, out


def test_gutter_collisions_are_counted(world):
    obs = world.reset(seed=0, state=0)
    tgt = world.privileged.target().picking_point
    side = -1.0 if tgt[1] > 0 else 1.0
    mover = ToolMover(world, world.kin, obs.qpos)
    z = 0.41
    mover.move(np.array([0.40, side * 0.15, z]), 0.0, 0.04, step=0.01)
    goal = np.array([0.62, side * 0.15, z])
    mover.move(goal, heading_to(goal), 0.04, step=0.004, hold=10)
    mover.move(np.array([0.50, side * 0.15, z]), heading_to(goal), 0.04, step=0.01)
    out = world.outcome()
    assert out.collisions["gutter"] >= 1 and out.collisions["table"] == 0, out
    assert out.detached == ()


def _judge(**kw):
    return Judge(target=0, config=JudgeConfig(timeout_s=5.0, retention_s=1.0, multi_pick_window_s=0.5, **kw))


def _facts(t, grasped=(), in_gripper=None, dropped=False, gap=None):
    g = frozenset(grasped)
    return StepFacts(time_s=t, grasped=g, in_gripper=g if in_gripper is None else frozenset(in_gripper),
                     target_dropped=dropped, tool_clearance_m=gap)


def test_judge_whole_cycle_waits_for_the_withdrawal():
    j = _judge()
    j.record_detach(0, 1.0)
    j.update(_facts(1.0, {0}, gap=0.0))
    j.update(_facts(2.0, {0}, gap=0.005))  # held through the retention, the arm still in the plant
    assert not j.done and j.pending and j.withdrawing
    j.update(_facts(2.5, {0}, gap=0.019))
    assert not j.done
    j.update(_facts(2.8, {0}, gap=0.021))
    out = j.outcome()
    assert out.category == "success" and out.time_s == 2.8 and out.withdrawn_time_s == 2.8 and out.pick_time_s == 1.0
    assert (out.retention_category, out.retention_time_s) == ("success", 2.0) and "withdrawn" in out.reason
    j = _judge()  # clear at the retention's end: the verdict comes then, as before the whole cycle
    j.record_detach(0, 1.0)
    j.update(_facts(2.0, {0}, gap=0.03))
    assert j.done and j.outcome().category == "success" and j.outcome().time_s == 2.0


@pytest.mark.parametrize("event", ["collateral", "along", "dropped", "left the jaws", "cap"])
def test_judge_whole_cycle_failures_after_the_retention(event):
    j = _judge(withdraw_cap_s=2.0)
    j.record_detach(0, 1.0)
    j.update(_facts(2.0, {0}, gap=0.0))
    assert j.outcome().retention_category == "success" and not j.done
    if event == "collateral":
        j.record_detach(2, 2.4)
        j.update(_facts(2.4, {0}, gap=0.0))
        want = ("trajectory_error", "collateral on the retreat: berry 2 knocked off")
    elif event == "along":
        j.record_detach(2, 2.4)
        j.update(_facts(2.4, {0}, in_gripper={0, 2}, gap=0.0))
        want = ("multi_pick", "target and berry 2 picked together on the retreat")
    elif event == "dropped":
        j.update(_facts(2.4, (), dropped=True, gap=0.01))
        want = ("trajectory_error", "dropped on the withdrawal")
    elif event == "left the jaws":
        j.update(_facts(2.4, (), gap=0.05))  # clear, but the berry is no longer in the closed jaws
        want = ("trajectory_error", "dropped on the withdrawal")
    else:
        j.update(_facts(3.9, {0}, gap=0.01))
        assert not j.done
        j.update(_facts(4.0, {0}, gap=0.01))  # timeout_s (5 s) would not end it either: the cap does
        want = ("trajectory_error", j.outcome().reason)
        assert j.outcome().reason.startswith("not withdrawn") and "1.0 cm" in j.outcome().reason
    out = j.outcome()
    assert j.done and (out.category, out.reason) == want, out
    assert out.retention_category == "success" and out.legacy_category == "success"


def test_judge_without_a_clearance_measurement_ends_the_cycle_at_the_retention():
    j = _judge()
    j.record_detach(0, 1.0)
    j.update(_facts(2.0, {0}))
    out = j.outcome()
    assert j.done and out.category == "success" and out.withdrawn_time_s is None and out.clearance_m is None
    j = _judge()  # a failure within the retention is also the retention verdict
    j.record_detach(0, 1.0)
    j.update(_facts(1.0, {0}))
    j.update(_facts(1.2, (), dropped=True))
    assert (j.outcome().retention_category, j.outcome().retention_reason) == ("trajectory_error", "dropped on retreat")


def test_judge_success_needs_the_retention():
    j = _judge()
    j.record_detach(0, 1.0)
    j.update(_facts(1.0, {0}))
    assert not j.done and j.pending and j.outcome().legacy_category == "success"  # the old judge: done here
    j.update(_facts(1.5, {0}))
    assert not j.done
    j.update(_facts(2.0, {0}))
    out = j.outcome()
    assert out.category == "success" and j.done and out.time_s == 2.0 and out.pick_time_s == 1.0 and out.grasped
    assert out.clean and out.collateral == ()


def test_judge_loose_hold_without_closed_jaws_is_not_success():
    j = _judge()
    j.record_detach(0, 1.0)
    for t in (1.0, 1.5, 2.0):
        j.update(_facts(t, grasped=(), in_gripper={0}))  # touching, but the jaws never closed on it
    out = j.outcome()
    assert out.category == "trajectory_error" and "never closed" in out.reason
    assert out.legacy_category == "success"


def test_judge_target_lost_during_the_retention_is_dropped_on_retreat():
    j = _judge()
    j.record_detach(0, 1.0)
    j.update(_facts(1.0, {0}))
    j.update(_facts(1.5, ()))
    j.update(_facts(2.0, ()))
    assert j.outcome().category == "trajectory_error" and j.outcome().reason == "dropped on retreat"
    j = _judge()  # lands on the table: decided at once
    j.record_detach(0, 1.0)
    j.update(_facts(1.0, {0}))
    j.update(_facts(1.2, (), dropped=True))
    assert j.done and j.outcome().reason == "dropped on retreat" and j.outcome().time_s == 1.2


def test_judge_neighbour_detaching_during_the_retention_is_collateral():
    j = _judge()
    j.record_detach(0, 1.0)
    j.update(_facts(1.0, {0}))
    j.record_detach(2, 1.6)  # knocked off while retreating, never in the gripper
    j.update(_facts(1.6, {0}))
    j.update(_facts(2.0, {0}))
    out = j.outcome()
    assert out.category == "trajectory_error" and out.reason.startswith("collateral") and out.collateral == (2,)
    assert out.legacy_category == "success"  # the old judge had stopped looking


def test_judge_neighbour_knocked_off_before_the_pick_is_not_multi_pick():
    j = _judge()
    j.record_detach(1, 0.5)
    j.update(_facts(0.5))
    j.record_detach(0, 0.9)  # the target picked 0.4 s later, inside the old multi-pick window
    j.update(_facts(0.9, {0}))
    j.update(_facts(1.9, {0}))
    out = j.outcome()
    assert out.category == "trajectory_error" and out.collateral == (1,) and "collateral" in out.reason
    assert out.legacy_category == "multi_pick"


def test_judge_multi_pick_and_misidentified():
    j = _judge()  # both in the gripper: a multi-pick
    j.record_detach(0, 1.0)
    j.record_detach(1, 1.1)
    for t in (1.1, 2.0):
        j.update(_facts(t, {0}, in_gripper={0, 1}))
    assert j.outcome().category == "multi_pick" and j.outcome().collateral == ()
    j = _judge()  # another berry picked, the target still on its plant
    j.record_detach(1, 1.0)
    for t in (1.0, 1.5):
        j.update(_facts(t, {1}))
    assert not j.done
    j.update(_facts(2.0, {1}))
    assert j.outcome().category == "misidentified"
    j = _judge()  # another berry knocked off alone
    j.record_detach(2, 1.0)
    j.update(_facts(2.0))
    assert j.outcome().category == "trajectory_error" and j.outcome().collateral == (2,)


def test_judge_keeps_watching_after_the_verdict_and_timeout_waits_for_the_retention():
    j = _judge()
    j.record_detach(0, 4.5)
    j.update(_facts(4.5, {0}))
    j.update(_facts(5.0, {0}))
    assert not j.done  # the timeout does not cut the retention short
    j.update(_facts(5.5, {0}))
    assert j.outcome().category == "success" and j.outcome().clean
    j.record_detach(3, 5.8)
    j.update(_facts(5.8, {0}))
    j.update(_facts(6.0, ()))
    out = j.outcome()
    assert out.category == "success" and not out.clean and len(out.after_verdict) == 2
    assert "berry 3" in out.after_verdict[0] and "left the jaws" in out.after_verdict[1]
    j = _judge()
    j.update(_facts(5.0))
    assert j.outcome().category == "trajectory_error" and "timeout" in j.outcome().reason


def test_judge_counts_contacts_and_force():
    j = _judge()
    j.record_contacts({"gutter": True, "table": False})
    j.record_contacts({"gutter": True, "table": False})
    j.record_contacts({"gutter": False, "table": False})
    j.record_contacts({"gutter": True, "table": False})
    j.record_force(5.0)
    out = j.outcome()
    assert out.collisions == {"gutter": 2, "table": 0} and out.bruised and not out.done
    d = out.to_dict()
    assert d["category"] in OUTCOMES and isinstance(d["detached"], list)
    with pytest.raises(ValueError):
        EpisodeOutcome(category="great", done=True, time_s=0, detached=(), peak_target_force_n=0, bruised=False)
    with pytest.raises(ValueError):
        JudgeConfig(retention_s=0.2, multi_pick_window_s=0.5)


# ---- the strict judge in the simulated world --------------------------------------------------

class _Adjusted:
    """The scripted expert with its gripper command changed by ``grip(world, action) -> opening``."""

    def __init__(self, world, seed, grip):
        from sim.expert import ScriptedExpert

        self.world, self.grip = world, grip
        self.inner = ScriptedExpert(world.privileged, world.spec, seed=seed, control_hz=world.control_hz)

    def reset(self):
        self.inner.reset()

    @property
    def done(self):
        return self.inner.done

    def act(self, obs):
        a = np.array(self.inner.act(obs), dtype=float)
        a[4] = self.grip(self.world, a)
        return a


def _expert_episode(world, state, seed, grip=None, hooks=()):
    from sim.episode import run_judged_episode

    world.reset(seed=seed, state=state)
    if grip is None:
        from sim.expert import ScriptedExpert

        policy = ScriptedExpert(world.privileged, world.spec, seed=seed, control_hz=world.control_hz)
    else:
        policy = _Adjusted(world, seed, grip)
    record, _ = run_judged_episode(world, policy, state, seed, hooks=hooks, reset=False, diagnostics=False)
    return record


@pytest.mark.parametrize("seed", [5, 9])
def test_jaws_never_closed_pull_is_not_success(world, seed):
    """State 0 with the jaws held at 12 mm (the stub is 5.6 mm): the pull tears the berry off and the
    old judge called it a success on these seeds; the strict judge does not."""
    rec = _expert_episode(world, 0, seed, grip=lambda w, a: max(a[4], 0.012))
    out = rec["outcome"]
    assert out["detached"] == [0] and not out["grasped"]
    assert rec["category"] == "trajectory_error" and out["legacy_category"] == "success", rec


def test_clean_expert_pick_is_success(world):
    rec = _expert_episode(world, 0, 0)
    out = rec["outcome"]
    assert rec["category"] == "success" and out["grasped"] and out["collateral"] == [] and out["after_verdict"] == []
    assert out["time_s"] >= out["pick_time_s"] + world.config.retention_s - 1e-6


def test_target_opened_on_the_retreat_is_dropped_on_retreat(world):
    """The jaws open 0.2 s after the target came off: the berry falls during the retention."""
    def grip(w, a):
        t = w.outcome().pick_time_s
        return 0.03 if t is not None and w.time > t + 0.2 else a[4]

    rec = _expert_episode(world, 0, 0, grip=grip)
    assert rec["category"] == "trajectory_error" and rec["reason"] == "dropped on retreat", rec
    assert rec["outcome"]["legacy_category"] == "success"


def test_neighbour_knocked_off_during_the_retention_is_not_success(world):
    """State 5 (a pair): once the target is off, a neighbour is torn from its stem by a push."""
    from robot.rollout import Hook

    class Knock(Hook):
        def on_step(self, episode, obs, action):
            t = world.outcome().pick_time_s
            other = next(b.index for b in world.privileged.berries() if b.index != world.privileged.target_index)
            world.privileged.push_berry(other, np.array([0.0, 0.0, -12.0]) if t is not None else None)

    rec = _expert_episode(world, 5, 1, hooks=[Knock()])
    out = rec["outcome"]
    assert rec["category"] == "trajectory_error" and rec["reason"].startswith("collateral"), rec
    assert out["collateral"] and out["legacy_category"] == "success"


def test_neighbour_knocked_off_before_the_pick_is_collateral(world):
    """In the sim the episode ends one retention after the knock (the unit test above has the target
    picked within it, which is still not a multi-pick)."""
    from robot.rollout import Hook

    class KnockFirst(Hook):
        def on_step(self, episode, obs, action):
            other = next(b.index for b in world.privileged.berries() if b.index != world.privileged.target_index)
            world.privileged.push_berry(other, np.array([0.0, 0.0, -12.0]) if episode.steps < 15 else None)

    rec = _expert_episode(world, 5, 1, hooks=[KnockFirst()])
    assert rec["category"] == "trajectory_error" and rec["outcome"]["collateral"], rec
    assert rec["category"] != "multi_pick"


# ---- the whole pick cycle in the simulated world (State 3: the arm ends its pull among crossed stems) ----

CYCLE_SEED = 3000  # the expert's retention verdict at 5.57 s, the arm clear of the stems 1.1 s later


class _FrozenAfterRetention(_Adjusted):
    """The scripted expert, holding its last action from the retention verdict on (it never withdraws)."""

    def __init__(self, world, seed):
        super().__init__(world, seed, grip=lambda w, a: a[4])
        self.frozen = None

    def act(self, obs):
        if self.frozen is None and self.world.outcome().retention_time_s is not None:
            self.frozen = np.array(super().act(obs), dtype=float)
        return self.frozen if self.frozen is not None else super().act(obs)


def test_clean_withdrawal_is_a_success_with_the_cycle_time_to_the_withdrawal(world):
    rec = _expert_episode(world, 3, CYCLE_SEED)
    out = rec["outcome"]
    assert rec["category"] == "success" and out["retention_category"] == "success", rec
    assert out["withdrawn_time_s"] > out["retention_time_s"] + 0.1  # the arm needed the withdrawal
    assert out["clearance_m"] >= world.config.withdraw_clearance_m
    assert rec["cycle_time_s"] == out["time_s"] == out["withdrawn_time_s"] and rec["pick_time_s"] == out["pick_time_s"]


def test_an_arm_that_never_withdraws_ends_at_the_cap(world):
    from sim.episode import run_judged_episode

    world.reset(seed=CYCLE_SEED, state=3)
    rec, _ = run_judged_episode(world, _FrozenAfterRetention(world, CYCLE_SEED), 3, CYCLE_SEED, reset=False,
                                diagnostics=False)
    out = rec["outcome"]
    assert rec["category"] == "trajectory_error" and rec["reason"].startswith("not withdrawn"), rec
    assert out["retention_category"] == "success" and out["legacy_category"] == "success"
    assert out["time_s"] == pytest.approx(out["retention_time_s"] + world.config.withdraw_cap_s, abs=1e-6)


def test_retreat_knocking_a_neighbour_off_after_the_retention_is_collateral_on_the_retreat(world):
    from robot.rollout import Hook

    class KnockOnRetreat(Hook):
        def on_step(self, episode, obs, action):
            out = world.outcome()
            other = next(b.index for b in world.privileged.berries() if b.index != world.privileged.target_index)
            withdrawing = out.retention_time_s is not None and not world.done
            world.privileged.push_berry(other, np.array([0.0, 0.0, -12.0]) if withdrawing else None)

    rec = _expert_episode(world, 3, CYCLE_SEED, hooks=[KnockOnRetreat()])
    out = rec["outcome"]
    assert rec["category"] == "trajectory_error" and rec["reason"].startswith("collateral on the retreat"), rec
    assert out["retention_category"] == "success" and out["collateral"]
