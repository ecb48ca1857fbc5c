#!/usr/bin/env python3
"""bench-summary.py DIR: medians (and ranges) of the `host-trainer bench --out` files
DIR/LABEL-i.json, per label and preset: seconds per epoch, the machine's best GEMM rate,
and the epoch over the machine bound."""
import collections
import glob
import json
import os
import statistics
import sys

rows = collections.defaultdict(list)
for path in sorted(glob.glob(os.path.join(sys.argv[1], "*.json"))):
    label = os.path.basename(path).rsplit("-", 1)[0]
    for p in json.load(open(path)):
        rows[(label, p["preset"])].append(p)


def fmt(xs, spec):
    return f"{statistics.median(xs):{spec}} ({min(xs):{spec}}–{max(xs):{spec}})"


print("| binary | preset | runs | s per epoch | best GEMM GFLOP/s | × the machine bound |")
print("|---|---|---|---|---|---|")
for (label, preset), ps in sorted(rows.items()):
    print(
        f"| {label} | {preset} | {len(ps)} | {fmt([p['epoch_seconds'] for p in ps], '.3f')} "
        f"| {fmt([p['machine_gemm']['gflops'] for p in ps], '.1f')} "
        f"| {fmt([p['machine_ratio'] for p in ps], '.2f')} |"
    )
