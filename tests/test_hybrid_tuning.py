"""The hybrid's dispatch rule read off one development run of its two parts (harness.hybrid_tuning)."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import pytest

from harness.hybrid_tuning import (
    WEIGHT_GRID,
    check_development_run,
    estimate,
    main,
    pair_episodes,
    parts,
    search,
    sweep,
)
from harness.results import TrialResult
from policies.hybrid import HybridConfig

CLEAR = {"visible_fraction": 0.95, "neighbours": 0.0, "leaf_cover": 0.0, "clutter_points": 0.0}
HIDDEN = {"visible_fraction": 0.2, "neighbours": 2.0, "leaf_cover": 0.5, "clutter_points": 30.0}


def _records() -> list[tuple[int, TrialResult]]:
    """State 0: clear, classical picks, learned fails; state 1: occluded, learned picks, classical fails,
    except seed 1001 where classical gave up before touching (the hybrid falls back to learned)."""
    out = []
    for state, cues, classical_ok, learned_ok in ((0, CLEAR, True, False), (1, HIDDEN, False, True)):
        for i in range(2):
            seed = 1000 * state + i
            gave_up = state == 1 and i == 1
            details = {"gave_up": gave_up, "policy_reason": "approach_blocked" if gave_up else None}
            out.append((0, TrialResult("classical", state, seed, i, "success" if classical_ok else "trajectory_error",
                                       details=details)))
            out.append((0, TrialResult("hybrid-epact-l", state, seed, i, "success" if learned_ok else "trajectory_error",
                                       dispatch={"chosen": "learned", "score": 1.0, **cues})))
    out.append((0, TrialResult("classical", 1, 1002, 2, "trajectory_error")))  # perception saw no target:
    out.append((0, TrialResult("hybrid-epact-l", 1, 1002, 2, "success",  # the hybrid's learned part, for any rule
                               dispatch={"chosen": "learned", "score": 1.0, "reason": "no target"})))
    return out


def test_the_rule_sends_clear_targets_to_classical_and_hidden_ones_to_learned():
    episodes = pair_episodes(_records(), "hybrid-epact-l")
    assert len(episodes) == 5
    assert estimate(episodes, HybridConfig(threshold=0.25))["avg_rate"] == 1.0
    always_learned = estimate(episodes, HybridConfig(threshold=0.0))
    assert always_learned["states"] == {0: 0.0, 1: 1.0} and always_learned["to_learned"] == 1.0
    # threshold 1: everything to classical, but the episode it gave up on falls back to the learned part
    assert estimate(episodes, HybridConfig(threshold=0.99))["states"] == {0: 1.0, 1: 2 / 3}
    assert estimate(episodes, HybridConfig(threshold=0.99, fallback=False))["states"] == {0: 1.0, 1: 1 / 3}
    ref = parts(episodes)
    assert ref["best of both per episode"]["avg_rate"] == 1.0 and ref["classical alone"]["avg_rate"] == 0.5
    assert pair_episodes(_records(), "hybrid-epact-l")[-1].cues["visible_fraction"] != 0.0  # NaN: scores 1
    assert search(episodes, HybridConfig(), top=1)[0]["avg_rate"] == 1.0


def test_the_search_finds_a_rule_that_needs_the_bare_hidden_cue():
    """Equally hidden targets: behind fruit the learned part picks, behind a leaf the classical one;
    no rule of the four recorded cues alone separates them (the leaf cue sends the leaf case away)."""
    fruit = {"visible_fraction": 0.4, "neighbours": 0.0, "leaf_cover": 0.0, "clutter_points": 0.0}
    leaf = dict(fruit, leaf_cover=0.9)
    records = []
    for state, cues, classical_ok in ((0, CLEAR, True), (1, fruit, False), (4, leaf, True)):
        for i in range(3):
            seed = 1000 * state + i
            records.append((0, TrialResult("classical", state, seed, i, "success" if classical_ok else "trajectory_error")))
            records.append((0, TrialResult("hybrid-x", state, seed, i, "success" if state == 1 else "trajectory_error",
                                           dispatch={"chosen": "learned", "score": 1.0, **cues})))
    episodes = pair_episodes(records, "hybrid-x")
    best = search(episodes, HybridConfig(), top=1)[0]
    assert best["avg_rate"] == 1.0 and best["weights"]["w_bare_hidden"] > 0
    for w in itertools.product(WEIGHT_GRID, repeat=4):  # every rule of the recorded cues misses a case
        if sum(w) == 0:
            continue
        cfg = HybridConfig(w_hidden=w[0], w_neighbours=w[1], w_leaf=w[2], w_clutter=w[3])
        assert max(r["avg_rate"] for r in sweep(episodes, cfg)) < 1.0


def _folder(root: Path, base: int, threshold: float) -> Path:
    root.mkdir(parents=True)
    cfg = {"fixed": {"seed": base}, "extendable": {"classical": {}, "hybrid-epact-l": {"hybrid": {"threshold": threshold}}}}
    (root / "config.json").write_text(json.dumps(cfg))
    (root / "results.jsonl").write_text("".join(json.dumps(r.to_dict()) + "\n" for _, r in _records()))
    return root


def test_reported_bases_and_dispatching_runs_are_refused(tmp_path):
    with pytest.raises(ValueError, match="reported range"):
        check_development_run(_folder(tmp_path / "reported", 320_000, 0.0), "hybrid-epact-l")
    with pytest.raises(ValueError, match="threshold 0"):
        check_development_run(_folder(tmp_path / "dispatching", 50_000, 0.25), "hybrid-epact-l")
    assert check_development_run(tmp_path / "dispatching", "hybrid-dagger") is False  # classical rows only


def test_cli_writes_the_tuning(tmp_path, capsys):
    run = _folder(tmp_path / "dev", 50_000, 0.0)
    assert main(["--run", f"0={run}", "--hybrid", "hybrid-epact-l", "--search", "--out", str(tmp_path / "out")]) == 0
    assert "best of both per episode" in capsys.readouterr().out
    tuning = json.loads((tmp_path / "out" / "tuning.json").read_text())
    assert tuning["episodes"] == 5 and tuning["search"][0]["avg_rate"] == 1.0
    rule = HybridConfig(**json.loads((tmp_path / "out" / "rule.json").read_text()))
    assert estimate(pair_episodes(_records(), "hybrid-epact-l"), rule)["avg_rate"] == 1.0


def test_compare_reads_the_rule_and_the_threshold_overrides_it(tmp_path):
    from harness.compare import CompareConfig, _hybrid_config

    rule = tmp_path / "rule.json"
    rule.write_text(json.dumps({"threshold": 0.45, "w_hidden": 1.0, "w_neighbours": 0.0, "w_leaf": 0.0, "w_clutter": 0.0}))
    cfg = _hybrid_config(CompareConfig(states=(0,), hybrid_rule=str(rule)))
    assert cfg["threshold"] == 0.45 and cfg["w_clutter"] == 0.0 and cfg["clutter_radius"] == HybridConfig().clutter_radius
    assert _hybrid_config(CompareConfig(states=(0,), hybrid_rule=str(rule), hybrid_threshold=0.3))["threshold"] == 0.3
    rule.write_text(json.dumps({"threshold": 0.45, "magic": 1}))
    with pytest.raises(ValueError, match="not a hybrid rule"):
        _hybrid_config(CompareConfig(states=(0,), hybrid_rule=str(rule)))
