#!/usr/bin/env bash
# epoch-repeat.sh N "LABEL=BINARY TRAIN FLAGS..."...: seconds per training epoch as issue 13
# measures it: `train --epochs 8 --val-every 1000 --val-size 10` with the given flags
# (e.g. "b5=./host-trainer --problem bicycles"), the median of epochs 2–8 from the run's
# metrics.csv. Runs every spec N times, interleaved (A B A B ...) so that a drift of the
# machine's speed affects all alike, and prints per label the median over the N runs
# with the range. The machine is noisy (a shared VM): quote medians, with the range.
set -euo pipefail
n=$1; shift
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
for i in $(seq 1 "$n"); do
  for spec in "$@"; do
    label=${spec%%=*}
    read -ra cmd <<< "${spec#*=}"
    "${cmd[0]}" train "${cmd[@]:1}" --epochs 8 --val-every 1000 --val-size 10 \
      --checkpoint-every 0 --quiet --out "$tmp/run" >/dev/null
    python3 - "$tmp/run/metrics.csv" >> "$tmp/$label" <<'PY'
import csv, statistics, sys
wall = [float(r["wall_time_s"]) for r in csv.DictReader(open(sys.argv[1]))]
print(statistics.median(b - a for a, b in zip(wall, wall[1:])))
PY
    rm -rf "$tmp/run"
  done
done
for spec in "$@"; do
  label=${spec%%=*}
  python3 - "$label" "$tmp/$label" <<'PY'
import statistics, sys
v = [float(x) for x in open(sys.argv[2])]
print(f"{sys.argv[1]}: {statistics.median(v):.4f} s per epoch, median of {len(v)} runs "
      f"({min(v):.4f}–{max(v):.4f})")
PY
done
