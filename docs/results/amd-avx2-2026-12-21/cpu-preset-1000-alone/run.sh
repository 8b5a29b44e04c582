#!/bin/bash
cd /work/main
date -u +%FT%TZ > /tmp/alone/start
.venv/bin/python -m learned.epact.train --variant epact-ee --cameras wrist_up,wrist_down --data data/quickstart/demos --preset cpu --out /tmp/alone/epact-ee --steps 1000 --threads 2 -q > /tmp/alone/epact-ee.log 2>&1
date -u +%FT%TZ > /tmp/alone/end
