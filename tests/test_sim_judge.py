"""Judged outcomes: every category from a scripted action sequence, plus the judge's own rules."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sim.config import SimConfig
from sim.judge import OUTCOMES, EpisodeOutcome, Judge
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


def test_judge_rules_directly():
    def judge():
        return Judge(target=0, timeout_s=5.0, bruise_force_n=4.0, drop_grace_s=1.0, multi_pick_window_s=0.5)

    j = judge()
    j.record_detach(0, 1.0)
    j.update(1.0, held={0}, target_dropped=False)
    assert j.outcome().category == "success" and j.done
    j = judge()
    j.record_detach(1, 1.0)
    j.update(1.2, held={1}, target_dropped=False)
    assert not j.done  # waits for a possible multi-pick
    j.record_detach(0, 1.3)
    j.update(1.3, held={0, 1}, target_dropped=False)
    assert j.outcome().category == "multi_pick"
    j = judge()
    j.record_detach(2, 1.0)
    j.update(1.6, held=set(), target_dropped=False)
    assert j.outcome().category == "trajectory_error" and "knocked" in j.outcome().reason
    j = judge()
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
