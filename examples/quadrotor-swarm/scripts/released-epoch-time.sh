#!/usr/bin/env bash
# Per-epoch time of the authors' released code (`example_multi_quadcopter.py`, JFB) at
# N quadrotors, batch 50, nt 160, T 4.5 (the script's defaults but N), for comparison
# with `swarm-train`'s per-epoch time at the same N, batch and nt. The released code is
# not part of this repository: pass its archive (`jfb-for-implicit-oc-main.zip` of
# Rish0506/ImplicitSOC at commit 19f3ebb).
#
# Usage: released-epoch-time.sh ZIP N [EPOCHS]
# Needs python3 with torch, numpy, pandas, matplotlib, psutil, cvxpy and cvxpylayers
# (the released README's requirements; CVXPolicy.py imports cvxpylayers at start).
# Prints the released trainer's "Epoch … Time: …s" lines.
set -euo pipefail
zip=$1
n=$2
epochs=${3:-5}
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
unzip -q "$zip" -d "$dir"
cd "$dir/jfb-for-implicit-oc-main"
MPLBACKEND=Agg OMP_NUM_THREADS=2 python3 example_multi_quadcopter.py --num_quadcopters "$n" \
  --batch_size 50 --nt 160 --t_final 4.5 --epochs "$epochs" --n_trials 1 --seed 1015 |
  grep -E '^Epoch' | sed -E 's/ \| (HJB|Adj|Grad|CPU|Max|GPU|max_|res_|avg_).*Time:/ | Time:/; s/ \| CPU Mem.*//'
