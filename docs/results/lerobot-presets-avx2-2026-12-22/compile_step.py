"""The trainer's step with the loss compiled (torch.compile, inductor, forward and backward) against eager, at the
cpu preset in fp32 (EPACT-EE, two cameras, batch 16): one gradient comparison, then step times in turns.

    python docs/results/lerobot-presets-avx2-2026-12-22/compile_step.py THREADS DROPOUT
"""
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT)); sys.path.insert(0, str(ROOT / "bench"))
import numpy as np
import torch

threads = int(sys.argv[1]); dropout = float(sys.argv[2])
torch.set_num_threads(threads)
import lerobot_speed as L

from learned.epact.config import preset
from learned.epact.model import EpactModel
from learned.epact.train import batch_to_device, make_optimizer, training_step
from robot.model import CAMERA_NAMES

mc = preset("cpu", "epact-ee", CAMERA_NAMES, dropout=dropout).model
torch.manual_seed(0)
model = EpactModel(mc)
model.normalizer.fit({k: {'mean': np.zeros(n), 'std': np.ones(n)} for k, n in (('qpos', 4), ('action', 5), ('end_pose', 6))})
raw = L.synthetic_batch(mc, 16)
batch = batch_to_device(raw, torch.device("cpu"))
def grads(loss_fn):
    model.zero_grad(set_to_none=True)
    torch.manual_seed(1)
    loss = loss_fn(batch)["loss"]; loss.backward()
    return float(loss.detach()), [p.grad.clone() for p in model.parameters() if p.grad is not None]
l0, g0 = grads(model.loss)
t = time.perf_counter()
closs = torch.compile(model.loss)
l1, g1 = grads(closs)
print("compile+first step %.1f s" % (time.perf_counter() - t))
rel = max(float((a - b).norm() / (a.norm() + 1e-12)) for a, b in zip(g0, g1))
names = [n for n, p in model.named_parameters() if p.grad is not None]
rels = sorted(((float((a - b).norm() / (a.norm() + 1e-12)), float(a.norm()), n) for a, b, n in zip(g0, g1, names)), reverse=True)
flat0, flat1 = torch.cat([a.flatten() for a in g0]), torch.cat([b.flatten() for b in g1])
print("loss eager %.6f compiled %.6f; whole-gradient relative difference %.2e; finite %s" % (
    l0, l1, float((flat0 - flat1).norm() / flat0.norm()), all(bool(torch.isfinite(b).all()) for b in g1)))
print("largest per-tensor relative differences (rel, eager grad norm, tensor):", [(f"{r:.1e}", f"{g:.1e}", n) for r, g, n in rels[:4]])
tc = preset("cpu").train
opt = make_optimizer(model, tc.lr, tc.lr_backbone, tc.weight_decay, torch.device("cpu"))
def step(loss_fn):
    orig = model.loss
    model.loss = loss_fn
    try:
        t = time.perf_counter()
        b = batch_to_device(raw, torch.device("cpu"))
        training_step(model, opt, b, 10.0, "fp32", torch.device("cpu"))
        return time.perf_counter() - t
    finally:
        model.loss = orig
eager_loss = model.loss
for _ in range(3): step(eager_loss); step(closs)
res = {"eager": [], "compiled": []}
for r in range(6):
    res["eager"] += [step(eager_loss) for _ in range(5)]
    res["compiled"] += [step(closs) for _ in range(5)]
for k, v in res.items(): print(k, "median %.4f s/step" % statistics.median(v))
print("ratio compiled/eager %.3f" % (statistics.median(res["compiled"]) / statistics.median(res["eager"])))
