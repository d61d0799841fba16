#!/usr/bin/env python3
"""Writes the `.pth` fixture of tests/import.rs (needs torch and safetensors; CI does not run it,
the outputs are checked in).

    /work/venv/bin/python tests/data/pth/make_fixture.py      # from the repository root

The networks are the official ones at width x1/64, so the files are small: the tensor names and
shapes come from shapes.txt (what tcdepth builds for a TC-Depth model with teacher at that width;
regenerate it with `cargo test --release --test suite import:: -- --ignored`), plus everything the
official files hold that tcdepth does not keep (spec Appendix A): `num_batches_tracked` of every
BatchNorm, the classification heads `encoder.fc.*`, the DRN aliases `conv.{0,1}.*` and
`degrid.{0,1,2}.*` and `f_query.*` (the same tensors, sharing their storage, as in a real
`state_dict()`), and `height`, `width`, `use_stereo` in encoder.pth. A few tensors are strided or
offset views of a larger storage.

Outputs (next to this script):
  tc/       TC-Depth: encoder, depth, ref_depth, spa_temp, pose_encoder, pose .pth (zip format)
  md2/      Monodepth2: encoder, depth, pose_encoder, pose .pth in the legacy (pre-1.6) format
            that Monodepth2's released weights use
  converted/tc/, converted/md2/   tools/convert_pth.py's output for them (md2: --teacher for
            encoder/depth, plain mode for the pose files; run on zip-format copies of the same
            state dicts, since torch >= 2.6 refuses legacy files under weights_only=True)
  views.pth, views_legacy.pth, views_expected.safetensors   strided, offset, shared, float16,
            bfloat16, float64, int64, int32, 0-dim and empty tensors, a Parameter and plain
            values; the expected float32 contiguous tensors
  bad/      evil.pth (a pickle calling os.system), depth_missing.pth (TC-Depth depth.pth without
            decoder.11.conv.bias), depth_misshaped.pth (decoder.0.conv.conv.weight transposed)
"""

import collections
import math
import os
import shutil
import subprocess
import sys

import torch
from safetensors.torch import save_file

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.abspath(os.path.join(HERE, "..", "..", ".."))
HEIGHT, WIDTH = 64, 160


def manifest():
    comps = collections.OrderedDict()
    with open(os.path.join(HERE, "shapes.txt")) as f:
        for line in f:
            c, name, dims = line.split()
            comps.setdefault(c, []).append((name, [int(d) for d in dims.split(",")]))
    return comps


def values(entries, seed, views=()):
    """Random tensors for (name, shape): BatchNorms near identity, convolutions ~ 1/sqrt(fan_in).
    Names in `views` are stored as a strided or offset view of a larger storage."""
    g = torch.Generator().manual_seed(seed)
    bn = {n[: -len(".running_var")] for n, _ in entries if n.endswith(".running_var")}
    out = collections.OrderedDict()
    for i, (name, shape) in enumerate(entries):
        prefix = name.rsplit(".", 1)[0]
        if name.endswith(".running_var"):
            t = torch.rand(shape, generator=g) + 0.5
        elif prefix in bn and name.endswith(".weight"):
            t = 1 + 0.1 * torch.randn(shape, generator=g)
        elif name.endswith("sigma_3d"):
            t = torch.ones(shape)
        elif len(shape) == 4:
            fan_in = shape[1] * shape[2] * shape[3]
            t = torch.randn(shape, generator=g) / math.sqrt(fan_in)
        else:
            t = 0.1 * torch.randn(shape, generator=g)
        if name in views:
            if i % 2 == 0:
                # Reversed-axis storage: the saved tensor is a permuted, non-contiguous view.
                t = t.permute(*reversed(range(t.dim()))).contiguous().permute(*reversed(range(t.dim())))
                assert not t.is_contiguous() or t.dim() < 2
            else:
                big = torch.randn(t.numel() + 7, generator=g)
                big[7:] = t.reshape(-1)
                t = big[7:].view(shape)
        out[name] = t
    return out


def add_bookkeeping(sd, seed):
    """num_batches_tracked after each BatchNorm's running_var, as a real state_dict() has it."""
    out = collections.OrderedDict()
    for k, v in sd.items():
        out[k] = v
        if k.endswith(".running_var"):
            out[k[: -len("running_var")] + "num_batches_tracked"] = torch.tensor(seed + 1000, dtype=torch.int64)
    return out


def with_fc(sd, g_seed):
    g = torch.Generator().manual_seed(g_seed)
    sd["encoder.fc.weight"] = torch.randn(4, 8, 1, 1, generator=g)
    sd["encoder.fc.bias"] = torch.randn(4, generator=g)
    return sd


def with_size(sd):
    sd["height"] = HEIGHT
    sd["width"] = WIDTH
    sd["use_stereo"] = False
    return sd


def aliases(sd, pairs):
    """Adds `alias + rest` for every `source + rest` (the same tensor object)."""
    for src, alias in pairs:
        for k in list(sd.keys()):
            if k.startswith(src):
                sd[alias + k[len(src):]] = sd[k]
    return sd


def save(sd, path, legacy=False):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    torch.save(sd, path, _use_new_zipfile_serialization=not legacy)


def tc_depth(comps):
    d = os.path.join(HERE, "tc")
    enc = add_bookkeeping(values(comps["encoder"], 1, views={"encoder.layer3.0.conv1.weight", "encoder.layer3.0.bn1.bias"}), 1)
    enc = aliases(enc, [("encoder.conv1.", "conv.0."), ("encoder.bn1.", "conv.1."),
                        ("encoder.layer5.", "degrid.0."), ("encoder.layer6.", "degrid.1."),
                        ("encoder.layer7.", "degrid.2.")])
    save(with_size(with_fc(enc, 11)), os.path.join(d, "encoder.pth"))
    save(values(comps["depth"], 2, views={"decoder.2.conv.conv.weight"}), os.path.join(d, "depth.pth"))
    save(values(comps["ref_depth"], 3), os.path.join(d, "ref_depth.pth"))
    spa = add_bookkeeping(values(comps["spa_temp"], 4), 4)
    spa = aliases(spa, [(f"module.{b}.temp_attn.f_key.", f"module.{b}.temp_attn.f_query.") for b in range(3)])
    save(spa, os.path.join(d, "spa_temp.pth"))
    pe = with_fc(add_bookkeeping(values(comps["pose_encoder"], 5), 5), 15)
    save(pe, os.path.join(d, "pose_encoder.pth"))
    save(values(comps["pose"], 6, views={"net.3.weight", "net.2.weight"}), os.path.join(d, "pose.pth"))


def monodepth2(comps, zip_copy):
    """Writes the legacy-format set, and the same state dicts in the zip format to `zip_copy`
    (torch >= 2.6 loads legacy files only with weights_only=False, which would run their code, so
    the converter is given the zip copies: the same tensors)."""
    d = os.path.join(HERE, "md2")

    def save(sd, path, legacy):
        globals()["save"](sd, path, legacy=legacy)
        globals()["save"](sd, os.path.join(zip_copy, os.path.basename(path)))

    enc = with_size(with_fc(add_bookkeeping(values(comps["teacher_encoder"], 7), 7), 17))
    save(enc, os.path.join(d, "encoder.pth"), legacy=True)
    save(values(comps["teacher_depth"], 8), os.path.join(d, "depth.pth"), legacy=True)
    pe = with_fc(add_bookkeeping(values(comps["pose_encoder"], 9), 9), 19)
    save(pe, os.path.join(d, "pose_encoder.pth"), legacy=True)
    save(values(comps["pose"], 10), os.path.join(d, "pose.pth"), legacy=True)


def views():
    g = torch.Generator().manual_seed(20)
    shared = torch.arange(12, dtype=torch.float32)
    half = torch.tensor([1.0, -2.5, 65504.0, 6e-8, 3e-5, float("inf"), -0.0], dtype=torch.float16)
    sd = collections.OrderedDict()
    sd["f32_t"] = torch.randn(3, 5, generator=g).t()
    sd["f32_off"] = torch.arange(20, dtype=torch.float32)[3:15].view(3, 4)
    sd["f32_slice"] = torch.randn(4, 6, generator=g)[:, 1:5:2]
    sd["f32_4d"] = torch.randn(2, 3, 4, 5, generator=g).permute(0, 2, 3, 1)
    sd["shared_a"] = shared[:6].view(2, 3)
    sd["shared_b"] = shared[4:].view(2, 4).t()
    sd["f64"] = torch.randn(2, 3, generator=g, dtype=torch.float64) * 1e3
    sd["f16"] = half
    sd["bf16"] = torch.randn(5, generator=g).to(torch.bfloat16)
    sd["i64"] = torch.tensor([-3, 0, 7, 2**40 + 1], dtype=torch.int64)
    sd["i32"] = torch.tensor([1, -2, 2**31 - 1], dtype=torch.int32)
    sd["scalar"] = torch.tensor(2.5)
    sd["empty"] = torch.zeros(0, 3)
    sd["param"] = torch.nn.Parameter(torch.randn(2, 2, generator=g))
    sd["height"] = 64
    sd["big"] = -(2**40)
    sd["flag"] = True
    sd["ratio"] = 0.5
    sd["name"] = "x"
    sd["nothing"] = None
    save(sd, os.path.join(HERE, "views.pth"))
    save(sd, os.path.join(HERE, "views_legacy.pth"), legacy=True)
    expected = {k: v.detach().to(torch.float32).contiguous() for k, v in sd.items() if torch.is_tensor(v)}
    save_file(expected, os.path.join(HERE, "views_expected.safetensors"))


class Evil:
    def __reduce__(self):
        return (os.system, ("echo this must never run",))


def bad(comps):
    d = os.path.join(HERE, "bad")
    save({"decoder.0.conv.conv.weight": Evil()}, os.path.join(d, "evil.pth"))
    depth = values(comps["depth"], 2)
    missing = collections.OrderedDict((k, v) for k, v in depth.items() if k != "decoder.11.conv.bias")
    save(missing, os.path.join(d, "depth_missing.pth"))
    mis = collections.OrderedDict(depth)
    mis["decoder.0.conv.conv.weight"] = mis["decoder.0.conv.conv.weight"].transpose(0, 1).contiguous()
    save(mis, os.path.join(d, "depth_misshaped.pth"))


def convert(args):
    subprocess.run([sys.executable, os.path.join(ROOT, "tools", "convert_pth.py")] + args, check=True)


def main():
    comps = manifest()
    for sub in ["tc", "md2", "bad", "converted"]:
        shutil.rmtree(os.path.join(HERE, sub), ignore_errors=True)
    tc_depth(comps)
    md2_zip = os.path.join(HERE, "converted", "md2_zip")
    monodepth2(comps, md2_zip)
    views()
    bad(comps)
    conv = os.path.join(HERE, "converted")
    convert([os.path.join(HERE, "tc"), os.path.join(conv, "tc")])
    convert([md2_zip, os.path.join(conv, "md2"), "--teacher"])
    convert([md2_zip, os.path.join(conv, "md2")])
    shutil.rmtree(md2_zip)
    # The plain-mode run also converted encoder/depth under their own stems; the teacher names
    # are the ones a Monodepth2 import writes.
    for stem in ["encoder", "depth"]:
        os.remove(os.path.join(conv, "md2", stem + ".safetensors"))


if __name__ == "__main__":
    main()
