#!/usr/bin/env bash
# Writes the compact PIL fixtures docs/perf/blobs/quadrotor_4x128_{f16,i8}.blob from the
# f32 fixture (same header, weights rounded to binary16 / quantized per row to int8),
# with `host-trainer export --blob`.
set -euo pipefail
cd "$(dirname "$0")/.."
src=docs/perf/blobs/quadrotor_4x128.blob
cargo build --release --quiet -p host-trainer
./target/release/host-trainer export --blob "$src" --element f16 --out docs/perf/blobs/quadrotor_4x128_f16.blob
./target/release/host-trainer export --blob "$src" --element int8 --out docs/perf/blobs/quadrotor_4x128_i8.blob
