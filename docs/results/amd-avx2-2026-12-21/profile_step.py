"""The cpu preset's training step timed, then profiled (argv: threads, variant). Run from the repository root."""
import sys, torch
sys.path.insert(0, "bench")
from lerobot_speed import Ours
from learned.epact.config import preset
torch.set_num_threads(int(sys.argv[1]) if len(sys.argv) > 1 else 1)
variant = sys.argv[2] if len(sys.argv) > 2 else "epact-ee"
mc = preset("cpu", variant).model
row = Ours(mc, 16, "fp32")
row.train(5)
ts = row.train(20); print("median step", sorted(ts)[10], "mean", sum(ts)/20)
from torch.profiler import profile, ProfilerActivity
with profile(activities=[ProfilerActivity.CPU]) as p:
    row.train(10)
print(p.key_averages().table(sort_by="self_cpu_time_total", row_limit=30))
