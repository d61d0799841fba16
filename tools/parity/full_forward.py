"""PyTorch replica of the `full_forward` / `full_forward_eval` parity cases (not used by CI).

The network half of Trainer.process_batch (parity MANIFEST.md "full_forward"), as a functional model written
from the spec: DRN-C-26 encoder (§2.1), reference decoder on X.detach() (§2.4), the pairwise distance
(§2.5.1), the spatial-temporal module (§2.5-2.7, shared with spa_temp_grad.py) and the main depth decoder
(§2.8), with the README's deterministic weights. It first validates itself against the shipped fixtures:
every forward output of both cases, and the train case's gradients. Without the BatchNorm-gradient
workaround it should reproduce the shipped train-mode gradients, defect included (to the case's float32
noise floor); with it (`--bn-grad-contiguous`) the gradients that are not upstream of the temporal query's
BatchNorm (`depth/decoder.*`, block 2's value conv) must not move.

    --fd                  float64 central difference of dL/dgamma0 (train mode, with the workaround)
    --write-reference DIR write the workaround's float32 train-mode gradients (shipped names and sampling)
                          into the corrected-reference dir DIR (implies the validation and --fd)

    /work/venv-torch/bin/python tools/parity/full_forward.py --write-reference tests/data/parity_corrected
"""

import argparse
import json
import os

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.numpy import load_file

import corrected as corrected_dir
import spa_temp_grad as stg

FRAMES = ("0", "m1", "p1")
BN_MODE = "train"
BN_GRAD_CONTIGUOUS = False


def value(component, name, shape):
    """README formula, including the running statistics that stg.param_value leaves out."""
    n = int(np.prod(shape))
    h = stg.hwave(f"{component}/{name}", n)
    if name.endswith(".running_mean"):
        v = 0.1 * h
    elif name.endswith(".running_var"):
        v = 1.0 + 0.25 * h
    else:
        return stg.param_value(f"{component}/{name}", name, shape)
    return torch.from_numpy(v.astype(np.float32).reshape(shape))


def bn_shapes(name, c):
    return [(f"{name}.{t}", (c,)) for t in ("weight", "bias", "running_mean", "running_var")]


# (blocks, stride, dilation, new_level, residual) of DRN-C-26's layer1..layer8 (§2.1, DRN _make_layer).
DRN_C26 = [(1, 1, 1, True, True), (1, 2, 1, True, True), (2, 2, 1, True, True), (2, 2, 1, True, True),
           (2, 1, 2, False, True), (2, 1, 4, False, True), (1, 1, 2, False, False), (1, 1, 1, False, False)]
DRN_CH = [16, 32, 64, 128, 256, 512, 512, 512]


def drn_blocks():
    """(prefix, cin, planes, stride, (d1, d2), residual, has_projection) for every BasicBlock."""
    out, cin = [], DRN_CH[0]
    for l, (blocks, stride, d, new_level, residual) in enumerate(DRN_C26):
        for k in range(blocks):
            dil = (d // 2, d) if k == 0 and new_level and d > 1 else (d, d)
            s = stride if k == 0 else 1
            proj = k == 0 and (s != 1 or cin != DRN_CH[l])
            out.append((f"encoder.layer{l + 1}.{k}", cin, DRN_CH[l], s, dil, residual, proj))
            cin = DRN_CH[l]
    return out


def encoder_shapes():
    out = [("encoder.conv1.weight", (16, 3, 7, 7))] + bn_shapes("encoder.bn1", 16)
    for pre, cin, pl, _, _, _, proj in drn_blocks():
        out += [(f"{pre}.conv1.weight", (pl, cin, 3, 3))] + bn_shapes(f"{pre}.bn1", pl)
        out += [(f"{pre}.conv2.weight", (pl, pl, 3, 3))] + bn_shapes(f"{pre}.bn2", pl)
        if proj:
            out += [(f"{pre}.downsample.0.weight", (pl, cin, 1, 1))] + bn_shapes(f"{pre}.downsample.1", pl)
    return out


def spa_temp_shapes():
    out = []
    for name, shape in stg.param_shapes():
        out.append((name, shape))
        if len(shape) == 1 and name.endswith(".1.weight"):  # BatchNorm of a conv_bn pair
            out += [(name[: -len("weight")] + t, shape) for t in ("running_mean", "running_var")]
    return out


DEC_IN = [(512, 128), (128 + 128, 128), (128, 64), (64 + 64, 64), (64, 32), (32 + 32, 32), (32, 16), (16, 16)]


def depth_shapes():
    out = []
    for i, (a, o) in enumerate(DEC_IN):
        out += [(f"decoder.{i}.conv.conv.weight", (o, a, 3, 3)), (f"decoder.{i}.conv.conv.bias", (o,))]
    for k, c in enumerate((128, 64, 32, 16)):  # decoder.8 = head of scale 3 ... decoder.11 = scale 0
        out += [(f"decoder.{8 + k}.conv.weight", (1, c, 3, 3)), (f"decoder.{8 + k}.conv.bias", (1,))]
    return out


REF_SHAPES = [("conv.conv.conv.weight", (256, 512, 3, 3)), ("conv.conv.conv.bias", (256,)),
              ("ddv.conv.weight", (256, 256, 3, 3)), ("ddv.conv.bias", (256,))]


def make_all(dtype):
    P = {}
    for comp, shapes in (("encoder", encoder_shapes()), ("ref_depth", REF_SHAPES),
                         ("spa_temp", spa_temp_shapes()), ("depth", depth_shapes())):
        p = {}
        for name, shape in shapes:
            t = value(comp, name, shape).to(dtype)
            if not name.endswith(("running_mean", "running_var")):
                t.requires_grad_(True)
            p[name] = t
        P[comp] = p
    for b in range(3):
        P["spa_temp"][f"module.{b}.spatial_attn.gamma"] = torch.full((1,), 0.7, dtype=dtype, requires_grad=True)
    P["ref_depth"]["ref_disp"] = torch.linspace(0.01, 10, 256, dtype=torch.float32).to(dtype).view(1, 256, 1, 1)
    return P


def bn(x, p, name):
    train = BN_MODE == "train"
    y = F.batch_norm(x, None if train else p[name + ".running_mean"], None if train else p[name + ".running_var"],
                     p[name + ".weight"], p[name + ".bias"], training=train, eps=1e-5)
    if BN_GRAD_CONTIGUOUS and y.requires_grad:
        y.register_hook(lambda g: g.contiguous())
    return y


def spa_temp_conv_bn(x, p, name):
    return bn(stg.conv(x, p, name + ".0"), p, name + ".1")


stg.conv_bn = spa_temp_conv_bn  # the spatial-temporal module of spa_temp_grad.py, with this file's BN


def encoder(image, p):
    """§2.1 on image (B, 3, 3, H, W): [S1, S2, S3, X] as (3B, C, h, w)."""
    b, v, c, h, w = image.shape
    x = (image.reshape(b * v, c, h, w) - 0.45) / 0.225
    x = F.relu(bn(F.conv2d(x, p["encoder.conv1.weight"], padding=3), p, "encoder.bn1"))
    feats = {}
    for pre, _, _, s, (d1, d2), residual, proj in drn_blocks():
        y = F.relu(bn(F.conv2d(x, p[pre + ".conv1.weight"], stride=s, padding=d1, dilation=d1), p, pre + ".bn1"))
        y = bn(F.conv2d(y, p[pre + ".conv2.weight"], padding=d2, dilation=d2), p, pre + ".bn2")
        if residual:
            y = y + (bn(F.conv2d(x, p[pre + ".downsample.0.weight"], stride=s), p, pre + ".downsample.1")
                     if proj else x)
        x = F.relu(y)
        feats[pre.split(".")[1]] = x
    return feats["layer2"], feats["layer3"], feats["layer4"], feats["layer8"]


def reflect_conv(x, p, name):
    return F.conv2d(F.pad(x, (1, 1, 1, 1), mode="reflect"), p[name + ".weight"], p[name + ".bias"])


def ref_depth(x, p):
    """§2.4 on X.detach() (3B, 512, h, w) -> r (3B, 1, h, w)."""
    y = F.elu(reflect_conv(x, p, "conv.conv.conv"))
    prob = torch.softmax(reflect_conv(y, p, "ddv.conv"), dim=1)
    return (prob * p["ref_disp"]).sum(1, keepdim=True)


def depth_decoder(s1, s2, s3, f, p):
    """§2.8 (all 3B views at once: no BatchNorm) -> [disp_s0, disp_s1, disp_s2, disp_s3]."""
    def block(x, i):
        return F.elu(reflect_conv(x, p, f"decoder.{i}.conv.conv"))

    def head(x, s):
        return torch.sigmoid(reflect_conv(x, p, f"decoder.{11 - s}.conv"))

    def up(x):
        return F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=False)

    x = block(torch.cat([block(f, 0), s3], 1), 1)
    d3 = head(x, 3)
    x = block(torch.cat([up(block(x, 2)), s2], 1), 3)
    d2 = head(x, 2)
    x = block(torch.cat([up(block(x, 4)), s1], 1), 5)
    d1 = head(x, 1)
    x = block(up(block(x, 6)), 7)
    return [head(x, 0), d1, d2, d3]


def full_forward(image, P, inv_k):
    b, v = image.shape[:2]
    s1, s2, s3, x = encoder(image, P["encoder"])
    r = ref_depth(x.detach(), P["ref_depth"])
    h, w = x.shape[-2:]
    with torch.no_grad():
        dist = stg.distance_from_ref_disp(r.detach(), inv_k.to(r.dtype))
    x5 = x.view(b, v, *x.shape[1:])
    fused, sp, tm = stg.forward(x5, dist, P["spa_temp"])
    disps = depth_decoder(s1, s2, s3, fused.reshape(b * v, *fused.shape[2:]), P["depth"])
    out = {"S1": s1, "S2": s2, "S3": s3, "X": x, "ref_disp": r, "distance": dist, "fused": fused,
           "spatial_attn": sp, "temp_attn": tm}
    for vi, fr in enumerate(FRAMES):
        for s, d in enumerate(disps):
            out[f"disp_{fr}_s{s}"] = d.view(b, v, *d.shape[1:])[:, vi]
    return out


def stored(t, e):
    """The stored form of tensor t under manifest entry e (full, or the strided sample)."""
    flat = t.detach().reshape(-1)
    return flat[:: e["stride"]] if e["stored"] == "sample" else flat


def rel(a, b):
    a, b = a.detach().double().reshape(-1), torch.as_tensor(b).double().reshape(-1)
    return float((a - b).abs().max() / b.abs().max().clamp_min(1e-30))


def objective(case, out, dtype):
    loss = 0
    for t in case["objective"]["outputs"]:
        n = out[t].numel()
        w = torch.from_numpy(stg.wave(case["objective"]["keys"][t], n).astype(np.float32)).to(dtype)
        loss = loss + (w * out[t].reshape(-1)).sum()
    return loss


def grad_of(name, P, image):
    if name == "image":
        return image.grad
    comp, pname = name.split("/", 1)
    g = P[comp][pname].grad
    return torch.zeros_like(P[comp][pname]) if g is None else g


def run(case, fx, inv_k, dtype, mode, hook, grads=True):
    global BN_MODE, BN_GRAD_CONTIGUOUS
    BN_MODE, BN_GRAD_CONTIGUOUS = mode, hook
    P = make_all(dtype)
    image = torch.from_numpy(fx["input.image"]).to(dtype).requires_grad_(grads)
    with torch.set_grad_enabled(grads):
        out = full_forward(image, P, inv_k)
        loss = objective(case, out, dtype)
        if grads:
            loss.backward()
    g = {n: grad_of(n, P, image) for n in case["grads"]} if grads else {}
    return out, g, loss.item()


def report(label, case, fx, out, g):
    """Prints rel errors against the fixture with the harness tolerance; returns the worst ratio."""
    worst = {}
    for sec, src, default in (("outputs", out, 1e-4), ("grads", g, 1e-3)):
        for n, e in case[sec].items():
            if n not in src:
                continue
            r = rel(stored(src[n], e), fx[e["tensor"]])
            tol = max(default, 4 * e["f64_rel_dev"])
            worst[f"{sec[:-1]} {n}"] = (r, tol)
    bad = {k: v for k, v in worst.items() if v[0] > v[1]}
    print(f"== {label}: {len(worst)} tensors vs shipped, {len(bad)} over tolerance")
    for k, (r, tol) in worst.items():
        print(f"  {'FAIL' if r > tol else 'ok  '} {k}: rel {r:.3e} (tol {tol:.1e})")
    return worst


def main():
    ap = argparse.ArgumentParser()
    here = os.path.dirname(os.path.abspath(__file__))
    ap.add_argument("--case-dir", default=os.path.join(here, "../../tests/data/parity"))
    ap.add_argument("--fd", action="store_true")
    ap.add_argument("--skip-eval", action="store_true")
    ap.add_argument("--write-reference", metavar="DIR")
    args = ap.parse_args()
    torch.set_num_threads(1)
    args.fd = args.fd or bool(args.write_reference)
    with open(os.path.join(args.case_dir, "manifest.json")) as f:
        cases = {c["name"]: c for c in json.load(f)["cases"]}
    inv_k = torch.from_numpy(load_file(os.path.join(args.case_dir, "spa_temp_grad.safetensors"))["output.inv_K_latent"])
    checks = {}

    if not args.skip_eval:
        ce = cases["full_forward_eval"]
        fxe = load_file(os.path.join(args.case_dir, ce["file"]))
        out, _, _ = run(ce, fxe, inv_k, torch.float32, "eval", False, grads=False)
        w = report("full_forward_eval, float32, forward only", ce, fxe, out, {})
        checks["full_forward_eval_outputs_max_rel_err_over_tol"] = float(f"{max(r / t for r, t in w.values()):.3g}")

    case = cases["full_forward"]
    fx = load_file(os.path.join(args.case_dir, case["file"]))
    out, g_plain, _ = run(case, fx, inv_k, torch.float32, "train", False)
    w = report("full_forward (train), float32, no workaround (should reproduce the shipped gradients)",
               case, fx, out, g_plain)
    checks["train_no_workaround_max_rel_err_over_tol"] = float(f"{max(r / t for r, t in w.values()):.3g}")
    del out

    out, g32, l32 = run(case, fx, inv_k, torch.float32, "train", True)
    w = report("full_forward (train), float32, with the BN-gradient workaround", case, fx, out, g32)
    checks["train_workaround_vs_shipped_rel_err"] = {k: float(f"{r:.3g}") for k, (r, _) in w.items()
                                                     if k.startswith("grad")}
    del out
    _, g64, l64 = run(case, fx, inv_k, torch.float64, "train", True)
    print(f"L float32 {l32:.8e}, float64 {l64:.8e}")
    devs, tensors = {}, {}
    for n, e in case["grads"].items():
        key = e["tensor"]
        tensors[key] = stored(g32[n], e).to(torch.float32).reshape(fx[key].shape)
        devs[key] = corrected_dir.f64_rel_dev(stored(g32[n], e), stored(g64[n], e))
        print(f"  corrected {key}: f64_rel_dev {devs[key]:.3g} (shipped {e['f64_rel_dev']:.3g})")
    g0 = "grad.spa_temp/module.0.spatial_attn.gamma"
    gamma = {"corrected_float32": float(tensors[g0][0]), "corrected_float64": float(g64["spa_temp/module.0.spatial_attn.gamma"][0]),
             "shipped": float(fx[g0][0])}
    print("dL/dgamma0:", gamma)

    if args.fd:
        fds = {}
        global BN_MODE
        BN_MODE = "train"
        P = make_all(torch.float64)
        image = torch.from_numpy(fx["input.image"]).double()
        with torch.no_grad():
            for eps in (1e-3, 1e-4):
                vals = []
                for s in (1, -1):
                    P["spa_temp"]["module.0.spatial_attn.gamma"].fill_(0.7 + s * eps)
                    vals.append(objective(case, full_forward(image, P, inv_k), torch.float64).item())
                fds[f"eps={eps:g}"] = float(f"{(vals[0] - vals[1]) / (2 * eps):.7g}")
                print(f"float64 central difference dL/dgamma0 (eps {eps:g}): {fds[f'eps={eps:g}']:.7g}")
        gamma["central_difference_float64"] = fds
    checks["dL/dgamma0"] = gamma

    if args.write_reference:
        corrected_dir.write_case(
            args.write_reference, os.path.join(args.case_dir, case["file"]), "full_forward", tensors, devs,
            "tools/parity/full_forward.py --write-reference (functional PyTorch replica of the network half of "
            "Trainer.process_batch, spec §2.1/2.4/2.5-2.8, train-mode BatchNorm, float32, 1 thread, hook making "
            "every BatchNorm output's gradient contiguous)",
            "the train-mode gradients go through the temporal attention at batch 1, so every gradient upstream of "
            "the temporal query's BatchNorm carries the torch 2.15 CPU native_batch_norm_backward defect (batch-1 "
            "grad_output with strides (C, 1, W*C, C) read as NCHW-contiguous)",
            checks)


if __name__ == "__main__":
    main()
