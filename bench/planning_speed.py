"""Planning time per pick of the classical baseline (target: median <= 0.5 s on the 2-core dev machine).

    python bench/planning_speed.py [--states all] [--seeds 10] [--seed-base 100]

Part 1 — per pick in the simulated world: the policy's first step perceives and plans
(collision model, approach search over headings/openings/heights, OMPL transit); the table
gives median and p95 of ``planning_s`` (everything but IK), ``ik_s`` and ``perception_s``.
Part 2 — OMPL alone on a hard synthetic case (a wall between start and goal) per planner.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from robot.validate import nonneg_int, positive_int  # noqa: E402
os.environ.setdefault("OMP_NUM_THREADS", "1")


def _stats(v: list[float]) -> str:
    a = np.asarray(v, dtype=float)
    if a.size == 0:
        return "-"
    return f"{np.median(a):.3f} / {np.percentile(a, 95):.3f}"


def bench_world(states: list[int], seeds: int, seed_base: int) -> None:
    from baselines.perceive_plan_pick.policy import PerceivePlanPickPolicy, PickConfig
    from sim.config import SimConfig
    from sim.world import StrawberryWorld

    world = StrawberryWorld(SimConfig())
    policy = PerceivePlanPickPolicy(world.spec, PickConfig(control_hz=world.control_hz))
    rows = []
    allp: list[float] = []
    for s in states:
        plan, ik, perc, reasons = [], [], [], {}
        for k in range(seeds):
            obs = world.reset(seed=seed_base + k, state=s)
            policy.reset()
            policy.act(obs)
            info = policy.info
            if policy.done:  # gave up during planning
                reasons[info["reason"]] = reasons.get(info["reason"], 0) + 1
            plan.append(info["planning_s"])
            ik.append(info["ik_s"])
            perc.append(info["perception_s"])
        allp += plan
        rows.append((s, _stats(plan), _stats(ik), _stats(perc), ", ".join(f"{r} {n}" for r, n in reasons.items()) or "-"))
    world.close()
    print("| state | planning s (median / p95) | IK s | perception s | gave up at planning |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]} | {r[4]} |")
    print(f"| all | {_stats(allp)} | | | |")


def bench_wall(planners: list[str], runs: int) -> None:
    from baselines.perceive_plan_pick.collision import ArmSpheres, CollisionChecker, VoxelObstacles
    from baselines.perceive_plan_pick.planner import PlannerConfig, PlanningError, ik_goals, plan_joint_motion
    from robot.kinematics import ScaraKinematics

    kin = ScaraKinematics()
    arm = ArmSpheres()
    rng = np.random.default_rng(0)
    c, h = np.array([0.45, 0.0, 0.30]), np.array([0.02, 0.05, 0.2])
    u = rng.uniform(-1, 1, (12000, 3))
    face = rng.integers(0, 3, 12000)
    u[np.arange(12000), face] = np.sign(u[np.arange(12000), face])
    cc = CollisionChecker(arm, VoxelObstacles(c + u * h))
    start = ik_goals(kin, 0.45, -0.16, 0.25, 0.0)[0]
    goals = ik_goals(kin, 0.45, 0.16, 0.25, 0.0)
    print("\n| planner (wall case) | solve s (median / p95) | solved |")
    print("|---|---|---|")
    for name in planners:
        times, ok = [], 0
        for seed in range(runs):
            t0 = time.perf_counter()
            try:
                plan_joint_motion(start, goals, cc.is_valid, arm.spec.joint_lower, arm.spec.joint_upper,
                                  PlannerConfig(planner=name, seed=seed, time_limit_s=5.0),
                                  segment_valid=lambda a, b: cc.segment_valid(a, b))
                ok += 1
            except PlanningError:
                pass
            times.append(time.perf_counter() - t0)
        print(f"| {name} | {_stats(times)} | {ok}/{runs} |", flush=True)


def main() -> int:
    from sim.states import parse_states

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--states", default="all")
    ap.add_argument("--seeds", type=positive_int, default=10)
    ap.add_argument("--seed-base", type=nonneg_int, default=100)
    ap.add_argument("--wall-runs", type=positive_int, default=5)
    ap.add_argument("--planners", default="RRTConnect,RRT,BKPIECE1")
    args = ap.parse_args()
    import logging

    logging.basicConfig(level=logging.ERROR)
    bench_world(parse_states(args.states), args.seeds, args.seed_base)
    bench_wall(args.planners.split(","), args.wall_runs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
