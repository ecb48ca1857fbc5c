#!/usr/bin/env bash
# Trains the small controllers committed in tests/fixtures/regression/ and their initial
# states with the current code and presets, then records their closed-loop figures
# (tests/tests/regression.rs with BLESS_REGRESSION=1). Rerun only for a deliberate change
# of the controller's results, and review what it prints and the diff before committing.
#
# The bless step prints each state's recorded figures against the new ones and refuses
# (nothing is written, the test fails) when any of them moves by more than the bound
# stated in tests/tests/regression.rs (BLESS_BOUND). After reviewing the table, accept a
# larger change with
#
#   BLESS_ALLOW_CHANGE=1 scripts/make-regression-blobs.sh
#
# A new blob (retrained controller) always moves the figures, so it needs that flag. After
# a refusal the blobs and states are already replaced: `git checkout tests/fixtures/regression`
# restores the committed fixtures.
# The README quotes figures measured on bicycles5_w16 (the Newton sentence);
# tests/tests/regression.rs compares them, so update the README with what the bless
# prints if they change.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -p host-trainer
T=./target/release/host-trainer
out=tests/fixtures/regression
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
$T train --problem quadrotor --epochs 60 --width 16 --depth 3 --batch 32 --val-size 16 \
  --lr 0.01 --seed 1 --checkpoint-every 0 --quiet --out "$tmp/quadrotor"
$T train --problem bicycles --bicycles 5 --epochs 40 --width 16 --depth 3 --batch 32 \
  --val-size 16 --seed 1 --checkpoint-every 0 --quiet --out "$tmp/bicycles5"
cp "$tmp/quadrotor/controller.blob" "$out/quadrotor_w16.blob"
cp "$tmp/bicycles5/controller.blob" "$out/bicycles5_w16.blob"
$T sample --problem quadrotor --count 8 --seed 21 --out "$out/quadrotor_states.csv"
$T sample --problem bicycles --bicycles 5 --count 8 --seed 21 --out "$out/bicycles5_states.csv"
# --nocapture: the old-against-new table is printed even when the bless is accepted.
BLESS_REGRESSION=1 BLESS_ALLOW_CHANGE="${BLESS_ALLOW_CHANGE:-0}" \
  cargo test -p e2e-tests --test regression -- --nocapture --test-threads 1
