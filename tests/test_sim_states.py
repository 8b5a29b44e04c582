"""The six states: counts, the target rule, and occlusion of the target as seen and as felt."""

from __future__ import annotations

import pytest

from sim.config import SimConfig
from sim.layouts import axis_distance
from sim.scripting import ToolMover, heading_to
from sim.states import STATES, parse_states
from sim.world import StrawberryWorld

SEEDS = (0, 1)


@pytest.fixture(scope="module")
def world():
    w = StrawberryWorld(SimConfig())
    yield w
    w.close()


def test_parse_states():
    assert parse_states("all") == [0, 1, 2, 3, 4, 5]
    assert parse_states("0,2,5") == [0, 2, 5]
    assert parse_states("1-3,5") == [1, 2, 3, 5]
    for bad in ("", "7", "2-9", "a", "3-1", "1,,2"):
        with pytest.raises(ValueError):
            parse_states(bad)


def test_states_cli(capsys):
    from sim.states import _main

    assert _main([]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 6 and out[0].startswith("0")


@pytest.mark.parametrize("state", sorted(STATES))
def test_state_builds_with_target_rule(world, state):
    sd = STATES[state]
    for seed in SEEDS:
        world.reset(seed=seed, state=state)
        pv = world.privileged
        berries = pv.berries()
        assert len(berries) == sd.n_berries
        assert sum(b.ripe for b in berries) == sd.n_ripe
        assert all(b.attached for b in berries), "nothing may fall off while the scene settles"
        target = berries[pv.target_index]
        assert target.ripe
        assert 0.0125 <= target.radius <= 0.0175
        cam_T = world.camera_pose("wrist_up")
        dists = {b.index: axis_distance(b.picking_point, cam_T) for b in berries if b.ripe}
        assert min(dists, key=dists.get) == pv.target_index, "target rule: nearest ripe picking point to the axis"
        # the target is reachable at its picking point with the gripper facing it
        assert world.kin.ik(*target.picking_point, heading_to(target.picking_point))


# Measured on seeds 0-7 (visible share of the target's fruit, share of a 5 mm disc around its
# picking point that nothing hides), wrist-up camera at the initial pose:
#   state 0: 0.98-1.00 / 1.00        state 1: 0.00-0.17 / 0.14-1.00   state 2: 0.98-1.00 / 0.94-1.00
#   state 3: 0.86-1.00 / 0.50-0.69   state 4: 0.53-0.87 / 0.00        state 5: 0.93-0.99 / 1.00
VISIBILITY = {  # state: (min fruit visible, max fruit visible, max picking-point visibility)
    0: (0.9, 1.0, 1.0), 1: (0.0, 0.35, 1.0), 2: (0.85, 1.0, 1.0), 3: (0.7, 1.0, 0.8), 4: (0.4, 0.95, 0.15),
    5: (0.85, 1.0, 1.0),
}


@pytest.mark.parametrize("state", sorted(STATES))
def test_target_occlusion_from_wrist_up(world, state):
    lo, hi, pp_hi = VISIBILITY[state]
    for seed in SEEDS:
        world.reset(seed=seed, state=state)
        pv = world.privileged
        vis = pv.visible_fraction(pv.target_index, "wrist_up")
        ppv = pv.picking_point_visibility(pv.target_index, "wrist_up")
        assert lo <= vis <= hi, f"state {state} seed {seed}: target visible share {vis:.2f}"
        assert ppv <= pp_hi, f"state {state} seed {seed}: picking point visibility {ppv:.2f}"
        if state == 0:
            assert ppv >= 0.9
        masks = pv.segmentation("wrist_up")
        assert masks["arm"].any() and masks["stems"].any()
        assert masks[f"berry_{pv.target_index}"].sum() > 0 or state == 1


@pytest.mark.parametrize("state", sorted(STATES))
def test_occluders_block_a_straight_approach(state):
    """An open gripper driven straight at the picking point touches another plant part first in 1-5."""
    w = StrawberryWorld(SimConfig(cameras=()))
    try:
        for seed in SEEDS:
            obs = w.reset(seed=seed, state=state)
            pv = w.privileged
            pp = pv.target().picking_point
            target_body = w.bodies.berries[pv.target_index].berry
            mover = ToolMover(w, w.kin, obs.qpos)
            start = mover.tcp.copy()
            hit = False
            for k in range(1, 31):
                mover.move(start + (pp - start) * k / 30, heading_to(pp), 0.04, step=1.0, hold=0)
                contacts = [c for c in w.client.getContactPoints(w.robot_id) if c[3] >= 0 and c[2] != target_body]
                hit |= bool(contacts)
            assert hit == (state != 0), f"state {state} seed {seed}: straight approach hit={hit}"
    finally:
        w.close()


def test_render_cli(tmp_path):
    from sim.render import _main

    assert _main(["--state", "2", "--seed", "3", "--out", str(tmp_path), "--width", "64", "--height", "48"]) == 0
    import cv2

    up = cv2.imread(str(tmp_path / "wrist_up.png"))
    assert up.shape == (48, 64, 3)
    assert (tmp_path / "wrist_down.png").exists() and cv2.imread(str(tmp_path / "overview.png")).shape == (360, 480, 3)
