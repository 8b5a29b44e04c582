"""LeRobot's ACT training step at a preset's sizes under torch.profiler (run in LeRobot's environment).

    python docs/results/lerobot-presets-avx2-2026-12-22/profile_ours.py --lerobot-config [PRESET [STEPS]] > cfg.json
    /tmp/lerobot-venv/bin/python docs/results/lerobot-presets-avx2-2026-12-22/profile_lerobot.py "$(cat cfg.json)"
"""
import json
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "bench"))
from lerobot_act_worker import Bench
from torch.profiler import ProfilerActivity, profile

config = json.loads(sys.argv[1])
steps = int(config.get("profile_steps", 10))
bench = Bench(config)
bench.train(5 if steps >= 10 else 1)
if steps >= 10:
    print("median", statistics.median(bench.train(15)))
with profile(activities=[ProfilerActivity.CPU]) as prof:
    bench.train(steps)
print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=22))
