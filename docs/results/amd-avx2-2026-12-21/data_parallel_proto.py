"""Feasibility: one cpu-preset training step split over 2 processes (batch 8 each, 1 thread, gloo all-reduce)
against one process at batch 16 and 2 threads. Synthetic batch, fp32. Run from the repository root."""
import os, sys, time
import torch, torch.distributed as dist, torch.multiprocessing as mp
sys.path.insert(0, "bench"); sys.path.insert(0, ".")
from lerobot_speed import Ours
from learned.epact.config import preset
from learned.epact.train import batch_to_device
STEPS = 25

def step_fn(row, allreduce):
    b = batch_to_device(row.batch, row.device)
    losses = row.model.loss(b)
    row.opt.zero_grad(set_to_none=True)
    losses["loss"].backward()
    if allreduce:
        grads = [p.grad for p in row.model.parameters() if p.grad is not None]
        flat = torch._utils._flatten_dense_tensors(grads)
        dist.all_reduce(flat); flat /= dist.get_world_size()
        for g, f in zip(grads, torch._utils._unflatten_dense_tensors(flat, grads)):
            g.copy_(f)
    torch.nn.utils.clip_grad_norm_(row.model.parameters(), 10.0, foreach=True)
    row.opt.step()

def worker(rank, world, q):
    torch.set_num_threads(1)
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT="29533")
    dist.init_process_group("gloo", rank=rank, world_size=world)
    row = Ours(preset("cpu", "epact-ee").model, 8, "fp32")
    for _ in range(5): step_fn(row, True)
    dist.barrier(); t = time.perf_counter()
    for _ in range(STEPS): step_fn(row, True)
    dist.barrier(); q.put((rank, (time.perf_counter() - t) / STEPS))
    dist.destroy_process_group()

if __name__ == "__main__":
    torch.set_num_threads(2)
    row = Ours(preset("cpu", "epact-ee").model, 16, "fp32")
    for _ in range(5): step_fn(row, False)
    t = time.perf_counter()
    for _ in range(STEPS): step_fn(row, False)
    print(f"one process, batch 16, 2 threads: {(time.perf_counter() - t) / STEPS:.3f} s/step")
    del row
    ctx = mp.get_context("spawn"); q = ctx.Queue()
    ps = [ctx.Process(target=worker, args=(r, 2, q)) for r in range(2)]
    [p.start() for p in ps]; [p.join() for p in ps]
    print("two processes, batch 8 each, 1 thread, all-reduce:", sorted(q.get() for _ in range(2)))
