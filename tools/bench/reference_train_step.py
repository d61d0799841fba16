"""Times the official TC-Depth training step (Trainer.process_batch + backward + Adam step, batch 1,
every loss of its default options, the Monodepth2 teacher on) on random inputs: the reference
column of BENCHMARKS.md's training-step table.

Run from the root of a checkout of github.com/DaoyiG/TC-Depth, with torch and torchvision
installed (CPU):

    OMP_NUM_THREADS=2 python reference_train_step.py --threads 2 --steps 6

The trainer is built without its data loaders and loggers (their modules are stubbed), the
encoders start from random weights (no downloads), and `.cuda()` is the identity. The first step
is a warm-up; the median of the rest is printed with the peak RSS.
"""
import sys, types, time, argparse, os, resource
# the checkout's modules (networks, trainer, ...) from the working directory, wherever this file is
sys.path.insert(0, os.getcwd())
ap = argparse.ArgumentParser()
ap.add_argument("--threads", type=int, default=1)
ap.add_argument("--steps", type=int, default=6)
ap.add_argument("--height", type=int, default=192)
ap.add_argument("--width", type=int, default=640)
a = ap.parse_args()
# stubs for modules only logging needs
for name in ["six", "six.moves", "six.moves.urllib", "matplotlib", "matplotlib.cm", "torch.utils.tensorboard", "datasets", "skimage", "skimage.transform"]:
    m = types.ModuleType(name); sys.modules[name] = m
sys.modules["six.moves"].urllib = sys.modules["six.moves.urllib"]
sys.modules["torch.utils.tensorboard"].SummaryWriter = lambda *x, **k: None
import torch
torch.set_num_threads(a.threads)
torch.Tensor.cuda = lambda self, *x, **k: self  # the reference calls .cuda() in its loss; CPU here
import networks
orig = networks.DRNEncoder
networks.DRNEncoder = lambda pretrained=True: orig(pretrained=False)
import trainer as T
from options import MonodepthOptions
src = open(T.__file__).read()
opt = MonodepthOptions().parser.parse_args([
    "--no_cuda", "--weights_init", "scratch", "--batch_size", "1", "--height", str(a.height), "--width", str(a.width),
    "--reference_weights_folder", "/nonexistent", "--data_path", "/nonexistent", "--log_dir", "/tmp/refstep_log"])
# build the trainer without its data loaders and loggers
init = T.Trainer.__init__
code = init.__code__
import inspect
s = inspect.getsource(init)
start = s.index("        # data"); end = s.index("        if not self.opt.no_ssim")
s = s[:start] + s[end:]
end2 = s.index("        self.depth_metric_names")
s = s[:end2] + "\n"
s = "\n".join(l[4:] for l in s.splitlines())
s = s.replace("np.linalg.pinv(K_latent)", "np.linalg.pinv(K_latent.numpy())")
ns = dict(vars(T))
exec(s, ns)
tr = T.Trainer.__new__(T.Trainer)
ns["__init__"](tr, opt)
tr.epoch = 0; tr.step = 0
tr.set_train()
print("motion masking begin", opt.motion_masking_begin, "scales", opt.scales, "geo", opt.use_geo, file=sys.stderr)
H, W = a.height, a.width
g = torch.Generator().manual_seed(0)
def batch():
    inp = {}
    for f in [0, -1, 1]:
        for sc in range(4):
            img = torch.rand(1, 3, H // 2**sc, W // 2**sc, generator=g)
            inp[("color", f, sc)] = img; inp[("color_aug", f, sc)] = img.clone()
    for sc in range(4):
        K = torch.tensor([[0.58 * W / 2**sc, 0, 0.5 * W / 2**sc, 0], [0, 1.92 * H / 2**sc, 0.5 * H / 2**sc, 0], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=torch.float32).unsqueeze(0)
        inp[("K", sc)] = K; inp[("inv_K", sc)] = torch.linalg.pinv(K)
    return inp
times = []
for i in range(a.steps):
    inp = batch()
    t0 = time.perf_counter()
    outputs, losses = tr.process_batch(inp)
    tr.model_optimizer.zero_grad()
    losses["loss"].backward()
    tr.model_optimizer.step()
    times.append(time.perf_counter() - t0)
    print(f"step {i}: {times[-1]:.2f} s  loss {losses['loss'].item():.4f}", file=sys.stderr, flush=True)
ts = sorted(times[1:])
med = ts[len(ts)//2] if len(ts) % 2 else 0.5*(ts[len(ts)//2-1]+ts[len(ts)//2])
print(f"threads {a.threads} {H}x{W}: median {med:.2f} s (min {ts[0]:.2f}, max {ts[-1]:.2f}) over {len(ts)} steps after one warm-up; "
      f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss/1048576:.2f} GiB; torch {torch.__version__} {torch.backends.cpu.get_cpu_capability()}")
