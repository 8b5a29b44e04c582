"""The classical picker on a fixed set of development episodes gives the recorded outcomes.

A guard for speed work on the classical planning (issue 25, fast planning): the batched
collision checks and planner settings must not change what the picker achieves. The
reference was recorded from the code before the speed-up (2026-12-16, commit 5b82f11):
2 trials x states 0, 2, 3, 4 and 5 at the development base (:data:`robot.seeds.DEV_BASE`), judged
episodes with a 12 s timeout as in the strict-judge round. Each episode's judged category
must match; the policy's own reason is compared too.

When a change to the policy (perception, primitives) is meant to alter these episodes,
regenerate the reference with ``python tests/test_classical_collision_reference.py`` and say
so in the commit.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

REFERENCE = Path(__file__).parent / "data" / "classical_planning_reference.json"
STATES, PER_STATE, TIMEOUT_S = (0, 2, 3, 4, 5), 2, 12.0


def _episodes() -> list[dict]:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from baselines.perceive_plan_pick.policy import PerceivePlanPickPolicy, PickConfig
    from robot.seeds import DEV_BASE, episode_seed
    from sim.config import SimConfig
    from sim.episode import run_judged_episode
    from sim.world import StrawberryWorld

    out = []
    with StrawberryWorld(SimConfig(timeout_s=TIMEOUT_S)) as world:
        for state in STATES:
            for trial in range(PER_STATE):
                seed = episode_seed(DEV_BASE, state, trial)
                policy = PerceivePlanPickPolicy(world.spec, PickConfig(control_hz=world.control_hz, seed=seed))
                rec, _ = run_judged_episode(world, policy, state, seed, diagnostics=False)
                out.append({"state": state, "seed": seed, "category": rec["category"],
                            "policy_reason": rec.get("policy_reason")})
    return out


def test_classical_outcomes_unchanged_by_planning_speedup():
    reference = json.loads(REFERENCE.read_text())
    now = _episodes()
    assert len(now) == len(reference) == len(STATES) * PER_STATE
    assert [(r["state"], r["seed"]) for r in reference] == [(n["state"], n["seed"]) for n in now]
    changed = [(r, n) for r, n in zip(reference, now) if r["category"] != n["category"]]
    assert not changed, changed
    reasons = [(r, n) for r, n in zip(reference, now) if r["policy_reason"] != n["policy_reason"]]
    assert not reasons, reasons


if __name__ == "__main__":
    REFERENCE.write_text(json.dumps(_episodes(), indent=1) + "\n")
    print(f"wrote {REFERENCE}", file=sys.stderr)
