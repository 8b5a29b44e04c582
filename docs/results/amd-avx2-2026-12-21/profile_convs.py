import sys, torch
sys.path.insert(0, "bench")
from lerobot_speed import Ours
from learned.epact.config import preset
torch.set_num_threads(1)
mc = preset("cpu", "epact-ee").model
row = Ours(mc, 16, "fp32")
row.train(5)
from torch.profiler import profile, ProfilerActivity
with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as p:
    row.train(10)
for name in ("aten::convolution_backward", "aten::mkldnn_convolution"):
  ev = [e for e in p.key_averages(group_by_input_shape=True) if e.key == name]
  ev.sort(key=lambda e: -e.self_cpu_time_total)
  for e in ev[:12]:
    print(name[6:], f"{e.self_cpu_time_total/1e3/10:8.2f} ms/step n={e.count//10}", str(e.input_shapes)[:110])
