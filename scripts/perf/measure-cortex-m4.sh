#!/bin/sh
# Reproduces the numbers in docs/perf/cortex-m4.md.
#
#   scripts/perf/measure-cortex-m4.sh [--plain] [--no-self-check] [--no-trace]
#
# 1. Builds scripts/perf/kernel-harness (bare metal, thumbv7em-none-eabihf, release,
#    -C target-cpu=cortex-m4 like the firmware; --plain: without target-cpu).
# 2. Runs it under QEMU (mps2-an386, -icount shift=0): the kernel self-check, then one
#    f32 quadrotor `gradient` timed by SysTick (instructions = ticks x 40), with its
#    stack high-water mark and the result's bits. Exit status 1 if the self-check fails.
# 3. Unless --no-trace: re-runs with -singlestep -d exec,nochain into a trace (about
#    85 MB, deleted afterwards) and prints the exact instruction count of the call, per
#    function (count_instructions.py).
# 4. Builds scripts/perf/host-reference (the same gradient on the host, portable
#    kernels) and diffs its bits against the QEMU run: the assembly path and the host
#    must agree exactly.
#
# Needs qemu-system-arm, binutils-arm-none-eabi (arm-none-eabi-nm) and python3.
set -eu
here=$(cd "$(dirname "$0")" && pwd)
plain=0; features=""; trace=1
for arg in "$@"; do
  case $arg in
    --plain) plain=1 ;;
    --no-self-check) features="--no-default-features" ;;
    --no-trace) trace=0 ;;
    *) echo "unknown argument $arg" >&2; exit 2 ;;
  esac
done
rustup target add thumbv7em-none-eabihf >/dev/null 2>&1 || true
out=${PERF_OUT:-$(mktemp -d)}
mkdir -p "$out"
cd "$here/kernel-harness"
if [ $plain = 1 ]; then
  RUSTFLAGS="-C link-arg=-Tlink.x" cargo build --release $features --target-dir target/plain
  elf=target/plain/thumbv7em-none-eabihf/release/kernel-harness
else
  cargo build --release $features
  elf=target/thumbv7em-none-eabihf/release/kernel-harness
fi
qemu="qemu-system-arm -cpu cortex-m4 -machine mps2-an386 -nographic -monitor none -serial none -semihosting-config enable=on,target=native -icount shift=0"
status=0
timeout 120 $qemu -kernel "$elf" > "$out/qemu.txt" || status=$?
cat "$out/qemu.txt"
if [ $trace = 1 ]; then
  timeout 600 $qemu -singlestep -d exec,nochain -D "$out/trace.txt" -kernel "$elf" > /dev/null || true
  python3 "$here/count_instructions.py" "$out/trace.txt" "$elf" measured_gradient
  rm -f "$out/trace.txt"
fi
cd "$here/host-reference"
cargo run --release -q > "$out/host.txt"
if grep bits "$out/qemu.txt" | diff "$out/host.txt" - > /dev/null; then
  echo "host and target gradients: bit-identical"
else
  echo "host and target gradients DIFFER:"; grep bits "$out/qemu.txt" | diff "$out/host.txt" - || true
  status=1
fi
exit $status
