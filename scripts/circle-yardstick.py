#!/usr/bin/env python3
"""The 1000-bicycle yardstick by circles: a lower bound of the optimum built from
20-bicycle solves (docs/RESULTS.md 4.1).

usage:
  circle-yardstick.py split STATES.csv CIRCLES.csv [K]
      Each state of N = 20K bicycles on K circles of 20 (the tiled layout of
      docs/problems.md; K = 50 by default) becomes K states of the 20-bicycle problem:
      circle k's 80 coordinates, its centre subtracted from the positions. In its
      centre's frame every circle is the 20-bicycle circle swap (test
      `each_circle_in_its_centres_frame_is_the_same_circle_swap`), so
      `host-trainer optimal --bicycles 20 --states CIRCLES.csv` solves each circle alone.
  circle-yardstick.py sum CIRCLES_OPTIMAL.csv CLOSED_LOOP.csv OUT.json [K]
      Sums the K circles' optima of each state and compares the closed-loop costs of the
      N-bicycle controller (`host-trainer eval` of the same states) with those sums.

Why it bounds the optimum from below: the N-bicycle cost of any controls is the sum of
the circles' own costs (the terminal, control and running terms of their bicycles and the
interactions within each circle) plus the interactions between bicycles of different
circles, which are non-negative. So min J ≥ Σ_k min J_k, and the closed loop's ratio to
Σ_k J_k* is at least its ratio to the optimum, as far as each circle's solve (one start,
u = 0, a local optimum) reaches min J_k.
"""
import csv
import json
import math
import sys

PER_CIRCLE = 20
RADIUS, INTERACTION = 2.0, 0.25  # R and r of the presets (docs/problems.md)


def centre(k, circles):
    """Circle k's centre on the grid of ceil(sqrt(K)) columns, pitch 2R + 2r."""
    cols = math.ceil(math.sqrt(circles))
    rows = math.ceil(circles / cols)
    pitch = 2 * RADIUS + 2 * INTERACTION
    return ((k % cols - (cols - 1) / 2) * pitch, (k // cols - (rows - 1) / 2) * pitch)


def split(states, out, circles):
    rows = list(csv.reader(open(states)))
    n = 4 * PER_CIRCLE * circles
    if len(rows[0]) != n:
        sys.exit(f"{states} has {len(rows[0])} columns, not 4 × 20 × {circles} = {n}")
    with open(out, "w") as f:
        f.write(",".join(f"z{i}" for i in range(4 * PER_CIRCLE)) + "\n")
        for row in rows[1:]:
            z = [float(v) for v in row]
            for k in range(circles):
                cx, cy = centre(k, circles)
                block = z[4 * PER_CIRCLE * k : 4 * PER_CIRCLE * (k + 1)]
                shift = [cx, cy, 0.0, 0.0] * PER_CIRCLE
                f.write(",".join(repr(a - b) for a, b in zip(block, shift)) + "\n")


def total(optimal, closed_loop, out, circles):
    opt = {int(r["index"]): r for r in csv.DictReader(open(optimal))}
    closed = [float(r["cost"]) for r in csv.DictReader(open(closed_loop))]
    if len(opt) != circles * len(closed):
        sys.exit(f"{optimal} has {len(opt)} rows, not {circles} × {len(closed)}")
    states = []
    for s, c in enumerate(closed):
        rows = [opt[circles * s + k] for k in range(circles)]
        bound = sum(float(r["cost"]) for r in rows)
        states.append({
            "closed_loop": c,
            "circle_sum": bound,
            "ratio": c / bound,
            "largest_projected_gradient_norm": max(float(r["projected_gradient_norm"]) for r in rows),
            "unconverged": sum(r["termination"] != "Converged" for r in rows),
            "most_iterations": max(int(r["iterations"]) for r in rows),
        })
    mean = lambda xs: sum(xs) / len(xs)
    report = {
        "states": len(states),
        "circles": circles,
        "closed_loop_mean": mean([s["closed_loop"] for s in states]),
        "circle_sum_mean": mean([s["circle_sum"] for s in states]),
        "ratio_of_means": mean([s["closed_loop"] for s in states]) / mean([s["circle_sum"] for s in states]),
        "worst_ratio": max(s["ratio"] for s in states),
        "largest_projected_gradient_norm": max(s["largest_projected_gradient_norm"] for s in states),
        "unconverged": sum(s["unconverged"] for s in states),
        "per_state": states,
    }
    with open(out, "w") as f:
        json.dump(report, f, indent=2)
    print(json.dumps({k: v for k, v in report.items() if k != "per_state"}, indent=2))


def main(argv):
    if len(argv) >= 4 and argv[1] == "split":
        split(argv[2], argv[3], int(argv[4]) if len(argv) > 4 else 50)
    elif len(argv) >= 5 and argv[1] == "sum":
        total(argv[2], argv[3], argv[4], int(argv[5]) if len(argv) > 5 else 50)
    else:
        sys.exit(__doc__)


if __name__ == "__main__":
    main(sys.argv)
