import sys, torch
sys.path.insert(0, "bench")
from lerobot_speed import Ours
from learned.epact.config import preset
torch.set_num_threads(1)
for bs in (16, 8, 4):
    row = Ours(preset("cpu", "epact-ee").model, bs, "fp32")
    row.train(5); ts = row.train(20); ts.sort()
    print(bs, f"median {ts[10]:.3f} s/step")
