"""Writes one case into the corrected-reference directory (tests/data/parity_corrected/).

A corrected case file holds only the tensors it replaces (the gradients, under the shipped names and
with the shipped sampling); the forward outputs stay those of the shipped fixture. The directory's
manifest.json records, per case, which shipped file it corrects (FNV-1a 64 of its bytes, the same
function as the weight formula's key hash, so the Rust harness can recognise it), the float32-vs-float64
deviation of every corrected tensor, and how it was made. Used by spa_temp_grad.py and full_forward.py.
"""

import datetime
import json
import os

import numpy as np
import torch
from safetensors.torch import save_file

M64 = (1 << 64) - 1


def fnv1a64_bytes(data):
    """FNV-1a 64 of a byte string (serial; a few seconds for a 5 MB case file)."""
    h = 0xCBF29CE484222325
    prime = 0x100000001B3
    for b in data:
        h = ((h ^ b) * prime) & M64
    return h


def f64_rel_dev(t32, t64):
    a = t32.detach().double().reshape(-1)
    b = t64.detach().double().reshape(-1)
    return float((a - b).abs().max() / b.abs().max().clamp_min(1e-30))


def write_case(out_dir, shipped_path, case_name, tensors, devs, generator, reason, checks):
    """tensors: {stored name: float32 tensor shaped as in the shipped file}; devs: {stored name:
    f64_rel_dev}; checks: free-form dict of validation facts (central differences, replica errors)."""
    os.makedirs(out_dir, exist_ok=True)
    file = f"{case_name}.safetensors"
    save_file({k: v.detach().to(torch.float32).contiguous() for k, v in tensors.items()},
              os.path.join(out_dir, file))
    with open(shipped_path, "rb") as f:
        shipped = f.read()
    mpath = os.path.join(out_dir, "manifest.json")
    manifest = {"format": 1, "cases": []}
    if os.path.exists(mpath):
        with open(mpath) as f:
            manifest = json.load(f)
    manifest["cases"] = [c for c in manifest["cases"] if c["name"] != case_name]
    manifest["cases"].append({
        "name": case_name,
        "file": file,
        "corrects": {
            "file": os.path.basename(shipped_path),
            "file_bytes": len(shipped),
            "file_fnv1a64": f"{fnv1a64_bytes(shipped):016x}",
        },
        "replaces": {k: {"f64_rel_dev": float(f"{devs[k]:.3g}")} for k in sorted(tensors)},
        "reason": reason,
        "generator": generator,
        "torch": torch.__version__,
        "numpy": np.__version__,
        "threads": torch.get_num_threads(),
        "date": datetime.date.today().isoformat(),
        "checks": checks,
    })
    manifest["cases"].sort(key=lambda c: c["name"])
    with open(mpath, "w") as f:
        json.dump(manifest, f, indent=1)
        f.write("\n")
    print("wrote", os.path.join(out_dir, file), "and", mpath)
