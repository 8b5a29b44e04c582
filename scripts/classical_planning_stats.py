"""Planning time per episode of the classical picker, from the evaluator's episodes.jsonl files.

    python scripts/classical_planning_stats.py DIR [DIR ...] [--trials-per-state 20]

Everything the picker planned in an episode (``policy.planning_s``: approach search, transit,
further viewpoints, separation primitives, re-attempts; and ``ik_s``), median and p95 per state
and over all, with at most ``--trials-per-state`` episodes of each state (so a state evaluated
with more trials does not dominate the pooled figures); the median cycle time of the successes.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def load(dirs: list[Path], per_state: int) -> list[dict]:
    rows: list[dict] = []
    for d in dirs:
        for line in (d / "episodes.jsonl").read_text().splitlines():
            rows.append(json.loads(line))
    rows.sort(key=lambda r: (r["state"], r["seed"]))
    kept, count = [], {}
    for r in rows:
        count[r["state"]] = count.get(r["state"], 0) + 1
        if count[r["state"]] <= per_state:
            kept.append(r)
    return kept


def _mp(v: list[float]) -> str:
    a = np.asarray(v, dtype=float)
    return f"{np.median(a):.3f} / {np.percentile(a, 95):.3f}" if a.size else "-"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("dirs", nargs="+", type=Path)
    p.add_argument("--trials-per-state", type=int, default=20)
    args = p.parse_args(argv)
    rows = load(args.dirs, args.trials_per_state)
    print("| state | episodes | planning s per episode (median / p95) | planning + IK s (median / p95) |")
    print("|---|---|---|---|")
    for s in sorted({r["state"] for r in rows}):
        rs = [r for r in rows if r["state"] == s]
        print(f"| {s} | {len(rs)} | {_mp([r['policy']['planning_s'] for r in rs])} | "
              f"{_mp([r['policy']['planning_s'] + r['policy']['ik_s'] for r in rs])} |")
    print(f"| all | {len(rows)} | {_mp([r['policy']['planning_s'] for r in rows])} | "
          f"{_mp([r['policy']['planning_s'] + r['policy']['ik_s'] for r in rows])} |")
    cyc = [r["cycle_time_s"] for r in rows if r["category"] == "success"]
    print(f"\nsuccessful picks: {len(cyc)}; median cycle time {np.median(cyc):.2f} s" if cyc else "\nno successes")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
