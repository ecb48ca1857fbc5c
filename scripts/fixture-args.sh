# Sourced by scripts/make-regression-blobs.sh and scripts/make-compact-blobs.sh (from
# the workspace root): reads their one optional argument, --check, into $check (1: only
# compare with the committed files), and sets $HT to the host-trainer binary (the
# caller's HT, or the release build, built here).
check=0
case "${1:-}" in
  --check) check=1 ;;
  "") ;;
  *) echo "usage: $0 [--check]" >&2; exit 2 ;;
esac
if [ -z "${HT:-}" ]; then
  cargo build --release --quiet -p host-trainer
  HT=./target/release/host-trainer
fi
