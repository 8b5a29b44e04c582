"""Scripted-expert success per state, with Wilson 95% intervals and failure reasons.

    python bench/expert_success.py --states 0-5 --seeds 100 --seed-base 1000 [--workers 2]

Seeds ``seed_base + 10000*state + i`` (1000+ by default: not the development seeds below 1000
the expert was tuned on, and not the collection seeds 10000*state + j of sim.collect). The cameras are
switched off: the expert reads privileged state only, and physics does not depend on rendering.
"""

from __future__ import annotations

import argparse
import collections
import multiprocessing as mp
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def run_one(args: tuple[int, int, dict]) -> tuple[int, int, str, str]:
    from sim.config import SimConfig
    from sim.expert import ExpertConfig, ScriptedExpert
    from sim.world import StrawberryWorld

    state, seed, overrides = args
    config = ExpertConfig(**overrides)
    with StrawberryWorld(SimConfig(cameras=())) as world:
        obs = world.reset(seed=seed, state=state)
        expert = ScriptedExpert(world.privileged, world.spec, seed=seed, control_hz=world.control_hz, config=config)
        while not world.done:
            world.act(expert.act(obs))
            obs = world.observe()
            if expert.done and not world.done:
                break
        out = world.outcome()
    category = out.category if out.done else "trajectory_error"
    return state, seed, category, out.reason if out.done else "expert finished, target not picked"


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``["leaf_weight=2", "some_tuple=[0.1, 0.2]"]`` -> ExpertConfig overrides (JSON values, lists as tuples).

    Unknown fields and malformed items raise ``ValueError`` before any episode runs.
    """
    import dataclasses
    import json

    from sim.expert import ExpertConfig

    known = {f.name for f in dataclasses.fields(ExpertConfig)}
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"--set wants FIELD=VALUE, got {item!r}")
        if key not in known:
            raise ValueError(f"unknown ExpertConfig field {key!r}")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        out[key] = tuple(value) if isinstance(value, list) else value
    ExpertConfig(**out)  # let the config validate the values now
    return out


def main(argv: list[str] | None = None) -> int:
    from tqdm import tqdm

    from harness.stats import wilson_interval
    from sim.states import parse_states

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--states", default="0-5")
    p.add_argument("--seeds", type=int, default=100)
    p.add_argument("--seed-base", type=int, default=1000)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--push-penalty", type=float, help="ExpertConfig.push_penalty (default: the expert's own)")
    p.add_argument("--miss-probability", type=float,
                   help="ExpertConfig.miss_probability: recovery demonstrations (default: the expert's own, 0)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="any other ExpertConfig field, e.g. --set leaf_weight=2")
    args = p.parse_args(argv)
    states = parse_states(args.states)
    overrides = {k: v for k, v in (("push_penalty", args.push_penalty), ("miss_probability", args.miss_probability))
                 if v is not None}
    overrides.update(parse_overrides(args.set))
    jobs = [(s, args.seed_base + 10000 * s + i, overrides) for s in states for i in range(args.seeds)]
    with ProcessPoolExecutor(args.workers, mp_context=mp.get_context("spawn")) as pool:
        results = list(tqdm(pool.map(run_one, jobs, chunksize=4), total=len(jobs), desc="expert episodes"))
    print("| state | trials | successes | rate | 95% CI | failures |")
    print("|---|---|---|---|---|---|")
    for s in states:
        rows = [r for r in results if r[0] == s]
        k = sum(r[2] == "success" for r in rows)
        lo, hi = wilson_interval(k, len(rows))
        fails = collections.Counter(f"{r[2]} ({r[3]})" for r in rows if r[2] != "success")
        text = "; ".join(f"{n}× {c}" for c, n in fails.most_common()) or "–"
        print(f"| {s} | {len(rows)} | {k} | {100 * k / len(rows):.0f}% | {100 * lo:.0f}–{100 * hi:.0f}% | {text} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
