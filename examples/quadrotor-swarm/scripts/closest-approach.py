#!/usr/bin/env python3
"""Closest approach of two quadrotors in a `quadrotor-swarm simulate` run.

    python3 closest-approach.py OUT/trajectories.csv [N]

For every simulated state, the smallest distance between two agents' positions
(z[12i .. 12i + 3]) over the closed loop, final state included; prints the minimum over the states and the
mean of the per-state minima (docs/RESULTS.md section 4.2). N is the number of
quadrotors (default 6).
"""
import csv
import math
import sys

path = sys.argv[1]
n = int(sys.argv[2]) if len(sys.argv) > 2 else 6
closest = {}
for row in csv.DictReader(open(path)):
    p = [[float(row[f"z{12 * i + k}"]) for k in range(3)] for i in range(n)]
    d = min(math.dist(p[i], p[j]) for i in range(n) for j in range(i + 1, n))
    s = int(row["state"])
    closest[s] = min(closest.get(s, math.inf), d)
values = list(closest.values())
print(f"{len(values)} states: closest approach {min(values):.4f} (min over states), "
      f"{sum(values) / len(values):.4f} mean")
