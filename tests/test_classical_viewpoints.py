"""Active perception: a second viewpoint finds a target that the start view cannot see."""

from __future__ import annotations

import numpy as np
import pytest

from baselines.perceive_plan_pick.perception import PerceptionConfig, fuse_scenes, perceive
from baselines.perceive_plan_pick.viewpoints import ViewpointConfig, hidden_focus, plan_viewpoints
from robot.kinematics import ScaraKinematics
from robot.model import DEFAULT_SPEC, WRIST_UP
from sim.config import SimConfig
from sim.scripting import ToolMover
from sim.world import StrawberryWorld

SEED = 51000  # a development seed of state 1 (robot.seeds: DEV_BASE + 1000 * state)
GATE = 0.03


def test_config_validation():
    with pytest.raises(ValueError):
        ViewpointConfig(yaw_offsets=())
    with pytest.raises(ValueError):
        ViewpointConfig(behind_surface=0.0)


def test_second_viewpoint_finds_hidden_target():
    kin = ScaraKinematics(DEFAULT_SPEC)
    optical = DEFAULT_SPEC.camera(WRIST_UP).optical_frame
    with StrawberryWorld(SimConfig(timeout_s=30.0)) as w:
        obs = w.reset(seed=SEED, state=1)
        true_pick = w.privileged.berries()[w.privileged.target_index].picking_point
        start = perceive(obs.images[WRIST_UP], PerceptionConfig())
        start_pose = start.camera_pose
        np.testing.assert_allclose(start_pose, kin.frame_transform(obs.qpos, optical, check_limits=False), atol=1e-6)
        # from the start view the faced target is hidden: no ripe berry within the gate of the axis
        fused0 = fuse_scenes([start], start_pose, target_gate=GATE)
        assert fused0.target is None
        focus = hidden_focus(start, start_pose)
        assert focus is not None
        assert np.linalg.norm(focus - true_pick) < 0.03, "the focus lies near the hidden target"
        views = plan_viewpoints(kin, start, start_pose, obs.qpos, optical)
        assert views and all(v.sight_clearance >= ViewpointConfig().sight_margin for v in views)
        vp = views[0]
        np.testing.assert_allclose(vp.camera_pose, kin.frame_transform(vp.q, optical, check_limits=False))
        # drive the tool to the viewpoint and look again
        tcp = kin.fk(vp.q, check_limits=False)
        mover = ToolMover(w, kin, obs.qpos)
        mover.move(tcp[:3], float(tcp[5]), 0.04, step=0.003, hold=10)
        obs2 = w.observe()
        second = perceive(obs2.images[WRIST_UP], PerceptionConfig())
        fused = fuse_scenes([start, second], start_pose, target_gate=GATE)
    assert fused.target is not None, "the second view finds the target"
    err = float(np.linalg.norm(fused.target_berry.picking_point - true_pick))
    assert err < 0.012, f"picking point estimate {err * 1000:.1f} mm off"


def test_policy_looks_again_and_picks_the_hidden_target():
    """The policy no longer gives up on state 1: it looks from a second view, then picks."""
    from baselines.perceive_plan_pick.policy import PerceivePlanPickPolicy, PickConfig
    from sim.episode import run_judged_episode

    with StrawberryWorld(SimConfig(timeout_s=12.0)) as w:
        policy = PerceivePlanPickPolicy(w.spec, PickConfig(control_hz=w.control_hz, seed=SEED))
        rec, _ = run_judged_episode(w, policy, 1, SEED)
        no_look = PerceivePlanPickPolicy(w.spec, PickConfig(control_hz=w.control_hz, seed=SEED,
                                                            active_perception=False))
        run_judged_episode(w, no_look, 1, SEED)  # what it saw is in no_look.info, checked below
    assert policy.info["found_after_views"] == 2, policy.info
    assert rec["category"] == "success", rec["reason"]
    assert no_look.info["reason"] == "target_not_visible"
