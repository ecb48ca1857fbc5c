#!/usr/bin/env python3
"""Exact instruction counts of one call of FUNC, from a QEMU trace made with
`-singlestep -d exec,nochain` (one line per executed instruction), per function.

usage: count_instructions.py TRACE ELF FUNC
Counts from the first instruction of FUNC until control is back in the function that
called it; prints instructions and entries per function."""
import collections, re, subprocess, sys

trace, elf, func = sys.argv[1:4]
entry = {}
for line in subprocess.run(["arm-none-eabi-nm", elf], capture_output=True, text=True, check=True).stdout.splitlines():
    parts = line.split()
    if len(parts) == 3 and parts[1] in "tTwW":
        entry.setdefault(parts[2], int(parts[0], 16) & ~1)
start = entry[func]
pat = re.compile(r"Trace \d+: 0x[0-9a-f]+ \[[0-9a-f]+/([0-9a-f]+)/[0-9a-f]+/[0-9a-f]+\] (\S+)")
counts, calls = collections.Counter(), collections.Counter()
caller, prev, inside = None, None, False
with open(trace) as f:
    for line in f:
        m = pat.match(line)
        if not m:
            continue
        pc, name = int(m.group(1), 16), m.group(2)
        if not inside:
            if pc == start:
                inside, caller = True, prev
            else:
                prev = name
                continue
        if name == caller:
            break
        counts[name] += 1
        if pc == entry.get(name):
            calls[name] += 1
total = sum(counts.values())
try:
    names = subprocess.run(["rustfilt"], input="\n".join(counts), capture_output=True, text=True).stdout.split("\n")
except FileNotFoundError:
    names = list(counts)
pretty = dict(zip(counts, names))
print(f"{total:>8}  total ({func})")
for name, n in counts.most_common():
    print(f"{n:>8}  {calls[name]:>5} calls  {pretty.get(name, name)}")
