#!/usr/bin/env python3
"""The instruction-count gate of the host code: counts the instructions of each workload
of host-trainer's `instruction_gate` example (one training gradient per preset, one f32
control step) under callgrind, and compares them with the committed figures
(docs/perf/instructions.json) within a relative tolerance, as check-pil-figures.py does
for the Cortex-M4F. A slower (or faster) gradient or control step fails until the
committed figures, and the docs that quote them, are updated on purpose.

Callgrind runs the code on a synthetic CPU: the count does not depend on the machine's
load, and valgrind offers no AVX-512, so the kernels dispatch the same way on every
x86-64 machine CI runs on (AVX2 with FMA). Only the workload itself is counted
(`--toggle-collect` on its `measured` function; set-up and thread start are left out).

usage: instruction-gate.py BINARY [--committed docs/perf/instructions.json]
                           [--tolerance 0.02] [--only NAME] [--write FILE] [--jobs 2]
"""
import argparse
import concurrent.futures
import json
import os
import re
import subprocess
import sys
import tempfile
import time

WORKLOADS = [
    "gradient-quadrotor",
    "gradient-bicycles5",
    "gradient-bicycles20",
    "control-step-quadrotor",
]


def count(binary, workload):
    """Instructions executed inside the workload's `measured` region."""
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "callgrind.out")
        run = subprocess.run(
            ["valgrind", "--tool=callgrind", "--toggle-collect=*measured*",
             f"--callgrind-out-file={out}", binary, workload],
            capture_output=True, text=True,
        )
        if run.returncode != 0:
            raise RuntimeError(f"{workload}: exit {run.returncode}\n{run.stderr[-2000:]}")
        with open(out) as f:
            for line in f:
                m = re.match(r"(?:summary|totals):\s+(\d+)", line)
                if m:
                    return int(m.group(1))
    raise RuntimeError(f"{workload}: no instruction total in callgrind's output")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("binary")
    ap.add_argument("--committed", default="docs/perf/instructions.json")
    ap.add_argument("--tolerance", type=float, default=0.02)
    ap.add_argument("--only", action="append", help="a workload (repeatable)")
    ap.add_argument("--write", help="write the measured figures to this JSON file")
    ap.add_argument("--jobs", type=int, default=2, help="callgrind runs at a time")
    a = ap.parse_args()
    with open(a.committed) as f:
        committed = json.load(f)["instructions"]
    names = a.only or WORKLOADS
    measured, problems = {}, []

    def timed(name):
        start = time.time()
        return count(a.binary, name), time.time() - start

    # Two at a time (CI has 2 cores); each count is deterministic whatever runs beside it.
    with concurrent.futures.ThreadPoolExecutor(max_workers=a.jobs) as pool:
        results = dict(zip(names, pool.map(timed, names)))
    for name in names:
        n, seconds = results[name]
        measured[name] = n
        old = committed.get(name)
        if old is None:
            problems.append(f"{name}: no committed figure")
            print(f"  {name}: {n} instructions ({seconds:.1f} s)")
            continue
        rel = (n - old) / old
        print(f"  {name}: {n} instructions (committed {old}, {rel:+.2%}; {seconds:.1f} s)")
        if abs(rel) > a.tolerance:
            problems.append(
                f"{name}: {n} instructions vs the committed {old}: {rel:+.2%} is beyond "
                f"±{a.tolerance:.0%}"
            )
    if a.write:
        with open(a.write, "w") as f:
            json.dump({"instructions": measured}, f, indent=2)
            f.write("\n")
    for p in problems:
        print(f"error: {p} ({a.committed}; update it, and the docs that quote it, after a "
              "deliberate change)", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
