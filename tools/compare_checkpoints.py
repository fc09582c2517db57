"""Do two checkpoints hold the same network? Compare their weights tensor by tensor.

A checkpoint's bytes, and so its SHA-256, also depend on what it records of its run: the
hyper-parameters hold paths (e.g. a FiberEnder's ``pseudo_oripredictor``), so a reproduction run in
another folder never gives the bundled files' hashes even when training was bit-for-bit the same. This
script reads both files weights-only (no code runs) and compares what a model is made of: the module
type, the epoch, and every tensor of the ``state_dict``.

It prints one line per pair, ``identical`` or the first differences (missing keys, shapes, the largest
absolute difference), and exits 0 when every pair is identical, 1 otherwise, 2 on a bad file.

Usage:
    .venv/bin/python tools/compare_checkpoints.py A.ckpt B.ckpt [A2.ckpt B2.ckpt ...]
"""

from __future__ import annotations

import argparse
import sys

import torch

from ems_lightning.evaluation.views import run_tool
from ems_lightning.modules.checkpoints import MODULE_TYPE_KEY, read_checkpoint


def state_dict_differences(a: dict, b: dict) -> list[str]:
    """What differs between two ``state_dict`` s (name → tensor): keys present in one only, shape or
    dtype changes, and the largest absolute difference of each tensor whose values differ. Empty when
    every tensor is equal (``torch.equal``: same shape, dtype and values)."""
    notes = [f"only in the first: {k}" for k in sorted(set(a) - set(b))]
    notes += [f"only in the second: {k}" for k in sorted(set(b) - set(a))]
    for key in sorted(set(a) & set(b)):
        x, y = a[key], b[key]
        if x.shape != y.shape or x.dtype != y.dtype:
            notes.append(f"{key}: {tuple(x.shape)} {x.dtype} against {tuple(y.shape)} {y.dtype}")
        elif not torch.equal(x, y):
            gap = (x.double() - y.double()).abs().max().item()
            notes.append(f"{key}: values differ, max |a - b| = {gap:.3g}")
    return notes


def compare(path_a: str, path_b: str) -> list[str]:
    """Differences between two checkpoint files: module type, epoch, then :func:`state_dict_differences`."""
    a, b = read_checkpoint(path_a), read_checkpoint(path_b)
    notes = []
    for field in (MODULE_TYPE_KEY, "epoch"):
        if a.get(field) != b.get(field):
            notes.append(f"{field}: {a.get(field)!r} against {b.get(field)!r}")
    return notes + state_dict_differences(a["state_dict"], b["state_dict"])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoints", nargs="+", help="pairs of checkpoint files: A B [A2 B2 ...]")
    args = parser.parse_args()
    if len(args.checkpoints) % 2:
        parser.error("give the checkpoints in pairs")
    same = True
    for path_a, path_b in zip(args.checkpoints[::2], args.checkpoints[1::2], strict=True):
        notes = compare(path_a, path_b)
        same &= not notes
        shown = "; ".join(notes[:5]) + (f"; and {len(notes) - 5} more" if len(notes) > 5 else "")
        print(f"{path_a} vs {path_b}: {'identical' if not notes else shown}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(run_tool(main, "compare_checkpoints"))
