"""Lazily rendered camera frames: the same pixels as eager rendering, rendered only when read."""

from __future__ import annotations

import numpy as np
import pytest

from robot.rollout import Hook, MaxSteps, rollout
from sim.config import SimConfig
from sim.frames import LazyFrames, StaleObservation
from sim.world import StrawberryWorld


class _Sweep:
    def reset(self):
        self.k, self.q0 = 0, None

    def act(self, obs):
        if self.q0 is None:
            self.q0 = obs.qpos.copy()
        self.k += 1
        return np.append(self.q0 + np.array([0.05, -0.05, 0.01, 0.0]) * np.sin(self.k / 5), 0.02)


class _Grab(Hook):
    def __init__(self):
        self.frames = []

    def on_observe(self, episode, obs):
        self.frames.append({c: (f.rgb.copy(), None if f.depth is None else f.depth.copy()) for c, f in obs.images.items()})


def _frames(lazy: bool, steps: int = 6):
    with StrawberryWorld(SimConfig(image_width=32, image_height=24), lazy_images=lazy) as w:
        grab = _Grab()
        ep = rollout(w, _Sweep(), [MaxSteps(steps)], [grab], reset={"seed": 3, "state": 2})
        return grab.frames, ep


def test_lazy_frames_equal_eager_frames():
    lazy, _ = _frames(True)
    eager, _ = _frames(False)
    assert len(lazy) == len(eager) == 6
    for a, b in zip(lazy, eager):
        assert a.keys() == b.keys() == {"wrist_up", "wrist_down"}
        for cam in a:
            np.testing.assert_array_equal(a[cam][0], b[cam][0])  # noise included: seeded per (seed, step, camera)
            if a[cam][1] is not None:
                np.testing.assert_array_equal(a[cam][1], b[cam][1])


def test_frames_render_only_when_read_and_go_stale_after_a_step():
    with StrawberryWorld(SimConfig(image_width=32, image_height=24)) as w:
        obs = w.reset(seed=0, state=0)
        assert isinstance(obs.images, LazyFrames) and obs.images.rendered == ()
        assert set(obs.images) == {"wrist_up", "wrist_down"} and "wrist_up" in obs.images and len(obs.images) == 2
        up = obs.images["wrist_up"]
        assert obs.images.rendered == ("wrist_up",) and obs.images["wrist_up"] is up
        w.act(np.append(obs.qpos, 0.03))
        assert obs.images["wrist_up"] is up  # already read: still valid
        with pytest.raises(StaleObservation):
            obs.images["wrist_down"]  # never read before the step: it would show the wrong moment
        with pytest.raises(KeyError):
            w.observe().images["nope"]
        obs2 = w.observe()
        w.reset(seed=0, state=0)
        with pytest.raises(StaleObservation):
            obs2.images["wrist_up"]
