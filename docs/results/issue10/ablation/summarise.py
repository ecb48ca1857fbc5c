#!/usr/bin/env python3
"""summarise.py ABLATION_CSV: one markdown row per lever of scripts/ablation-bicycles5.sh
(mean over seeds, with the range), for docs/RESULTS.md section 8.6."""
import csv
import statistics
import sys
from collections import OrderedDict

EPOCHS = {"paper": 150, "epochs150": 150, "preset800": 800, "plateau800": 800, "fixed800": 800,
          "batch200": 800, "batch150": 800, "fixed200": 800, "fixed200e600": 600}
rows = OrderedDict()
for r in csv.DictReader(open(sys.argv[1])):
    if not r["heldout_ratio"]:
        continue
    rows.setdefault(r["row"], []).append(r)
print("| row | flags beyond `train --problem bicycles --seed S --threads 1` | seeds | held-out ratio: mean (min–max) | worst state | validation loss | s per epoch |")
print("|---|---|---|---|---|---|---|")
for name, rs in rows.items():
    ratio = [float(r["heldout_ratio"]) for r in rs]
    worst = max(float(r["worst"]) for r in rs)
    val = statistics.mean(float(r["final_val_loss"]) for r in rs)
    epochs = EPOCHS.get(name, 300)
    spe = statistics.mean(float(r["wall_seconds"]) for r in rs) / epochs
    seeds = ",".join(r["seed"] for r in rs)
    print(f"| {name} | `{rs[0]['flags']}` | {seeds} | {statistics.mean(ratio):.3f} ({min(ratio):.3f}–{max(ratio):.3f}) | {worst:.3f} | {val:.3f} | {spe:.2f} |")
