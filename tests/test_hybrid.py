"""The hybrid picker's dispatch rule and fallback, with stand-in policies."""

from __future__ import annotations

import math

import numpy as np
import pytest

from policies.hybrid import HybridConfig, HybridPolicy, occlusion_score
from robot.interface import Observation


def test_occlusion_score_bounds_and_monotonic():
    cfg = HybridConfig()
    clear = {"visible_fraction": 1.0, "neighbours": 0.0, "leaf_cover": 0.0, "clutter_points": 0.0}
    hidden = {"visible_fraction": 0.0, "neighbours": 5.0, "leaf_cover": 1.0, "clutter_points": 100.0}
    assert occlusion_score(clear, cfg) == 0.0
    assert occlusion_score(hidden, cfg) == pytest.approx(1.0)
    half = dict(clear, visible_fraction=0.5)
    assert 0.0 < occlusion_score(half, cfg) < occlusion_score(dict(half, clutter_points=10.0), cfg)
    assert occlusion_score({"visible_fraction": math.nan, "neighbours": 0, "leaf_cover": 0}, cfg) == 1.0
    with pytest.raises(ValueError):
        HybridConfig(threshold=1.5)


def test_the_bare_hidden_cue_tells_fruit_in_front_from_a_leaf_over_the_target():
    """Hidden behind fruit (no foliage at the picking point) scores high; as hidden behind a leaf it scores 0."""
    cfg = HybridConfig(w_hidden=0.0, w_neighbours=0.0, w_leaf=0.0, w_clutter=0.0, w_bare_hidden=1.0)
    behind_fruit = {"visible_fraction": 0.4, "neighbours": 0.0, "leaf_cover": 0.0, "clutter_points": 0.0}
    behind_leaf = dict(behind_fruit, leaf_cover=1.0)
    assert occlusion_score(behind_fruit, cfg) == pytest.approx(0.6)
    assert occlusion_score(behind_leaf, cfg) == 0.0
    assert occlusion_score(dict(behind_fruit, leaf_cover=0.5), cfg) == pytest.approx(0.3)
    assert occlusion_score(behind_leaf, HybridConfig()) == occlusion_score(behind_leaf, HybridConfig(w_bare_hidden=0.0))
    with pytest.raises(ValueError):
        HybridConfig(w_bare_hidden=-0.1)


class _Stub:
    def __init__(self, name: str, done_after: int | None = None, reason: str | None = None) -> None:
        self.name, self.done_after, self.reason = name, done_after, reason
        self.config = type("C", (), {"camera": "wrist_up"})()
        self.calls = 0

    def reset(self) -> None:
        self.calls, self.done, self.info = 0, False, {"reason": None}

    def perceive_scene(self, obs):
        return None  # nothing seen

    def act(self, obs):
        self.calls += 1
        if self.done_after is not None and self.calls >= self.done_after:
            self.done, self.info = True, {"reason": self.reason}
        return np.append(obs.qpos, 0.01 if self.name == "classical" else 0.02)


def _obs() -> Observation:
    return Observation(qpos=[0.0, 0.0, 0.1, 0.0], gripper=0.02, time=0.0)


def test_no_target_goes_to_the_learned_policy():
    hybrid = HybridPolicy(_Stub("classical"), _Stub("learned"))
    action = hybrid.act(_obs())
    assert hybrid.dispatch["chosen"] == "learned" and action[4] == 0.02
    assert hybrid.info["dispatch"]["reason"].startswith("classical perception found no target")


def test_classical_give_up_falls_back_once(monkeypatch):
    classical = _Stub("classical", done_after=1, reason="approach_blocked")
    hybrid = HybridPolicy(classical, _Stub("learned"))
    monkeypatch.setattr(hybrid, "decide", lambda obs: {"chosen": "classical", "score": 0.0, "reason": "clear"})
    action = hybrid.act(_obs())
    assert hybrid.dispatch["chosen"] == "classical->learned" and action[4] == 0.02
    assert "approach_blocked" in hybrid.dispatch["fallback"] and not hybrid.done
    # A completed classical attempt is not second-guessed.
    finished = HybridPolicy(_Stub("classical", done_after=1, reason="completed"), _Stub("learned"))
    monkeypatch.setattr(finished, "decide", lambda obs: {"chosen": "classical", "score": 0.0, "reason": "clear"})
    assert finished.act(_obs())[4] == 0.01 and finished.done
