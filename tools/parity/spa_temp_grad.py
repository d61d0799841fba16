"""Investigation of the `spa_temp_grad` parity case with PyTorch (not used by CI).

Rebuilds the case from its formulas (README.md weights, MANIFEST.md feature input X, the stored
ref_disp and inv_K_latent), evaluates the spatial-temporal module of spec §2.5-2.7 in train-mode
BatchNorm with a functional PyTorch model written from the spec, and compares outputs and gradients
with the fixture, in float32 and float64. Findings (torch 2.15.0, see README "Parity"): this
reproduces the fixture's gradients, but they are not the derivative of the forward, because CPU
train-mode BatchNorm backward misreads a batch-1 gradient that arrives through
``.view(B, C, N).permute(0, 2, 1)`` (the temporal attention's query).

    --fd                  float64 central difference of dL/dgamma0
    --bn-grad-contiguous  hook that makes each BN output's gradient contiguous (the workaround)
    --write-corrected DIR a one-case parity dir with the workaround's float32 gradients, for
                          TCDEPTH_PARITY_DIR=DIR TCDEPTH_PARITY_ONLY=spa_temp_grad cargo test --release --test suite parity::
    --write-reference DIR write (only) the workaround's gradients, same names and sampling as the
                          fixture, into the corrected-reference dir DIR (implies --fd); this is how
                          tests/data/parity_corrected/spa_temp_grad.safetensors was made
    --detach-query        detach the query path (the earlier experiment)

    /work/venv-torch/bin/python tools/parity/spa_temp_grad.py --fd [--bn-grad-contiguous]
    /work/venv-torch/bin/python tools/parity/spa_temp_grad.py --write-reference tests/data/parity_corrected
"""

import argparse
import json
import math
import os

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.numpy import load_file
from safetensors.torch import save_file

import corrected as corrected_dir

M64 = (1 << 64) - 1
PHI = 0.6180339887498949


def fnv1a64(s):
    h = 0xCBF29CE484222325
    for byte in s.encode():
        h = ((h ^ byte) * 0x100000001B3) & M64
    return h


def mix64(z):
    """SplitMix64 finaliser on a uint64 numpy array (wrapping arithmetic)."""
    with np.errstate(over="ignore"):
        z = z ^ (z >> np.uint64(30))
        z = z * np.uint64(0xBF58476D1CE4E5B9)
        z = z ^ (z >> np.uint64(27))
        z = z * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
    return z


def hwave(key, n):
    i = np.arange(n, dtype=np.uint64)
    with np.errstate(over="ignore"):
        z = np.uint64(fnv1a64(key)) + (i + np.uint64(1)) * np.uint64(0x9E3779B97F4A7C15)
    u = (mix64(z) >> np.uint64(11)).astype(np.float64) / 2.0**53
    return np.sin(2 * np.pi * u)


def wave(key, n):
    phase = (fnv1a64(key) >> 11) / 2.0**53
    x = phase + np.arange(n, dtype=np.float64) * PHI
    return np.sin(2 * np.pi * (x - np.floor(x)))


def param_value(key, name, shape):
    n = int(np.prod(shape))
    h = hwave(key, n)
    if len(shape) == 4:
        v = h * math.sqrt(4.0 / (shape[1] * shape[2] * shape[3]))
    elif name.endswith(".bias"):
        v = 0.1 * h
    elif name.endswith(".weight"):
        v = 1.0 + 0.1 * h
    else:
        raise ValueError(name)
    return torch.from_numpy(v.astype(np.float32).reshape(shape))


def param_shapes(ch=512, dk=64, blocks=3):
    """named_parameters() of Spatial_Temp_Module(ch, ch, scale=ch/dk), without the constants."""
    out = []
    for b in range(blocks):
        s = f"module.{b}.spatial_attn"
        out += [(f"{s}.value_conv.weight", (ch, ch, 1, 1)), (f"{s}.value_conv.bias", (ch,))]
        for br, cin in (("context_conv", ch), ("ca_conv", ch), ("conv1", 2 * ch)):
            out += [(f"{s}.{br}.0.weight", (ch, cin, 1, 1)), (f"{s}.{br}.0.bias", (ch,))]
            out += [(f"{s}.{br}.1.weight", (ch,)), (f"{s}.{br}.1.bias", (ch,))]
        t = f"module.{b}.temp_attn"
        out += [(f"{t}.f_key.0.weight", (dk, ch, 1, 1)), (f"{t}.f_key.0.bias", (dk,))]
        out += [(f"{t}.f_key.1.weight", (dk,)), (f"{t}.f_key.1.bias", (dk,))]
        out += [(f"{t}.f_value.weight", (dk, ch, 1, 1)), (f"{t}.f_value.bias", (dk,))]
        out += [(f"{t}.f_out.weight", (ch, dk, 1, 1)), (f"{t}.f_out.bias", (ch,))]
        out += [(f"{t}.fuse_layer.weight", (ch, 2 * ch, 1, 1)), (f"{t}.fuse_layer.bias", (ch,))]
    return out


def make_params(dtype):
    p = {n: param_value(f"spa_temp/{n}", n, s).to(dtype) for n, s in param_shapes()}
    for b in range(3):
        p[f"module.{b}.spatial_attn.gamma"] = torch.full((1,), 0.7, dtype=torch.float32).to(dtype)
    for v in p.values():
        v.requires_grad_(True)
    return p


def distance_from_ref_disp(ref_disp, inv_k):
    """§2.5.1: depth = 1/r, P = depth·K⁻¹(u, v, 1), explicit-difference norms, (V, N, N)."""
    v, _, h, w = ref_disp.shape
    ys, xs = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    pix = torch.stack([xs.flatten(), ys.flatten(), torch.ones(h * w, dtype=torch.long)], 0)
    cam = inv_k[0, :3, :3] @ pix.to(inv_k.dtype)  # (3, N)
    pts = (1.0 / ref_disp).view(v, 1, h * w) * cam  # (V, 3, N)
    return torch.norm(pts.unsqueeze(3) - pts.unsqueeze(2), p=2, dim=1)


def conv(x, p, name):
    return F.conv2d(x, p[name + ".weight"], p[name + ".bias"])


# Work around the CPU BatchNorm backward defect (see README "Parity"): make the incoming gradient
# NCHW-contiguous before it reaches native_batch_norm_backward.
BN_GRAD_CONTIGUOUS = False


def conv_bn(x, p, name):
    y = conv(x, p, name + ".0")
    y = F.batch_norm(y, None, None, p[name + ".1.weight"], p[name + ".1.bias"], training=True, eps=1e-5)
    if BN_GRAD_CONTIGUOUS and y.requires_grad:
        y.register_hook(lambda g: g.contiguous())
    return y


def bn_backward_defect():
    """Relative error of train-mode BN's input gradient when the output is read through
    ``.view(1, C, N).permute(0, 2, 1)`` (batch 1), against the same gradient passed contiguous."""
    x = torch.randn(1, 64, 24, 80, dtype=torch.float64)
    w = torch.randn(1, 24 * 80, 64, dtype=torch.float64)
    grads = []
    for contiguous in (False, True):
        xx = x.clone().requires_grad_(True)
        y = F.batch_norm(xx, None, None, training=True)
        if contiguous:
            y.register_hook(lambda g: g.contiguous())
        (y.view(1, 64, -1).permute(0, 2, 1) * w).sum().backward()
        grads.append(xx.grad)
    return ((grads[0] - grads[1]).abs().max() / grads[1].abs().max()).item()


def spatial(x, kernel, colsum, p, pre):
    """§2.5.2 on x (3B, C, h, w)."""
    m, ch, h, w = x.shape
    v = conv(x, p, pre + ".value_conv").view(m, ch, h * w)
    z = (torch.bmm(v, kernel) / colsum).view(m, ch, h, w)
    y = conv_bn(torch.cat([conv_bn(z, p, pre + ".ca_conv"), conv_bn(x, p, pre + ".context_conv")], 1), p, pre + ".conv1")
    return p[pre + ".gamma"] * y + x


def temporal(x, p, pre, detach_query=False):
    """§2.6 on x (B, 3, C, h, w)."""
    b, nv, ch, h, w = x.shape
    dk = p[pre + ".f_key.0.weight"].shape[0]
    outs, maps = [], []
    for i in range(nv):
        xi = x[:, i]
        q = conv_bn(xi, p, pre + ".f_key").view(b, dk, h * w).transpose(1, 2)
        if detach_query:
            q = q.detach()
        acc = 0
        for j in (k for k in range(nv) if k != i):
            k = conv_bn(x[:, j], p, pre + ".f_key").view(b, dk, h * w)
            val = conv(x[:, j], p, pre + ".f_value").view(b, dk, h * w).transpose(1, 2)
            att = torch.softmax(torch.matmul(q, k) * dk**-0.5, dim=-1)
            ctx = torch.matmul(att, val).transpose(1, 2).reshape(b, dk, h, w)
            acc = acc + conv(ctx, p, pre + ".f_out")
            if i == 0:
                maps.append(att.unsqueeze(1))
        outs.append((xi + conv(torch.cat([xi, acc], 1), p, pre + ".fuse_layer")).unsqueeze(1))
    return torch.cat(outs, 1), torch.cat(maps, 1)


def forward(x, dist, p, detach_query=False):
    """Spatial_Temp_Module math; x (B, 3, C, h, w), dist (B·3, N, N)."""
    b, nv, ch, h, w = x.shape
    kernel = torch.exp(-dist / (2 * 0.25))
    colsum = kernel.sum(1, keepdim=True)
    y = x
    tmaps = None
    for blk in range(3):
        y = spatial(y.reshape(b * nv, ch, h, w), kernel, colsum, p, f"module.{blk}.spatial_attn").view(b, nv, ch, h, w)
        y, maps = temporal(y, p, f"module.{blk}.temp_attn", detach_query)
        tmaps = maps if tmaps is None else tmaps
    return y, kernel.view(b, nv, h * w, h * w)[:, 0], tmaps


def rel(a, b):
    a, b = np.asarray(a, np.float64).ravel(), np.asarray(b, np.float64).ravel()
    return np.abs(a - b).max() / max(np.abs(b).max(), 1e-30)


def sample(t, stride):
    return t.detach().reshape(-1)[::stride].to(torch.float64).numpy()


GRADS = [  # (parameter name, sample stride or None for full)
    ("module.0.spatial_attn.gamma", None),
    ("module.0.temp_attn.f_key.0.weight", None),
    ("module.1.spatial_attn.ca_conv.1.weight", None),
    ("module.2.temp_attn.fuse_layer.weight", 67),
]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--case-dir", default=os.path.join(os.path.dirname(__file__), "../../tests/data/parity"))
    ap.add_argument("--fd", action="store_true", help="float64 central difference of dL/dgamma0")
    ap.add_argument("--detach-query", action="store_true")
    ap.add_argument("--bn-grad-contiguous", action="store_true", help="apply the BN backward workaround")
    ap.add_argument("--write-corrected", metavar="DIR", help="write a one-case dir with the workaround's gradients")
    ap.add_argument("--write-reference", metavar="DIR", help="write the corrected gradients into DIR")
    args = ap.parse_args()
    torch.set_num_threads(1)
    global BN_GRAD_CONTIGUOUS
    BN_GRAD_CONTIGUOUS = args.bn_grad_contiguous or bool(args.write_corrected) or bool(args.write_reference)
    args.fd = args.fd or bool(args.write_reference)
    print(f"torch {torch.__version__}; BN backward through view+permute (batch 1): rel error {bn_backward_defect():.3e}")
    print(f"BN gradient workaround: {BN_GRAD_CONTIGUOUS}")
    fx = load_file(os.path.join(args.case_dir, "spa_temp_grad.safetensors"))

    shape = (1, 3, 512, 24, 80)
    n = int(np.prod(shape))
    x32 = torch.from_numpy((0.5 + 0.5 * wave("input/X", n)).astype(np.float32).reshape(shape))
    print("X regenerated vs inputsample:", rel(sample(x32, 373), fx["inputsample.X"]))
    ref_disp = torch.from_numpy(fx["input.ref_disp"]).view(3, 1, 24, 80)
    inv_k = torch.from_numpy(fx["output.inv_K_latent"])
    dist32 = distance_from_ref_disp(ref_disp, inv_k)
    print("distance vs fixture:", rel(sample(dist32, 1399), fx["sample.distance"]))
    obj = torch.from_numpy(wave("objective/fused", n).astype(np.float32))

    corrected, corrected64, fx_err = {}, {}, {}
    for label, dtype in (("float32", torch.float32), ("float64", torch.float64)):
        p = make_params(dtype)
        x = x32.clone().to(dtype).requires_grad_(True)
        fused, sp, tm = forward(x, dist32.to(dtype), p, detach_query=args.detach_query)
        loss = (obj.to(dtype) * fused.reshape(-1)).sum()
        loss.backward()
        print(f"== {label}: L = {loss.item():.8e}")
        print(f"  fused rel {rel(sample(fused, 373), fx['sample.fused']):.2e}, spatial_attn rel "
              f"{rel(sample(sp, 461), fx['sample.spatial_attn']):.2e}, temp_attn rel "
              f"{rel(sample(tm, 929), fx['sample.temp_attn']):.2e}")
        for name, st in GRADS:
            key = ("grad." if st is None else "gradsample.") + "spa_temp/" + name
            g = p[name].grad
            ours = g.detach().double().numpy() if st is None else sample(g, st)
            (corrected if dtype == torch.float32 else corrected64)[key] = (
                g.detach().reshape(-1)[:: st or 1].reshape(fx[key].shape).contiguous())
            extra = f" = {g.item():.6e} (fixture {fx[key][0]:.6e})" if g.numel() == 1 else ""
            print(f"  d/d{name}{extra}: rel {rel(ours, fx[key]):.3e}")
        print(f"  dL/dX: rel {rel(sample(x.grad, 373), fx['gradsample.X']):.3e}")
        (corrected if dtype == torch.float32 else corrected64)["gradsample.X"] = x.grad.reshape(-1)[::373].contiguous()
        if dtype == torch.float32:
            fx_err = {"fused": rel(sample(fused, 373), fx["sample.fused"]),
                      "spatial_attn": rel(sample(sp, 461), fx["sample.spatial_attn"]),
                      "temp_attn": rel(sample(tm, 929), fx["sample.temp_attn"])}
        print("  dL/dgamma_b:", ", ".join(f"{p[f'module.{b}.spatial_attn.gamma'].grad.item():.6e}" for b in range(3)))

    fds = {}
    if args.fd:
        p = make_params(torch.float64)
        x, d64, o64 = x32.double(), dist32.double(), obj.double()
        with torch.no_grad():
            for eps in (1e-3, 1e-4):
                vals = []
                for s in (1, -1):
                    p["module.0.spatial_attn.gamma"].fill_(0.7 + s * eps)
                    vals.append((o64 * forward(x, d64, p)[0].reshape(-1)).sum().item())
                fds[eps] = (vals[0] - vals[1]) / (2 * eps)
                print(f"float64 central difference dL/dgamma0 (eps {eps}): {fds[eps]:.6e}")

    if args.write_corrected:
        os.makedirs(args.write_corrected, exist_ok=True)
        with open(os.path.join(args.case_dir, "manifest.json")) as f:
            manifest = json.load(f)
        manifest["cases"] = [c for c in manifest["cases"] if c["name"] == "spa_temp_grad"]
        with open(os.path.join(args.write_corrected, "manifest.json"), "w") as f:
            json.dump(manifest, f, indent=1)
        tensors = {k: torch.from_numpy(v) for k, v in fx.items()}
        tensors.update(corrected)
        save_file(tensors, os.path.join(args.write_corrected, "spa_temp_grad.safetensors"))
        print("wrote", args.write_corrected)

    if args.write_reference:
        g0 = "grad.spa_temp/module.0.spatial_attn.gamma"
        devs = {k: corrected_dir.f64_rel_dev(corrected[k], corrected64[k]) for k in corrected}
        corrected_dir.write_case(
            args.write_reference,
            os.path.join(args.case_dir, "spa_temp_grad.safetensors"),
            "spa_temp_grad",
            corrected,
            devs,
            "tools/parity/spa_temp_grad.py --write-reference (functional PyTorch model of spec §2.5-2.7, "
            "float32, 1 thread, hook making every BatchNorm output's gradient contiguous)",
            "torch 2.15 CPU native_batch_norm_backward reads a batch-1 grad_output with strides "
            "(C, 1, W*C, C) (the temporal query .view(B, 64, N).permute(0, 2, 1)) as if NCHW-contiguous, "
            "so the shipped gradients upstream of the temporal query's BatchNorm are wrong",
            {
                "replica_forward_rel_err_vs_shipped": {k: float(f"{v:.3g}") for k, v in fx_err.items()},
                "dL/dgamma0": {
                    "corrected_float32": float(corrected[g0][0]),
                    "corrected_float64": float(corrected64[g0][0]),
                    "shipped": float(fx[g0][0]),
                    "central_difference_float64": {f"eps={e:g}": float(f"{v:.7g}") for e, v in fds.items()},
                },
            },
        )


if __name__ == "__main__":
    main()
