"""The scripted expert on a fixed set of 60 development episodes gives exactly the recorded outcomes.

A guard for speed work on the simulator (issue: episode throughput): any change to physics,
contacts or the judge that alters an episode shows here as a changed category, pick time or
length. When a change is meant to alter episodes, regenerate the reference with
``python tests/test_expert_reference.py`` and explain the change in docs/RESULTS.md.
"""

from __future__ import annotations

import json
import multiprocessing
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

REFERENCE = Path(__file__).parent / "data" / "expert_reference.json"
STATES, PER_STATE = range(6), 10


def _state_episodes(state: int) -> list[dict]:
    """The ``PER_STATE`` reference episodes of one state, in one world."""
    from robot.seeds import episode_seed
    from sim.config import SimConfig
    from sim.episode import run_judged_episode
    from sim.expert import ScriptedExpert
    from sim.world import StrawberryWorld

    out = []
    with StrawberryWorld(SimConfig(cameras=())) as world:
        for trial in range(PER_STATE):
            seed = episode_seed(0, state, trial)
            world.reset(seed=seed, state=state)
            expert = ScriptedExpert(world.privileged, world.spec, seed=seed, control_hz=world.control_hz)
            rec, _ = run_judged_episode(world, expert, state, seed, reset=False, diagnostics=False)
            o = rec["outcome"]
            out.append({"state": state, "seed": seed, "category": rec["category"], "reason": rec["reason"],
                        "steps": rec["steps"], "pick_time_s": o["pick_time_s"], "detached": o["detached"]})
    return out


def _episodes() -> list[dict]:
    """All reference episodes, the states shared out over two processes (an episode depends only on its
    state and seed, so the split changes nothing; the comparison with the reference would show it)."""
    with ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("spawn")) as pool:
        return [ep for eps in pool.map(_state_episodes, STATES) for ep in eps]


def test_expert_reference_episodes_unchanged():
    reference = json.loads(REFERENCE.read_text())
    now = _episodes()
    changed = [(r, n) for r, n in zip(reference, now) if r != n]
    assert len(now) == len(reference) == 60 and not changed, changed[:3]
    assert sum(r["category"] == "success" for r in now) >= 57


if __name__ == "__main__":
    REFERENCE.write_text(json.dumps(_episodes(), indent=1) + "\n")
    print(f"wrote {REFERENCE}", file=sys.stderr)
