#!/usr/bin/env bash
# bench-repeat.sh OUT N "LABEL=BINARY [BENCH FLAGS...]"...: runs `host-trainer bench` N
# times for each binary (with its flags, e.g. "f64=./host-trainer --precision f64"),
# interleaved (A B A B ...) so that a drift of the machine's speed affects all alike, and
# writes OUT/LABEL-i.json; then prints the medians (scripts/bench-summary.py). The
# machine is noisy (a shared VM): quote medians, with the range.
set -euo pipefail
out=$1; n=$2; shift 2
mkdir -p "$out"
for i in $(seq 1 "$n"); do
  for spec in "$@"; do
    label=${spec%%=*}
    read -ra cmd <<< "${spec#*=}"
    "${cmd[0]}" bench "${cmd[@]:1}" --out "$out/$label-$i.json" >/dev/null
  done
done
python3 "$(dirname "$0")/bench-summary.py" "$out"
