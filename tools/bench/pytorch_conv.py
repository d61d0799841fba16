"""PyTorch's time for the convolution shapes of `examples/conv_cputime.rs`, forward and
forward + backward (input and weight gradients), no bias: the reference column of BENCHMARKS.md's
per-shape convolution tables.

    OMP_NUM_THREADS=1 python tools/bench/pytorch_conv.py --threads 1 [filter]
    OMP_NUM_THREADS=2 python tools/bench/pytorch_conv.py --threads 2

Prints the median wall time over `--rounds` rounds (each the mean of `--reps` calls after a warm
up) and, at one thread, the process CPU time per call, as ms. Needs only torch.
"""
import argparse
import statistics
import time

import torch
import torch.nn.functional as F

# (name, input NCHW, weight OIHW, stride, padding, dilation), as examples/conv_cputime.rs.
SHAPES = [
    ("3x3_64-64_96x320_b3", (3, 64, 96, 320), (64, 64, 3, 3), 1, 1, 1),
    ("3x3_512-512_d4_24x80_b3", (3, 512, 24, 80), (512, 512, 3, 3), 1, 4, 4),
    ("3x3_256-256_d2_24x80_b1", (1, 256, 24, 80), (256, 256, 3, 3), 1, 2, 2),
    ("7x7s2_3-16_192x640_b1", (1, 3, 192, 640), (16, 3, 7, 7), 2, 3, 1),
    ("1x1_512-64_24x80_b1", (1, 512, 24, 80), (64, 512, 1, 1), 1, 0, 1),
    ("1x1_512-512_24x80_b3", (3, 512, 24, 80), (512, 512, 1, 1), 1, 0, 1),
    ("3x3_32-16_reflpad_192x640_b3", (3, 32, 194, 642), (16, 32, 3, 3), 1, 0, 1),
    # Direct-path 3×3 layers of the training step at 24×80 .. 96×320.
    ("wg_128-128_24x80_b3", (3, 128, 24, 80), (128, 128, 3, 3), 1, 1, 1),
    ("wg_128-128_48x160_b3", (3, 128, 48, 160), (128, 128, 3, 3), 1, 1, 1),
    ("wg_256-128_48x160_b3", (3, 256, 48, 160), (128, 256, 3, 3), 1, 1, 1),
    ("wg_64-128_48x160_b3", (3, 64, 48, 160), (128, 64, 3, 3), 1, 1, 1),
    ("wg_128-64_96x320_b3", (3, 128, 96, 320), (64, 128, 3, 3), 1, 1, 1),
]


def timed(f, reps, rounds):
    f()
    walls, cpus = [], []
    for _ in range(rounds):
        c0, w0 = time.process_time(), time.perf_counter()
        for _ in range(reps):
            f()
        walls.append((time.perf_counter() - w0) / reps * 1e3)
        cpus.append((time.process_time() - c0) / reps * 1e3)
    return statistics.median(walls), statistics.median(cpus)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("filter", nargs="?", default="")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    print(f"torch {torch.__version__}, capability {torch.backends.cpu.get_cpu_capability()}, "
          f"{torch.get_num_threads()} thread(s)")
    print("| shape | pass | wall ms | CPU ms |")
    print("|---|---|---|---|")
    g = torch.Generator().manual_seed(0)
    for name, xs, ws, s, p, d in SHAPES:
        if a.filter not in name:
            continue
        x = (torch.rand(xs, generator=g) * 2 - 1).requires_grad_(True)
        w = ((torch.rand(ws, generator=g) * 2 - 1) * 0.1).requires_grad_(True)
        y0 = F.conv2d(x, w, None, s, p, d)
        gy = torch.rand(y0.shape, generator=g) * 2 - 1

        def fwd():
            with torch.no_grad():
                F.conv2d(x, w, None, s, p, d)

        def fwd_bwd():
            x.grad = None
            w.grad = None
            F.conv2d(x, w, None, s, p, d).backward(gy)

        for label, f in [("fwd", fwd), ("fwd+bwd", fwd_bwd)]:
            wall, cpu = timed(f, a.reps, a.rounds)
            print(f"| {name} | {label} | {wall:.2f} | {cpu:.2f} |")


if __name__ == "__main__":
    main()
