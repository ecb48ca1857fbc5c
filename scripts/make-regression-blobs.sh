#!/usr/bin/env bash
# Writes the regression fixtures of tests/fixtures/regression/ (the small trained
# controllers, their initial states and the optimal costs of those states) by running the
# commands of tests/fixtures/regression/provenance.txt, which pin every flag the bytes
# depend on and record the arithmetic (f32 products, f32 weights); then records the
# controllers' closed-loop figures (tests/tests/regression.rs with BLESS_REGRESSION=1).
# Rerun only for a deliberate change of the controllers' results (or of their recipe in
# provenance.txt), and review what it prints and the diff before committing.
#
#   scripts/make-regression-blobs.sh           # write the fixtures, re-bless the figures
#   scripts/make-regression-blobs.sh --check   # only compare the outputs with the committed
#                                              # files, byte for byte (writes nothing)
#
# HT=path/to/host-trainer uses that binary instead of building the release one (the
# bytes do not depend on the build profile: `cargo test -p e2e-tests --test regression`
# reproduces them in the test profile).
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
# shellcheck source=scripts/fixture-args.sh
. scripts/fixture-args.sh
T=$(realpath "$HT")
out=tests/fixtures/regression
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
# One entry per line: comments and blank lines dropped, indented lines joined to the
# entry above (the format provenance.txt describes).
entries=$(awk '/^#/ || /^[ \t]*$/ { next }
               /^[ \t]/ { sub(/^[ \t]+/, ""); line = line " " $0; next }
               { if (line != "") print line; line = $0 }
               END { if (line != "") print line }' "$out/provenance.txt")
names=()
while read -r name command flags; do
  # shellcheck disable=SC2086 # the flags are words by design
  if [ "$command" = train ]; then
    (cd "$tmp" && "$T" train $flags --out "$name.run" --quiet)
    cp "$tmp/$name.run/controller.blob" "$tmp/$name"
  else
    (cd "$tmp" && "$T" "$command" $flags --out "$name" >/dev/null)
  fi
  names+=("$name")
done <<< "$entries"
if [ "$check" = 1 ]; then
  status=0
  for name in "${names[@]}"; do
    if cmp -s "$tmp/$name" "$out/$name"; then
      echo "$name: identical"
    else
      echo "$name: differs from the committed file" >&2
      status=1
    fi
  done
  exit "$status"
fi
for name in "${names[@]}"; do
  cp "$tmp/$name" "$out/$name"
done
# --nocapture: the old-against-new table is printed even when the bless is accepted.
BLESS_REGRESSION=1 BLESS_ALLOW_CHANGE="${BLESS_ALLOW_CHANGE:-0}" \
  cargo test -p e2e-tests --test regression -- --nocapture --test-threads 1
