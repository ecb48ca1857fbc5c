#!/usr/bin/env bash
# The time and memory columns of docs/RESULTS.md section 4.2 (the scaling table):
# seconds per epoch and peak heap of each row's training, measured by 10-epoch runs.
#
#   scripts/scaling-table.sh OUT_DIR [THREADS]
#
# Builds the release binaries, runs each row's `train` for 10 epochs (validation of 10
# states only after the last one), and prints one markdown row per problem: the median
# of epochs 2 to 9 (the first epoch pays for the allocations, the last for the
# validation; a median of eight, because one epoch on a 2-core machine can be 30 % off)
# and the trainer's own peak heap (`peak_heap_bytes` of summary.json), and writes them to
# OUT_DIR/scaling.json (docs/results/scaling/ keeps the quoted run's). Run it on an idle
# machine: the seconds per epoch are wall times. About a minute on 2 cores once built.
set -euo pipefail
out=${1:?usage: scripts/scaling-table.sh OUT_DIR [THREADS]}
threads=${2:-2}
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
cargo build --release -q -p host-trainer -p quadrotor-swarm-example
ht=target/release/host-trainer
qs=target/release/quadrotor-swarm
mkdir -p "$out"
common=(--epochs 10 --val-every 1000 --val-size 10 --checkpoint-every 0 --threads "$threads" --quiet)

# The swarm at N = 100: every constant of the preset, count 100 (α = N/2 by flag).
cat >"$out/swarm100.json" <<'JSON'
{"count": 100, "mass": 0.5, "gravity": 1, "beta": 0.5, "interaction_weight": 0.1,
 "interaction_radius": 1, "terminal_weight": 1000, "target_x": 2, "target_y": 2,
 "target_z": 2, "initial_std": 0.1, "horizon": 4.5, "steps": 160}
JSON

run() { # name, command...
  local name=$1
  shift
  rm -rf "${out:?}/$name"
  "$@" "${common[@]}" --out "$out/$name" >/dev/null
}
run bicycles5 "$ht" train --problem bicycles --bicycles 5
run bicycles20 "$ht" train --problem bicycles --bicycles 20
run bicycles100 "$ht" train --problem bicycles --bicycles 100
run bicycles1000 "$ht" train --problem bicycles --bicycles 1000
run swarm6 "$qs" train
run swarm100 "$qs" train --constants "$out/swarm100.json" --alpha 50

python3 - "$out" <<'PY'
import csv, json, statistics, sys
out = sys.argv[1]
table = {}
print("| row | n | batch | seconds per epoch | peak heap (MiB) |")
print("|---|---:|---:|---:|---:|")
for name, n in [("bicycles5", 20), ("bicycles20", 80), ("bicycles100", 400),
                ("bicycles1000", 4000), ("swarm6", 72), ("swarm100", 1200)]:
    rows = list(csv.DictReader(open(f"{out}/{name}/metrics.csv")))
    wall = [float(r["wall_time_s"]) for r in rows]
    # Epochs 2..9: wall[k] is the time at the end of epoch k + 1.
    per_epoch = statistics.median(wall[k] - wall[k - 1] for k in range(1, len(wall) - 1))
    summary = json.load(open(f"{out}/{name}/summary.json"))
    batch = summary["config"]["training"]["batch"]
    heap = summary["peak_heap_bytes"] / 2**20
    print(f"| {name} | {n} | {batch} | {per_epoch:.3f} | {heap:.1f} |")
    table[name] = {"state_dim": n, "batch": batch, "seconds_per_epoch": per_epoch,
                   "peak_heap_mib": heap, "epoch_wall_times_s": wall}
with open(f"{out}/scaling.json", "w") as f:
    json.dump(table, f, indent=2)
PY
