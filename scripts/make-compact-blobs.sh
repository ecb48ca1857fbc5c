#!/usr/bin/env bash
# Writes the compact PIL fixtures docs/perf/blobs/*_{f16,i8}.blob from the f32 ones
# (same header, weights rounded to binary16 / quantized per row to int8), with
# `host-trainer export --blob SRC --element f16|int8` (its only flags; the bytes depend on
# nothing else): the quadrotor 4x128 and the trained 5- and 20-bicycle controllers.
# docs/perf/blobs/provenance.md says how the f32 blobs were trained (their arithmetic).
#
#   scripts/make-compact-blobs.sh           # write them
#   scripts/make-compact-blobs.sh --check   # compare with the committed files, byte for
#                                           # byte (writes nothing; CI runs this)
#
# HT=path/to/host-trainer uses that binary instead of building the release one.
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=scripts/fixture-args.sh
. scripts/fixture-args.sh
dir=docs/perf/blobs
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
status=0
for src in quadrotor_4x128 bicycles5_trained_4x128 bicycles20_trained_4x128; do
  for element in f16 int8; do
    file="${src}_${element/int8/i8}.blob"
    "$HT" export --blob "$dir/$src.blob" --element "$element" --out "$tmp/$file" --quiet
    if [ "$check" = 0 ]; then
      cp "$tmp/$file" "$dir/$file"
    elif cmp -s "$tmp/$file" "$dir/$file"; then
      echo "$file: identical"
    else
      echo "$file: differs from the committed file (scripts/make-compact-blobs.sh writes it)" >&2
      status=1
    fi
  done
done
exit "$status"
