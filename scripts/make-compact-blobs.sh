#!/usr/bin/env bash
# Writes the compact PIL fixtures docs/perf/blobs/quadrotor_4x128_{f16,i8}.blob from the
# f32 fixture (same header, weights rounded to binary16 / quantized per row to int8).
set -euo pipefail
cd "$(dirname "$0")/.."
src=docs/perf/blobs/quadrotor_4x128.blob
cargo run --release --quiet -p firmware-sim --example reencode_blob -- "$src" f16 docs/perf/blobs/quadrotor_4x128_f16.blob
cargo run --release --quiet -p firmware-sim --example reencode_blob -- "$src" int8 docs/perf/blobs/quadrotor_4x128_i8.blob
