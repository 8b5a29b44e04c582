"""One-thread fp32 rates: a 1024^3 matrix product, and the cpu preset's 3x3 convolution shapes."""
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
