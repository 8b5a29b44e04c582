#!/bin/bash
# Classical pipeline with other berries' stubs in the transit model, on the development bases.
cd /work/main
for b in 50000 50020 50040 50060; do
  .venv/bin/python compare.py --states all --trials 20 --seed $b --methods classical --timeout 12 --no-pictures --workers 2 \
    --out results/dev-classical-v4-$b > /tmp/dbg/dev-v4-$b.log 2>&1
done
date -u +%FT%TZ > /tmp/dbg/dev-v4.end
