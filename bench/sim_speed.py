"""Control steps per second of the simulated world: physics only, and with both wrist cameras.

    python bench/sim_speed.py [--steps 150] [--state 3]

Prints a table (wall-clock rate, and the rate per CPU second of this single-threaded process,
which is what one core delivers even when other jobs share the machine); the goal is >= 30 steps/s (real time at 30 Hz) on one core with both cameras at
the default resolution. Each row runs a fresh world on the same (state, seed) with a slow
scripted sweep of the arm in front of the cluster; observe() renders every step when cameras
are on.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from robot.rollout import MaxSteps, rollout
from sim.config import SimConfig
from sim.world import StrawberryWorld


class Sweep:
    """A slow sinusoidal sweep of the arm in front of the cluster, ``steps`` control steps long."""

    def __init__(self, steps: int) -> None:
        self.steps = steps

    def reset(self) -> None:
        self.k, self.q0 = 0, None

    def act(self, obs) -> np.ndarray:  # type: ignore[no-untyped-def]
        if self.q0 is None:
            self.q0 = obs.qpos.copy()
        q = self.q0 + np.array([0.08, -0.08, 0.01, 0.0]) * np.sin(2 * np.pi * self.k / self.steps)
        self.k += 1
        return np.append(q, 0.03)


def measure(cfg: SimConfig, state: int, seed: int, steps: int) -> tuple[float, float]:
    """(steps per wall-clock second, steps per CPU second of this process)."""
    with StrawberryWorld(cfg) as w:
        w.reset(seed=seed, state=state)
        t0, c0 = time.perf_counter(), time.process_time()
        rollout(w, Sweep(steps), [MaxSteps(steps)])
        return steps / (time.perf_counter() - t0), steps / (time.process_time() - c0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--state", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    default = SimConfig()
    rows = [
        ("physics only", SimConfig(cameras=())),
        (f"both cameras {default.image_width}x{default.image_height}", default),
        ("both cameras 640x480", SimConfig(image_width=640, image_height=480)),
    ]
    print(f"state {args.state}, seed {args.seed}, {args.steps} control steps at {default.control_hz:g} Hz "
          f"({default.substeps} physics steps each)")
    print(f"{'configuration':<28} {'steps/s (wall)':>15} {'steps/s (CPU)':>14} {'x real time (CPU)':>18}")
    for name, cfg in rows:
        wall, cpu = measure(cfg, args.state, args.seed, args.steps)
        print(f"{name:<28} {wall:>15.1f} {cpu:>14.1f} {cpu / cfg.control_hz:>18.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
