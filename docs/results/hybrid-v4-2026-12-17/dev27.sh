#!/bin/bash
# Development episodes for the hybrid rule: round-3 EPACT-EE (threshold 0) and classical on dev bases 50020, 50040.
cd /work/main
lane() {
  local s=$1 cb=$2
  for b in 50020 50040; do
    .venv/bin/python compare.py --states all --trials 20 --seed $b --methods hybrid --hybrid-threshold 0 \
      --checkpoints checkpoints-r26/seed$s --timeout 12 --no-pictures --workers 1 --out results/dev-dagger3-$b/seed$s > /tmp/dbg/dev27-s$s-$b.log 2>&1
  done
  .venv/bin/python compare.py --states all --trials 20 --seed $cb --methods classical --timeout 12 --no-pictures --workers 1 \
    --out results/dev-classical-v3-$cb > /tmp/dbg/dev27-cl-$cb.log 2>&1
}
date -u +%FT%TZ > /tmp/dbg/dev27.start
lane 0 50020 &
lane 1 50040 &
wait
date -u +%FT%TZ > /tmp/dbg/dev27.end
