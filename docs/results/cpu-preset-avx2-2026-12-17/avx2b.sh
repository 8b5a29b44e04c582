#!/bin/bash
# cpu preset EPACT-EE alone, 1000 steps, fp32, 2 threads, ATen and oneDNN limited to AVX2
cd /work/main
export ATEN_CPU_CAPABILITY=avx2 ONEDNN_MAX_CPU_ISA=AVX2
date -u +%FT%TZ > /tmp/avx2/start-alone
.venv/bin/python -m learned.epact.train --variant epact-ee --data data/demos-strict --preset cpu --out /tmp/avx2/epact-ee-alone --steps 1000 --set precision=fp32 --threads 2 > /tmp/avx2/epact-ee-alone.log 2>&1
date -u +%FT%TZ > /tmp/avx2/end-alone
