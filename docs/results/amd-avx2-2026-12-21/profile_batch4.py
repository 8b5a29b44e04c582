import sys, torch
sys.path.insert(0, "bench")
from lerobot_speed import Ours
from learned.epact.config import preset
torch.set_num_threads(1)
row = Ours(preset("cpu", "epact-ee").model, 4, "fp32")
row.train(5)
from torch.profiler import profile, ProfilerActivity
with profile(activities=[ProfilerActivity.CPU]) as p:
    row.train(10)
print(p.key_averages().table(sort_by="self_cpu_time_total", row_limit=25))
