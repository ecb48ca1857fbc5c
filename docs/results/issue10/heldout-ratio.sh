#!/usr/bin/env bash
# heldout-ratio.sh WEIGHTS STATES OPTIMAL_CSV [THREADS]: the closed-loop cost of trained
# weights over the open-loop reference on held-out states (docs/RESULTS.md, section 8).
set -euo pipefail
HT=${HT:-./target/release/host-trainer}
W=$1; S=$2; O=$3; T=${4:-0}
out=$(mktemp)
trap 'rm -f "$out"' EXIT
"$HT" eval --weights "$W" --states "$S" --threads "$T" --out "$out" 2>/dev/null
python3 - "$out" "$O" "$W" <<'PY'
import csv, sys
a = [float(r["cost"]) for r in csv.DictReader(open(sys.argv[1]))]
b = [float(r["cost"]) for r in csv.DictReader(open(sys.argv[2]))]
assert len(a) == len(b), "the states and the reference have different lengths"
r = [x / y for x, y in zip(a, b)]
print(f"{sys.argv[3]}: mean {sum(a)/len(a):.5f} reference {sum(b)/len(b):.5f} "
      f"ratio {sum(a)/sum(b):.4f} worst {max(r):.4f} n={len(a)}")
PY
