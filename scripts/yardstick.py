#!/usr/bin/env python3
"""Compares open-loop references (`host-trainer optimal` CSVs) and closed-loop costs
(`host-trainer eval` CSVs) of the same states, and writes the figures as JSON.

usage: yardstick.py OUT.json REF=optimal.csv [NAME=optimal.csv[@K] ...] [eval:NAME=costs.csv ...]

NAME=optimal.csv@K takes the lowest of the first K entries of the file's `start_costs`
instead of its `cost`: the reference that the first K starts alone give (u = 0 and
perturbed 1 … K − 1 without --weights; the screen's starts before the hops).

REF is the first reference; "best" is the lowest of all references per state. For each
reference: its mean cost, its mean and largest gap to REF and to "best" (in %), and on
how many states it is below REF. For each closed-loop file: its mean cost and the ratio
of means against REF and against "best", with the worst state's ratio. Every file must
list the same states in the same order (the `index` column).
"""
import csv
import json
import sys


def costs(spec):
    path, _, first = spec.partition("@")
    rows = list(csv.DictReader(open(path)))
    if first:
        k = int(first)
        c = [min(float(x) for x in r["start_costs"].split(";")[:k]) for r in rows]
    else:
        c = [float(r["cost"]) for r in rows]
    return [int(r["index"]) for r in rows], c


def main(argv):
    if len(argv) < 3:
        sys.exit(__doc__)
    out = argv[1]
    refs, evals = {}, {}
    index = None
    for arg in argv[2:]:
        name, _, path = arg.partition("=")
        kind = evals if name.startswith("eval:") else refs
        idx, c = costs(path)
        if index is None:
            index = idx
        if idx != index:
            sys.exit(f"{path} lists other states than the first file")
        kind[name.removeprefix("eval:")] = c
    if not refs:
        sys.exit("give at least one reference (an optimal CSV)")
    first = next(iter(refs))
    best = [min(r[i] for r in refs.values()) for i in range(len(index))]
    mean = lambda xs: sum(xs) / len(xs)

    def gaps(c, ref):
        g = [100 * (a / b - 1) for a, b in zip(c, ref)]
        # "below": lower by more than rounding (1e-9 relative).
        return {"mean_pct": mean(g), "max_pct": max(g), "below": sum(x < -1e-7 for x in g)}

    report = {
        "states": len(index),
        "reference": first,
        "best_mean": mean(best),
        "references": {
            name: {"mean": mean(c), "vs_reference": gaps(c, refs[first]), "vs_best": gaps(c, best)}
            for name, c in refs.items()
        },
        "closed_loop": {
            name: {
                "mean": mean(c),
                "ratio_vs_reference": sum(c) / sum(refs[first]),
                "ratio_vs_best": sum(c) / sum(best),
                "worst_vs_best": max(a / b for a, b in zip(c, best)),
            }
            for name, c in evals.items()
        },
    }
    with open(out, "w") as f:
        json.dump(report, f, indent=2)
        f.write("\n")
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main(sys.argv)
