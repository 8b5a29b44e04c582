"""Our ACT training step at the cpu preset (bench/lerobot_speed.py's row, 2 threads) under torch.profiler.

    python docs/results/lerobot-presets-avx2-2026-12-22/profile_ours.py                    # the profile
    python docs/results/lerobot-presets-avx2-2026-12-22/profile_ours.py --lerobot-config   # LeRobot's side's config
"""
import json
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
import lerobot_speed
import torch
from torch.profiler import ProfilerActivity, profile

torch.set_num_threads(2)
mc, batch_size = lerobot_speed.bench_config("cpu", {}, None)
if sys.argv[1:] == ["--lerobot-config"]:
    print(json.dumps(lerobot_speed.lerobot_config(mc, batch_size, 2)))
    sys.exit()
ours = lerobot_speed.Ours(mc, batch_size, "fp32")
ours.train(5)
print("median", statistics.median(ours.train(15)))
with profile(activities=[ProfilerActivity.CPU]) as prof:
    ours.train(10)
print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=22))
