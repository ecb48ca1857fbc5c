#!/usr/bin/env python3
"""Compares a fresh `firmware-sim pil` report with the committed one in docs/perf/pil.

QEMU's instruction counts are deterministic (-icount shift=0), so the committed figures
reproduce exactly while the code that produced them is unchanged. The check allows a
small relative tolerance on the instruction counts (median and max per control step),
the flash and the stack high-water mark, of the PIL image and of the minimal image
(`lean`), so that a slower or larger kernel or solver fails, and so does a faster or
smaller one whose docs were not updated; static RAM and the blob's bytes must be equal.
The docs quote the committed reports (scripts/check-doc-figures.py checks the quotes). It also requires what the README says of every PIL run: the same fixed-point
iterations, and target and host agreeing to the last bit (relative state difference 0,
identical closed-loop cost).

usage: check-pil-figures.py NEW_PIL_JSON COMMITTED_JSON [--tolerance 0.01]
"""
import argparse
import json
import sys


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("new")
    ap.add_argument("committed")
    ap.add_argument("--tolerance", type=float, default=0.01)
    a = ap.parse_args()
    new = json.load(open(a.new))
    old = json.load(open(a.committed))
    problems = []
    # (label, the fresh value, the committed one, relative tolerance): instruction
    # counts, flash and stack within the tolerance; static RAM and the blob's bytes
    # exactly. The minimal image (`lean`) the same, where the committed report has it.
    figures = []

    def image(prefix, n, o):
        for key in ("median", "max"):
            figures.append((f"{prefix}instructions per step ({key})",
                            n["instructions_per_step"][key], o["instructions_per_step"][key],
                            a.tolerance))
        figures.append((f"{prefix}flash bytes", n["footprint"]["flash_bytes"],
                        o["footprint"]["flash_bytes"], a.tolerance))
        figures.append((f"{prefix}stack bytes", n["stack_bytes"], o["stack_bytes"], a.tolerance))
        figures.append((f"{prefix}static RAM bytes", n["footprint"]["static_ram_bytes"],
                        o["footprint"]["static_ram_bytes"], 0.0))
        figures.append((f"{prefix}blob bytes", n["footprint"]["blob_bytes"],
                        o["footprint"]["blob_bytes"], 0.0))

    image("", new, old)
    # The blob's work bound (`limits::work_bound`, the figure `inspect` prints): exact.
    if "work_bound_units" in old:
        figures.append(("work bound units", new["work_bound_units"], old["work_bound_units"], 0.0))
    if "lean" in old:
        if "lean" not in new:
            problems.append("the committed report has a minimal image (`lean`), the new one none")
        else:
            image("lean image: ", new["lean"], old["lean"])
            # The build setting of the minimal image, where the committed report has it.
            committed_level = old["lean"].get("opt_level")
            if committed_level is not None and new["lean"].get("opt_level") != committed_level:
                problems.append(
                    f"lean opt-level {new['lean'].get('opt_level')!r} vs the committed {committed_level!r}"
                )
    for name, n, o, tolerance in figures:
        rel = (n - o) / o
        print(f"  {name}: {n:.0f} (committed {o:.0f}, {rel:+.2%})")
        if abs(rel) > tolerance:
            problems.append(
                f"{name} {n:.0f} vs the committed {o:.0f}: {rel:+.2%} is beyond ±{tolerance:.0%}"
            )
    for key in ("median", "max"):
        n, o = new["iterations_per_step"][key], old["iterations_per_step"][key]
        if n != o:
            problems.append(f"iterations per step ({key}) {n} vs the committed {o}")
    if new["steps"] != old["steps"]:
        problems.append(f"{new['steps']} steps vs the committed {old['steps']}")
    if new["max_relative_state_difference"] != 0.0:
        problems.append(
            f"target and host states differ (relative {new['max_relative_state_difference']:.3e})"
        )
    if new["cost_target"] != new["cost_host"]:
        problems.append(f"cost {new['cost_target']} on the target vs {new['cost_host']} on the host")
    for p in problems:
        print(f"error: {a.new}: {p} ({a.committed}; update it and the README after a deliberate change)",
              file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
