"""Evaluate the classical picker in the simulated world, per state, with failure categories.

    python -m baselines.perceive_plan_pick.evaluate --states all --trials 20 --seed-base 1000 \
        --out results/classical

Each episode: reset the world with (state, seed), run the policy until the world's judge ends
the episode or the policy stops (after it completes, the arm holds for a short grace period
so the judge can see the held fruit). The failure category is the judge's outcome
(``misidentified``, ``multi_pick``, ``trajectory_error``) or, when the policy gave up before
touching anything, ``gave_up:<reason>``. Results go to ``episodes.jsonl`` (one line per
episode, resumable) and ``summary.json``; the table printed has Wilson 95% intervals.
Report on seeds >= 1000; lower seeds are for development.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from harness.stats import wilson_interval as wilson  # one implementation for the project

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EvalConfig:
    states: tuple[int, ...]
    trials: int
    seed_base: int
    grace_s: float = 1.5
    max_steps: int = 900
    image_width: int = 128
    image_height: int = 96

    def __post_init__(self) -> None:
        if self.trials < 1 or self.max_steps < 1 or self.grace_s < 0:
            raise ValueError("trials and max_steps must be >= 1 and grace_s >= 0")


def run_episode(world: Any, policy: Any, state: int, seed: int, cfg: EvalConfig) -> dict[str, Any]:
    """One judged episode; returns a JSON-able record."""
    t0 = time.perf_counter()
    obs = world.reset(seed=seed, state=state)
    policy.reset()
    steps = 0
    grace = round(cfg.grace_s * world.control_hz)
    while not world.done and steps < cfg.max_steps:
        world.act(policy.act(obs))
        obs = world.observe()
        steps += 1
        if policy.done:
            if policy.info.get("reason") != "completed":
                break
            for _ in range(grace):
                if world.done:
                    break
                world.act(policy.act(obs))
                obs = world.observe()
                steps += 1
            break
    outcome = world.outcome()
    reason = policy.info.get("reason")
    if outcome.category == "success":
        category = "success"
    elif world.done or reason in (None, "completed") or outcome.detached:
        category = outcome.category
    else:
        category = f"gave_up:{reason}"
    info = {k: v for k, v in policy.info.items() if isinstance(v, (int, float, str, bool, list)) or v is None}
    return {"state": state, "seed": seed, "category": category, "judge": outcome.to_dict(), "policy": info,
            "steps": steps, "wall_s": round(time.perf_counter() - t0, 3)}


class _Runner:
    """A world and a policy, built once per process."""

    def __init__(self, cfg: EvalConfig) -> None:
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        from baselines.perceive_plan_pick.policy import PerceivePlanPickPolicy, PickConfig
        from sim.config import SimConfig
        from sim.world import StrawberryWorld

        self.cfg = cfg
        self.world = StrawberryWorld(SimConfig(image_width=cfg.image_width, image_height=cfg.image_height))
        self.policy = PerceivePlanPickPolicy(self.world.spec, PickConfig(control_hz=self.world.control_hz))

    def __call__(self, job: tuple[int, int]) -> dict[str, Any]:
        state, seed = job
        try:
            return run_episode(self.world, self.policy, state, seed, self.cfg)
        except Exception as exc:
            log.exception("episode state %d seed %d crashed", state, seed)
            return {"state": state, "seed": seed, "category": "error", "error": f"{type(exc).__name__}: {exc}",
                    "judge": {"time_s": None}, "policy": {}, "steps": 0, "wall_s": 0.0}

    def close(self) -> None:
        self.world.close()


def _chunk_worker(args: tuple[list[tuple[int, int]], dict[str, Any]]) -> list[dict[str, Any]]:
    jobs, cfg_d = args
    runner = _Runner(EvalConfig(**{**cfg_d, "states": tuple(cfg_d["states"])}))
    try:
        return [runner(j) for j in jobs]
    finally:
        runner.close()


def summarise(records: list[dict[str, Any]], states: tuple[int, ...]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for s in states:
        rs = [r for r in records if r["state"] == s]
        n = len(rs)
        k = sum(r["category"] == "success" for r in rs)
        fails: dict[str, int] = {}
        for r in rs:
            if r["category"] != "success":
                fails[r["category"]] = fails.get(r["category"], 0) + 1
        timings = {key: _median([r["policy"].get(key) for r in rs]) for key in
                   ("perception_s", "ik_s", "planning_s", "execution_s")}
        cycle = _median([r["judge"]["time_s"] for r in rs if r["category"] == "success"])
        why: dict[str, int] = {}  # the judge's own words for the failures it judged
        for r in rs:
            if r["category"] not in ("success",) and not r["category"].startswith("gave_up"):
                reason = str(r["judge"].get("reason", r["category"]))
                if reason == "in progress":  # the policy finished its pick; the judge saw nothing detach
                    reason = "target not detached when the policy finished"
                why[reason] = why.get(reason, 0) + 1
        lo, hi = wilson(k, n)
        out[str(s)] = {"trials": n, "successes": k, "rate": (k / n if n else 0.0), "ci95": [lo, hi],
                       "failures": dict(sorted(fails.items())), "judge_reasons": dict(sorted(why.items())),
                       "median_timings_s": timings, "median_cycle_time_s": cycle}
    return out


def _median(values: list[Any]) -> float | None:
    v = sorted(float(x) for x in values if isinstance(x, (int, float)))
    if not v:
        return None
    m = len(v) // 2
    return v[m] if len(v) % 2 else 0.5 * (v[m - 1] + v[m])


def format_table(summary: dict[str, Any]) -> str:
    lines = ["| state | trials | success | rate | 95% CI (Wilson) | failures | median plan s | median cycle s |",
             "|---|---|---|---|---|---|---|---|"]
    for s, d in summary.items():
        fails = ", ".join(f"{k} {v}" for k, v in d["failures"].items()) or "-"
        plan = d["median_timings_s"]["planning_s"]
        cyc = d["median_cycle_time_s"]
        lines.append(f"| {s} | {d['trials']} | {d['successes']} | {100 * d['rate']:.0f}% | "
                     f"{100 * d['ci95'][0]:.0f}-{100 * d['ci95'][1]:.0f}% | {fails} | "
                     f"{'-' if plan is None else f'{plan:.2f}'} | {'-' if cyc is None else f'{cyc:.2f}'} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from sim.states import parse_states

    parser = argparse.ArgumentParser(prog="python -m baselines.perceive_plan_pick.evaluate",
                                     description="Evaluate the classical perceive-plan-pick baseline in the sim.")
    parser.add_argument("--states", default="all")
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--seed-base", type=int, default=1000)
    parser.add_argument("--out", type=Path, default=Path("results/classical"))
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args(argv)
    try:
        states = tuple(parse_states(args.states))
        cfg = EvalConfig(states=states, trials=args.trials, seed_base=args.seed_base)
    except ValueError as exc:
        parser.error(str(exc))
    if args.workers < 1:
        parser.error("--workers must be >= 1")
    logging.basicConfig(level=logging.WARNING)
    args.out.mkdir(parents=True, exist_ok=True)
    cfg_path = args.out / "config.json"
    from baselines.perceive_plan_pick.policy import PickConfig

    cfg_d = {**asdict(cfg), "states": list(states)}
    saved = {**cfg_d, "policy": PickConfig().to_dict()}  # the resolved policy config beside the results
    episodes = args.out / "episodes.jsonl"
    if cfg_path.exists():
        old = json.loads(cfg_path.read_text())
        if {k: v for k, v in old.items() if k not in ("states", "trials")} != \
                json.loads(json.dumps({k: v for k, v in saved.items() if k not in ("states", "trials")})):
            parser.error(f"{args.out} holds results of a different configuration; use another --out")
    cfg_path.write_text(json.dumps(saved, indent=2) + "\n")
    done: dict[tuple[int, int], dict[str, Any]] = {}
    if episodes.exists():
        for line in episodes.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                done[(r["state"], r["seed"])] = r
    jobs = [(s, args.seed_base + i) for s in states for i in range(args.trials) if (s, args.seed_base + i) not in done]
    from tqdm import tqdm

    with tqdm(total=len(jobs), desc="classical", unit="ep") as bar, episodes.open("a") as fh:
        if args.workers == 1:
            runner = _Runner(cfg)
            try:
                for job in jobs:
                    r = runner(job)
                    done[(r["state"], r["seed"])] = r
                    fh.write(json.dumps(r) + "\n")
                    fh.flush()
                    bar.update(1)
            finally:
                runner.close()
        else:
            import multiprocessing as mp

            chunks = [jobs[i:i + 5] for i in range(0, len(jobs), 5)]
            with mp.get_context("spawn").Pool(args.workers) as pool:
                for rs in pool.imap_unordered(_chunk_worker, [(c, cfg_d) for c in chunks]):
                    for r in rs:
                        done[(r["state"], r["seed"])] = r
                        fh.write(json.dumps(r) + "\n")
                        fh.flush()
                    bar.update(len(rs))
    wanted = {(s, args.seed_base + i) for s in states for i in range(args.trials)}
    records = [r for key, r in done.items() if key in wanted]
    summary = summarise(records, states)
    (args.out / "summary.json").write_text(json.dumps({"config": saved, "states": summary}, indent=2) + "\n")
    print(format_table(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
