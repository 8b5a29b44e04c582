"""The trainer's step with channels-last backbones (as shipped) against NCHW ones, in turns in one process, fp32.

    python docs/results/lerobot-presets-avx2-2026-12-22/layout_ab.py THREADS cpu|issue|paper STEPS ROUNDS
"""
import statistics
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT)); sys.path.insert(0, str(ROOT / "bench"))
from lerobot_speed import ISSUE_CONFIG, Ours

import learned.epact.model as M
from learned.epact.config import preset
from robot.model import CAMERA_NAMES

threads = int(sys.argv[1]); which = sys.argv[2]; steps = int(sys.argv[3]) if len(sys.argv) > 3 else 5
torch.set_num_threads(threads)
if which == "cpu":
    mc = preset("cpu", "epact-ee", CAMERA_NAMES, precision="fp32").model; bs = 16
elif which == "issue":
    mc = preset("cpu", "act", CAMERA_NAMES, **ISSUE_CONFIG).model; bs = 16
elif which == "paper":
    mc = preset("paper", "epact-ee", CAMERA_NAMES).model; bs = 8
rows = {}
orig_fwd = M.ImageBackbone.forward
def nchw_fwd(self, image):
    return self.body((image - self.mean) / self.std)
for name in ("CL", "NCHW"):
    torch.manual_seed(0)
    if name == "NCHW":
        M.ImageBackbone.forward = nchw_fwd
        o = Ours(mc, bs, "fp32")
        o.model.to(memory_format=torch.contiguous_format)
        for p in o.model.parameters():
            assert p.is_contiguous()
    else:
        M.ImageBackbone.forward = orig_fwd
        o = Ours(mc, bs, "fp32")
    rows[name] = (o, M.ImageBackbone.forward)
    M.ImageBackbone.forward = orig_fwd
for name, (o, fwd) in rows.items():
    M.ImageBackbone.forward = fwd; o.train(1)
res = {k: [] for k in rows}
for r in range(int(sys.argv[4]) if len(sys.argv) > 4 else 5):
    for name, (o, fwd) in rows.items():
        M.ImageBackbone.forward = fwd
        res[name] += o.train(steps)
for k, v in res.items():
    print(which, threads, k, "median %.4f s/step" % statistics.median(v))
print("ratio NCHW/CL %.3f" % (statistics.median(res["NCHW"]) / statistics.median(res["CL"])))
