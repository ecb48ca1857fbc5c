#!/usr/bin/env python3
"""Checks the minimal deployment image of a `firmware-sim pil` report (`lean` in
pil.json) against the budgets of issue 14: flash, static RAM, stack and instructions per
control step (median and max).

usage: check-lean-goal.py PIL_JSON [--flash 163840] [--ram 1024] [--stack 4096]
                                   [--instructions 300000] [--max-instructions N]
"""
import argparse
import json
import sys


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("report")
    ap.add_argument("--flash", type=int, default=160 * 1024, help="bytes (default 160 KiB)")
    ap.add_argument("--ram", type=int, default=1024, help="static RAM bytes (default 1 KiB)")
    ap.add_argument("--stack", type=int, default=4096, help="bytes (default 4 KiB)")
    ap.add_argument("--instructions", type=int, default=300_000, help="per control step")
    ap.add_argument("--max-instructions", type=int, default=None,
                    help="limit of the largest step (default: --instructions); for a goal "
                         "stated on the median")
    a = ap.parse_args()
    max_limit = a.instructions if a.max_instructions is None else a.max_instructions
    report = json.load(open(a.report))
    lean = report.get("lean")
    if lean is None:
        print(f"error: {a.report} has no `lean` section", file=sys.stderr)
        return 1
    ips = lean["instructions_per_step"]
    figures = [
        ("flash", lean["footprint"]["flash_bytes"], a.flash, "B"),
        ("static RAM", lean["footprint"]["static_ram_bytes"], a.ram, "B"),
        ("stack", lean["stack_bytes"], a.stack, "B"),
        ("instructions per step (median)", ips["median"], a.instructions, ""),
        ("instructions per step (max)", ips["max"], max_limit, ""),
    ]
    problems = []
    for name, value, limit, unit in figures:
        ok = value <= limit
        print(f"  lean {report.get('element', '?')} {name}: {value:.0f}{unit} (limit {limit}{unit}) {'ok' if ok else 'OVER'}")
        if not ok:
            problems.append(f"{name} {value:.0f} is over {limit}")
    for p in problems:
        print(f"error: {a.report}: the minimal image misses its goal: {p}", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
