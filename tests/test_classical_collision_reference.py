"""The classical picker's episode outcomes do not change with the planning speed-up (issue 25).

Two guards on fixed development episodes (judged, 12 s timeout as in the strict-judge round,
:data:`robot.seeds.DEV_BASE`):

* :func:`test_speedup_keeps_the_outcomes`: the same code with the speed-ups on (the defaults)
  and off (every state of a segment checked, off-grid voxel look-ups as before, OMPL's
  ``simplifyMax``) gives the same judged category on every episode. It holds whatever the
  policy does, so it stays meaningful while the policy evolves.
* :func:`test_outcomes_match_the_recorded_reference`: the outcomes recorded in
  ``tests/data/classical_planning_reference.json`` from the code *before* the speed-up
  (planning of commit 5b82f11, recorded 2026-12-16). The reference names the ``policy.py``
  it was recorded with (sha256); once the policy changes, its episodes may change for
  reasons of its own and the check is skipped with that reason (the first guard still runs).
  Regenerate with ``python tests/test_classical_collision_reference.py`` (records with the
  code present) when the change is meant.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from pathlib import Path

import pytest

REFERENCE = Path(__file__).parent / "data" / "classical_planning_reference.json"
POLICY = Path(__file__).resolve().parents[1] / "baselines" / "perceive_plan_pick" / "policy.py"
STATES, PER_STATE, TIMEOUT_S = (0, 2, 3, 4, 5), 2, 12.0
AB_STATES = (0, 2, 4, 5)  # where the transit planner works most


def _policy_sha() -> str:
    return hashlib.sha256(POLICY.read_bytes()).hexdigest()


def _episodes(states: tuple[int, ...], fast: bool = True) -> list[dict]:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from dataclasses import replace

    from baselines.perceive_plan_pick.policy import PerceivePlanPickPolicy, PickConfig
    from robot.seeds import DEV_BASE, episode_seed
    from sim.config import SimConfig
    from sim.episode import run_judged_episode
    from sim.world import StrawberryWorld

    out = []
    with StrawberryWorld(SimConfig(timeout_s=TIMEOUT_S)) as world:
        for state in states:
            for trial in range(PER_STATE):
                seed = episode_seed(DEV_BASE, state, trial)
                cfg = PickConfig(control_hz=world.control_hz, seed=seed)
                if not fast:
                    cfg = replace(cfg, planner=replace(cfg.planner, simplifier="ompl"),
                                  collision=replace(cfg.collision, certified_segments=False, off_grid_bound=False))
                policy = PerceivePlanPickPolicy(world.spec, cfg)
                rec, _ = run_judged_episode(world, policy, state, seed, diagnostics=False)
                out.append({"state": state, "seed": seed, "category": rec["category"],
                            "policy_reason": rec.get("policy_reason")})
    return out


def test_speedup_keeps_the_outcomes():
    fast, slow = _episodes(AB_STATES, fast=True), _episodes(AB_STATES, fast=False)
    assert len(fast) == len(slow) == len(AB_STATES) * PER_STATE
    changed = [(s, f) for s, f in zip(slow, fast) if s["category"] != f["category"]]
    assert not changed, changed


def test_outcomes_match_the_recorded_reference():
    data = json.loads(REFERENCE.read_text())
    if data["policy_sha256"] != _policy_sha():
        pytest.skip(f"policy.py changed since the reference ({data['recorded']}); "
                    "test_speedup_keeps_the_outcomes still guards the planning")
    reference, now = data["episodes"], _episodes(STATES)
    assert [(r["state"], r["seed"]) for r in reference] == [(n["state"], n["seed"]) for n in now]
    changed = [(r, n) for r, n in zip(reference, now) if r["category"] != n["category"]]
    assert not changed, changed


if __name__ == "__main__":
    sys.path.insert(0, str(POLICY.parents[2]))  # this checkout's code, not an installed one
    note = sys.argv[1] if len(sys.argv) > 1 else "recorded with the code present"
    REFERENCE.write_text(json.dumps({"recorded": note, "policy_sha256": _policy_sha(),
                                     "episodes": _episodes(STATES)}, indent=1) + "\n")
    print(f"wrote {REFERENCE}", file=sys.stderr)
