#!/usr/bin/env bash
# Trains the small controllers committed in tests/fixtures/regression/ and their initial
# states, then records their closed-loop figures (tests/tests/regression.rs with
# BLESS_REGRESSION=1). Rerun only for a deliberate change of the controller's results.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -p host-trainer
T=./target/release/host-trainer
out=tests/fixtures/regression
tmp=$(mktemp -d)
$T train --problem quadrotor --epochs 60 --width 16 --depth 3 --batch 32 --val-size 16 \
  --lr 0.01 --seed 1 --checkpoint-every 0 --quiet --out "$tmp/quadrotor"
$T train --problem bicycles --bicycles 5 --epochs 40 --width 16 --depth 3 --batch 32 \
  --val-size 16 --seed 1 --checkpoint-every 0 --quiet --out "$tmp/bicycles5"
cp "$tmp/quadrotor/controller.blob" "$out/quadrotor_w16.blob"
cp "$tmp/bicycles5/controller.blob" "$out/bicycles5_w16.blob"
$T sample --problem quadrotor --count 8 --seed 21 --out "$out/quadrotor_states.csv"
$T sample --problem bicycles --bicycles 5 --count 8 --seed 21 --out "$out/bicycles5_states.csv"
rm -rf "$tmp"
BLESS_REGRESSION=1 cargo test -p e2e-tests --test regression
