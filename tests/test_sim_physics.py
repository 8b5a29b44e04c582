"""Fruit joints, compliant occluders and contact bookkeeping."""

from __future__ import annotations

import numpy as np
import pytest

from sim.config import SimConfig
from sim.world import StrawberryWorld


@pytest.fixture(scope="module")
def world():
    w = StrawberryWorld(SimConfig(cameras=()))
    yield w
    w.close()


def _hold(w: StrawberryWorld, steps: int) -> None:
    q = w.observe().qpos
    for _ in range(steps):
        w.act(np.append(q, 0.04))


@pytest.mark.parametrize("seed", [0, 1])
def test_fruit_detaches_above_threshold_only(world, seed):
    world.reset(seed=seed, state=0)
    pv = world.privileged
    threshold = world.scene.berries[0].detach_force_n
    assert 0.9 * world.config.detach_force_n <= threshold <= 1.1 * world.config.detach_force_n
    pv.push_berry(0, np.array([0.0, 0.0, -0.6 * threshold]))
    _hold(world, 30)
    assert pv.berries()[0].attached, "a pull of 60% of the threshold must not detach the fruit"
    assert 0.5 * threshold < pv.stem_joint_force(0) < threshold
    pv.push_berry(0, np.array([0.0, 0.0, -1.5 * threshold]))
    _hold(world, 10)
    assert not pv.berries()[0].attached, "a pull of 150% of the threshold must detach the fruit"
    assert world.outcome().detached == (0,)
    pv.push_berry(0, None)


def _displace_and_release(world, get_pos, push, force, push_steps=15, release_steps=60):
    rest = get_pos()
    push(force)
    _hold(world, push_steps)
    moved = float(np.linalg.norm(get_pos() - rest))
    push(None)
    _hold(world, release_steps)
    back = float(np.linalg.norm(get_pos() - rest))
    return moved, back


@pytest.mark.parametrize("seed", [0, 3])
def test_pushed_leaf_swings_back(world, seed):
    world.reset(seed=seed, state=4)
    pv = world.privileged
    idx = next(lf.index for lf in pv.leaves() if lf.role == "occluding_leaf")
    pp = pv.target().picking_point
    towards_arm = -pp[:2] / np.linalg.norm(pp[:2])
    force = 0.5 * np.array([towards_arm[0], towards_arm[1], 0.0])  # lift it off the cluster, like a gripper would
    moved, back = _displace_and_release(world, lambda: pv.leaves()[idx].position,
                                        lambda f: pv.push_leaf(idx, f), force)
    assert moved > 0.01, f"the leaf should give way to a 0.5 N push (moved {moved:.4f} m)"
    assert back < 0.003, f"the leaf should swing back (still {back:.4f} m off)"


@pytest.mark.parametrize("seed", [0, 3])
def test_pushed_berry_swings_back(world, seed):
    world.reset(seed=seed, state=1)
    pv = world.privileged
    idx = next(b.index for b in pv.berries() if b.role == "front")
    moved, back = _displace_and_release(world, lambda: pv.berries()[idx].position,
                                        lambda f: pv.push_berry(idx, f), np.array([0.0, 0.5, 0.0]))
    assert moved > 0.01, f"the occluding berry should give way (moved {moved:.4f} m)"
    assert back < 0.003, f"the occluding berry should swing back (still {back:.4f} m off)"
    assert pv.berries()[idx].attached


def test_push_hooks_reject_bad_input(world):
    world.reset(seed=0, state=0)
    pv = world.privileged
    with pytest.raises(ValueError):
        pv.push_berry(5, np.zeros(3))
    with pytest.raises(ValueError):
        pv.push_berry(0, np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError):
        pv.segmentation("front_camera")
