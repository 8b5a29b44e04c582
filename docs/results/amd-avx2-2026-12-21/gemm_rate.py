"""The one-thread fp32 rate of a 1024^3 matrix product (the yardstick for the convolutions' rates in profile.txt)."""
import time

import torch

torch.set_num_threads(1)
a, b = torch.randn(1024, 1024), torch.randn(1024, 1024)
for _ in range(3):
    a @ b
t = time.perf_counter()
for _ in range(20):
    a @ b
print(f"sgemm 1024^3, 1 thread: {2 * 1024 ** 3 / ((time.perf_counter() - t) / 20) / 1e9:.1f} GFLOP/s")
