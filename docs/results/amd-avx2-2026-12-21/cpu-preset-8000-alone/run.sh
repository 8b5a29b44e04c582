#!/bin/bash
cd /work/main
date -u +%FT%TZ > /tmp/full/start
.venv/bin/python -m learned.epact.train --variant epact-ee --cameras wrist_up,wrist_down --data data/quickstart/demos --preset cpu --out /tmp/full/epact-ee -q > /tmp/full/epact-ee.log 2>&1
echo rc=$? >> /tmp/full/epact-ee.log
date -u +%FT%TZ > /tmp/full/end
