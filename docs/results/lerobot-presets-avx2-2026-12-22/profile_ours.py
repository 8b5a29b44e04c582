"""Our ACT training step at a preset (bench/lerobot_speed.py's row, 2 threads) under torch.profiler.

    python docs/results/lerobot-presets-avx2-2026-12-22/profile_ours.py [PRESET [STEPS]]       # cpu 10 (warm-up 5+15)
    python docs/results/lerobot-presets-avx2-2026-12-22/profile_ours.py --lerobot-config [PRESET]   # LeRobot's config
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
args = sys.argv[1:]
config_only = args[:1] == ["--lerobot-config"]
args = args[1:] if config_only else args
preset, steps = (args[0] if args else "cpu"), (int(args[1]) if len(args) > 1 else 10)
mc, batch_size = lerobot_speed.bench_config(preset, {}, None)
if config_only:
    print(json.dumps({**lerobot_speed.lerobot_config(mc, batch_size, 2), "profile_steps": steps}))
    sys.exit()
ours = lerobot_speed.Ours(mc, batch_size, "fp32")
ours.train(5 if steps >= 10 else 1)
if steps >= 10:
    print("median", statistics.median(ours.train(15)))
with profile(activities=[ProfilerActivity.CPU]) as prof:
    ours.train(steps)
print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=22))
