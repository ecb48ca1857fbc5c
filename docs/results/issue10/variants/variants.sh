#!/usr/bin/env bash
# variants.sh WEIGHTS STATES OUT_CSV: each gradient variant's cosine with the exact
# (implicit) gradient at fixed weights, its work units and the wall time of one
# `host-trainer grad` call (one thread, process start included); RESULTS section 8.2.
set -euo pipefail
HT=${HT:-./target/release/host-trainer}
W=$1; S=$2; OUT=$3
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
run() { # name, flags...
  local name=$1; shift
  local t0 t1
  t0=$(date +%s.%N)
  "$HT" grad --weights "$W" --states "$S" --threads 1 "$@" --out "$tmp/$name.json" > /dev/null
  t1=$(date +%s.%N)
  echo "$name $(echo "$t1 - $t0" | bc)" >> "$tmp/times"
}
run implicit --mode implicit
run jfb --mode jfb
run jfb-diag --mode jfb-diag
run jfb-k5 --mode jfb-k --unroll-k 5
run jfb-k20 --mode jfb-k --unroll-k 20
run jfb-k100 --mode jfb-k --unroll-k 100
run unrolled100 --mode unrolled --unroll-k 100
run damped0.1 --mode implicit --damping 0.1
run damped1 --mode implicit --damping 1
run damped10 --mode implicit --damping 10
python3 - "$tmp" "$OUT" <<'PY'
import json, math, sys
tmp, out = sys.argv[1], sys.argv[2]
times = dict(l.split() for l in open(f"{tmp}/times"))
def flat(name):
    d = json.load(open(f"{tmp}/{name}.json"))
    v = [x for t in d["tensors"] for x in t["data"]]
    return d, v
_, ref = flat("implicit")
nr = math.sqrt(sum(x * x for x in ref))
with open(out, "w") as f:
    f.write("variant,cosine_with_implicit,norm_ratio,work_units,seconds\n")
    for name in times:
        d, v = flat(name)
        nv = math.sqrt(sum(x * x for x in v))
        c = sum(a * b for a, b in zip(v, ref)) / (nv * nr)
        f.write(f"{name},{c:.6f},{nv / nr:.4f},{d['work_units']},{float(times[name]):.2f}\n")
print(open(out).read())
PY
