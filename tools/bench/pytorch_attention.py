"""PyTorch reference timings for the attention shapes of issue 4 (N = 1920, d = 64, dv 64 and 512,
batch 1): fused SDPA forward and forward+backward, median of repeated runs, at 1 and 2 threads.
Used for BENCHMARKS.md "Attention"; needs torch, not part of CI."""
import sys, time, torch
import torch.nn.functional as F
def med(f, reps=30):
    for _ in range(3): f()
    ts = []
    for _ in range(reps):
        t = time.perf_counter(); f(); ts.append(time.perf_counter() - t)
    ts.sort(); return ts[len(ts)//2] * 1e3
for th in (1, 2):
    torch.set_num_threads(th)
    for dv in (64, 512):
        q = torch.randn(1, 1920, 64, requires_grad=True)
        k = torch.randn(1, 1920, 64, requires_grad=True)
        v = torch.randn(1, 1920, dv, requires_grad=True)
        g = torch.randn(1, 1920, dv)
        def fwd():
            with torch.no_grad():
                F.scaled_dot_product_attention(q, k, v)
        def fb():
            o = F.scaled_dot_product_attention(q, k, v); o.backward(g)
        print(f"threads {th} dv {dv}: fwd {med(fwd):.2f} ms  fwd+bwd {med(fb):.2f} ms", flush=True)
