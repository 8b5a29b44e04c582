#!/bin/bash
# Base 410000 (40 trials per state per training seed): classical with transit stubs, hybrid-dagger3 with the
# rule of docs/results/hybrid-v4-2026-12-17/tuning/rule.json; then the classical pipeline before the stub change.
cd /work/main
RULE=docs/results/hybrid-v4-2026-12-17/tuning/rule.json
C="--states all --trials 40 --workers 1 --timeout 12 --seed 410000 --no-pictures"
laneA() {
  echo "$(date -u +%H:%M:%S) A hybrid+classical seed 0"
  .venv/bin/python compare.py $C --methods hybrid,classical --hybrid-rule $RULE --checkpoints checkpoints-r26/seed0 --out results/r28/h-seed0 > /work/runs/r28-h-seed0.log 2>&1
  echo "$(date -u +%H:%M:%S) A classical before the stub change (worktree of 2dc3f47)"
  (cd /tmp/cl-v3 && /work/main/.venv/bin/python compare.py $C --methods classical --out /work/main/results/r28/classical-v3 > /work/runs/r28-classical-v3.log 2>&1)
}
laneB() {
  for i in 1 2; do echo "$(date -u +%H:%M:%S) B hybrid seed $i"
    .venv/bin/python compare.py $C --methods hybrid --hybrid-rule $RULE --checkpoints checkpoints-r26/seed$i --out results/r28/h-seed$i > /work/runs/r28-h-seed$i.log 2>&1; done
}
laneA & laneB & wait
echo "$(date -u +%H:%M:%S) done"
