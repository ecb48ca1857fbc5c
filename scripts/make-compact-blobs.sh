#!/usr/bin/env bash
# Writes the compact PIL fixtures docs/perf/blobs/*_{f16,i8}.blob from the f32 ones
# (same header, weights rounded to binary16 / quantized per row to int8), with
# `host-trainer export --blob`: the quadrotor 4x128 and the trained 5- and 20-bicycle
# controllers.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet -p host-trainer
for src in quadrotor_4x128 bicycles5_trained_4x128 bicycles20_trained_4x128; do
  ./target/release/host-trainer export --blob "docs/perf/blobs/$src.blob" --element f16 \
    --out "docs/perf/blobs/${src}_f16.blob"
  ./target/release/host-trainer export --blob "docs/perf/blobs/$src.blob" --element int8 \
    --out "docs/perf/blobs/${src}_i8.blob"
done
