#!/usr/bin/env bash
# The reproduction command: every experiment of docs/RESULTS.md at full budget, in order,
# then firmware-sim's trajectory figures of the trained quadrotor and 20-bicycle
# controllers. Resumable: rerun it and finished runs are skipped, unfinished ones resume.
#
#   ./scripts/experiments.sh [--smoke] [OUT]      (OUT defaults to runs/experiments)
#
# --smoke runs every experiment on a budget of seconds (what CI does). Extra settings
# can be passed through EXPERIMENT_FLAGS, e.g. EXPERIMENT_FLAGS="--threads 2".
set -euo pipefail
cd "$(dirname "$0")/.."

smoke=()
out=runs/experiments
for a in "$@"; do
  case "$a" in
    --smoke) smoke=(--smoke) ;;
    -h|--help) sed -n 2,9p "$0"; exit 0 ;;
    *) out="$a" ;;
  esac
done
read -r -a flags <<< "${EXPERIMENT_FLAGS:-}"

cargo build --release -p host-trainer -p firmware-sim
ht=./target/release/host-trainer
fs=./target/release/firmware-sim

run() {
  echo "== $(date +%T) experiment $1"
  "$ht" experiment "$1" --out "$out/$1" "${smoke[@]}" "${flags[@]}" "${@:2}"
}

# The paper's three experiments (3 seeds each; unrolled on 20 bicycles stops at the
# memory cap if one epoch's peak exceeds it).
run bicycles5
run quadrotor
run bicycles20 --max-heap-gib 16
# Beyond the paper.
run cosine
run scaling
run fixed-point --trained "$out"

# Trajectories of the trained controllers (seed 0 of jfb), drawn by firmware-sim.
samples=20
[ ${#smoke[@]} -gt 0 ] && samples=2
for e in quadrotor bicycles20; do
  blob="$out/$e/runs/jfb-s0/controller.blob"
  if [ -f "$blob" ]; then
    echo "== $(date +%T) firmware-sim simulate $blob"
    "$fs" simulate --blob "$blob" --samples "$samples" --out "$out/$e/simulation"
  fi
done
echo "== done: $out/*/results.md, $out/*/figures/, $out/{quadrotor,bicycles20}/simulation/figures/"
