"""The classical picker's episodes on fixed development episodes (issue 25, issue 40).

Two guards on fixed development episodes (judged, 12 s timeout as in the strict-judge round,
:data:`robot.seeds.DEV_BASE`):

* :func:`test_speedup_keeps_the_outcomes`: the same code with the planning speed-ups on (the
  defaults) and off (every state of a segment checked, off-grid voxel look-ups as before, OMPL's
  ``simplifyMax``) gives the same judged category on every episode. It holds whatever the
  policy does, so it stays meaningful while the policy evolves.
* :func:`test_outcomes_match_the_recorded_reference`: the episodes recorded in
  ``tests/data/classical_planning_reference.json`` with the code present when it was recorded:
  per episode the judged category, the judge's reason, the policy's reason, the number of
  steps and the detached berries. Any change to the classical pipeline, the planner, the world
  or the judge that alters one of these episodes fails it. It is never skipped: when a change
  is meant to alter the classical episodes, regenerate the reference with
  ``python tests/test_classical_collision_reference.py "why"`` and say why in the commit.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

REFERENCE = Path(__file__).parent / "data" / "classical_planning_reference.json"
ROOT = Path(__file__).resolve().parents[1]
STATES, PER_STATE, TIMEOUT_S = (0, 2, 3, 4, 5), 2, 12.0
AB_STATES = (0, 2, 4, 5)  # where the transit planner works most


FIELDS = ("state", "seed", "category", "reason", "policy_reason", "steps", "detached")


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
                out.append({"state": state, "seed": seed, "category": rec["category"], "reason": rec["reason"],
                            "policy_reason": rec.get("policy_reason"), "steps": rec["steps"],
                            "detached": rec["outcome"]["detached"]})
    return out


def test_speedup_keeps_the_outcomes():
    fast, slow = _episodes(AB_STATES, fast=True), _episodes(AB_STATES, fast=False)
    assert len(fast) == len(slow) == len(AB_STATES) * PER_STATE
    changed = [(s, f) for s, f in zip(slow, fast) if s["category"] != f["category"]]
    assert not changed, changed


def test_outcomes_match_the_recorded_reference():
    data = json.loads(REFERENCE.read_text())
    reference, now = data["episodes"], _episodes(STATES)
    assert len(reference) == len(now) == len(STATES) * PER_STATE
    assert [(r["state"], r["seed"]) for r in reference] == [(n["state"], n["seed"]) for n in now]
    changed = [(r, {k: n[k] for k in FIELDS}) for r, n in zip(reference, now)
               if {k: r[k] for k in FIELDS} != {k: n[k] for k in FIELDS}]
    assert not changed, (f"{len(changed)} of {len(now)} classical episodes differ from the reference "
                         f"({data['recorded']}); regenerate it if the change is meant: {changed[:3]}")


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))  # this checkout's code, not an installed one
    note = sys.argv[1] if len(sys.argv) > 1 else "recorded with the code present"
    REFERENCE.write_text(json.dumps({"recorded": note, "episodes": _episodes(STATES)}, indent=1) + "\n")
    print(f"wrote {REFERENCE}", file=sys.stderr)
