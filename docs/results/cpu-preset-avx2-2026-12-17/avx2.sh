#!/bin/bash
# cpu preset, 1000 steps, fp32, with ATen and oneDNN limited to AVX2 (emulating a CPU without AVX-512 / bf16)
cd /work/main
export ATEN_CPU_CAPABILITY=avx2 ONEDNN_MAX_CPU_ISA=AVX2
date -u +%FT%TZ > /tmp/avx2/start
for v in epact-ee act; do
  .venv/bin/python -m learned.epact.train --variant $v --data data/demos-strict --preset cpu --out /tmp/avx2/$v --steps 1000 --set precision=fp32 --threads 1 > /tmp/avx2/$v.log 2>&1 &
done
wait
date -u +%FT%TZ > /tmp/avx2/end
