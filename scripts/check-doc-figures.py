#!/usr/bin/env python3
"""Checks the figures README.md and docs/ quote against the committed data they come from.

A quoted figure is marked by an HTML comment right after it (invisible when rendered):

    **154,400 instructions**<!--= json docs/perf/pil/quadrotor_4x128.json instructions_per_step.median -->

The figure is the last number before the marker on its line (thousands may be separated
by commas, spaces or thin spaces; a leading − or - is the sign). The marker says where
the committed value is:

    json FILE KEY.KEY.0.KEY [/DIV | *MUL]   a value in a JSON file (list indices as keys)
    median DIR LABEL PRESET KEY [/DIV | *MUL]
                                            the median over DIR/LABEL-*.json (the files of
                                            `scripts/bench-repeat.sh`) of the entry for
                                            PRESET ("quadrotor", "5 bicycles", …)
    size FILE [/DIV | *MUL]                 the file's length in bytes
    less A B                                (1 − A / B) × 100, A and B two `json FILE KEY`
                                            pairs written FILE:KEY (a derived figure:
                                            "14 % less")

and the figure must equal the committed value rounded to the figure's precision (its
decimals, or the significant digits of its mantissa when written 1.2e-3): 184,960 is
exact, 0.132 means [0.1315, 0.1325], 206.6 with /1000 means 206,550–206,649 bytes. So a
doctored figure fails, and so does a doctored data file. Reports that `firmware-sim pil`
writes are re-measured in CI (scripts/check-pil-figures.py), so a figure marked against
docs/perf/pil is also a figure of the code as it is.

usage: check-doc-figures.py [FILE.md ...]   (default: README.md and docs/**/*.md)
"""
import glob
import json
import math
import os
import re
import statistics
import sys

ROOT = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
MARKER = re.compile(r"<!--=\s*(.*?)\s*-->")
NUMBER = re.compile(
    r"(?<![\w.])[-−]?(?:\d{1,3}(?:[,\u2009\u202f ]\d{3})+|\d+)(?:\.\d+)?(?:e[-−+]?\d+)?"
)


def parse_figure(text):
    """The value and the half-width of the rounding interval of a quoted number."""
    t = text.replace("−", "-")
    mantissa, _, exponent = t.partition("e")
    mantissa = re.sub(r"[,\u2009\u202f ]", "", mantissa)
    decimals = len(mantissa.partition(".")[2])
    value = float(mantissa) * 10 ** int(exponent or 0)
    half = 0.5 * 10 ** (int(exponent or 0) - decimals)
    return value, half


def load_json(path, cache={}):
    if path not in cache:
        with open(os.path.join(ROOT, path)) as f:
            cache[path] = json.load(f)
    return cache[path]


def lookup(path, key):
    v = load_json(path)
    for k in key.split("."):
        v = v[int(k)] if isinstance(v, list) else v[k]
    if not isinstance(v, (int, float)) or isinstance(v, bool):
        raise ValueError(f"{path}:{key} is {v!r}, not a number")
    return float(v)


def scaled(value, args):
    for a in args:
        if a.startswith("/"):
            value /= float(a[1:])
        elif a.startswith("*"):
            value *= float(a[1:])
        else:
            raise ValueError(f"unknown argument {a!r}")
    return value


def committed(spec):
    """The committed value a marker names."""
    kind, *args = spec.split()
    if kind == "json":
        return scaled(lookup(args[0], args[1]), args[2:])
    if kind == "size":
        return scaled(float(os.path.getsize(os.path.join(ROOT, args[0]))), args[1:])
    if kind == "median":
        directory, label, preset, key = args[:4]
        # Preset names have spaces; they are written with underscores in the marker.
        preset = preset.replace("_", " ")
        values = []
        files = sorted(glob.glob(os.path.join(ROOT, directory, f"{label}-*.json")))
        if not files:
            raise ValueError(f"no {directory}/{label}-*.json")
        for path in files:
            with open(path) as f:
                entries = [e for e in json.load(f) if e["preset"] == preset]
            if len(entries) != 1:
                raise ValueError(f"{path}: {len(entries)} entries for preset {preset!r}")
            values.append(float(entries[0][key]))
        return scaled(statistics.median(values), args[4:])
    if kind == "less":
        (fa, ka), (fb, kb) = (a.split(":", 1) for a in args[:2])
        return (1 - lookup(fa, ka) / lookup(fb, kb)) * 100
    raise ValueError(f"unknown kind {kind!r}")


def check(md):
    """(figures checked, problems) of one Markdown file."""
    checked, problems = 0, []
    with open(md) as f:
        lines = f.read().split("\n")
    for number, line in enumerate(lines, 1):
        end = 0
        for m in MARKER.finditer(line):
            where = f"{os.path.relpath(md, ROOT)}:{number}"
            # The figure: the last number between the previous marker and this one.
            figures = list(NUMBER.finditer(MARKER.sub(" ", line[end : m.start()])))
            end = m.end()
            if not figures:
                problems.append(f"{where}: no number before the marker `{m.group(1)}`")
                continue
            quoted = figures[-1].group(0)
            try:
                value = committed(m.group(1))
            except (OSError, KeyError, IndexError, ValueError) as e:
                problems.append(f"{where}: `{m.group(1)}`: {e}")
                continue
            figure, half = parse_figure(quoted)
            checked += 1
            if not math.isclose(figure, value) and abs(figure - value) > half * (1 + 1e-9):
                problems.append(
                    f"{where}: the text says {quoted}, the data {value:.10g} (`{m.group(1)}`)"
                )
    return checked, problems


def main():
    files = sys.argv[1:] or [os.path.join(ROOT, "README.md")] + sorted(
        glob.glob(os.path.join(ROOT, "docs", "**", "*.md"), recursive=True)
    )
    total, problems = 0, []
    for md in files:
        n, p = check(md)
        total += n
        problems += p
        if n:
            print(f"  {os.path.relpath(md, ROOT)}: {n} figures")
    for p in problems:
        print(f"error: {p} (update the text or the data, whichever is wrong)", file=sys.stderr)
    print(f"{total} quoted figures checked, {len(problems)} wrong")
    return 1 if problems or total == 0 else 0


if __name__ == "__main__":
    sys.exit(main())
