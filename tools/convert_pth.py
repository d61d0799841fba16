#!/usr/bin/env python3
"""Convert the official TC-Depth / Monodepth2 `.pth` checkpoints to tcdepth safetensors files.

Optional helper (tcdepth itself never needs Python or PyTorch). Requires `torch` and
`safetensors` (`pip install torch safetensors`).

Usage:
    python tools/convert_pth.py WEIGHTS_DIR OUT_DIR [--teacher]

WEIGHTS_DIR holds the reference checkpoint files (`encoder.pth`, `depth.pth`, `ref_depth.pth`,
`spa_temp.pth`, `pose_encoder.pth`, `pose.pth`; with --teacher a Monodepth2 `encoder.pth` and
`depth.pth`). Every file is written as OUT_DIR/<stem>.safetensors (teacher: teacher_encoder /
teacher_depth) with the checkpoint's own tensor names, as float32, minus what tcdepth does not
keep (spec Appendix A):

* non-tensor entries (`height`, `width`, `use_stereo`);
* `*.num_batches_tracked` (PyTorch bookkeeping; tcdepth's loader would ignore them anyway);
* the DRN classification head `encoder.fc.*` and the ResNet `encoder.fc.*` (never evaluated);
* the DRN aliases `conv.{0,1}.*` (= encoder.conv1 / encoder.bn1) and `degrid.{0,1,2}.*`
  (= encoder.layer5/6/7) -- duplicates of tensors kept under their `encoder.` names;
* `f_query.*` in `spa_temp.pth` (the same module as `f_key`).

Load a converted file into a model with, e.g.,
    tcdepth::nn::weights::load_component(&mut store, "encoder/", "OUT_DIR/encoder.safetensors")
(the store names are `<component>/<checkpoint name>`); the loader reports any missing,
unexpected or mis-shaped tensor by name.
"""

import argparse
import os
import re
import sys

DROP = [
    re.compile(r".*num_batches_tracked$"),
    re.compile(r"^encoder\.fc\."),
    re.compile(r"^conv\.[01]\."),
    re.compile(r"^degrid\.[0-2]\."),
    re.compile(r".*\.f_query\."),
]


def convert(src, dst):
    import torch
    from safetensors.torch import save_file

    state = torch.load(src, map_location="cpu")
    out = {}
    for name, value in state.items():
        if not torch.is_tensor(value):
            continue
        if any(p.match(name) for p in DROP):
            continue
        out[name] = value.detach().to(torch.float32).contiguous()
    tmp = dst + ".tmp"
    save_file(out, tmp, metadata={"format": "pt", "source": os.path.basename(src)})
    os.replace(tmp, dst)
    print(f"{src} -> {dst}: {len(out)} tensors")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("weights_dir")
    ap.add_argument("out_dir")
    ap.add_argument("--teacher", action="store_true", help="convert a Monodepth2 teacher folder")
    a = ap.parse_args()
    os.makedirs(a.out_dir, exist_ok=True)
    if a.teacher:
        pairs = [("encoder", "teacher_encoder"), ("depth", "teacher_depth")]
    else:
        pairs = [(s, s) for s in ["encoder", "depth", "ref_depth", "spa_temp", "pose_encoder", "pose"]]
    done = 0
    for stem, out in pairs:
        src = os.path.join(a.weights_dir, stem + ".pth")
        if not os.path.exists(src):
            print(f"skipping {src} (not found)", file=sys.stderr)
            continue
        convert(src, os.path.join(a.out_dir, out + ".safetensors"))
        done += 1
    if done == 0:
        sys.exit("no checkpoint files found")


if __name__ == "__main__":
    main()
