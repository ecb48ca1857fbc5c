#!/usr/bin/env bash
# ablation-bicycles5.sh OUT_DIR [ROW ...]: the 5-bicycle ablation of docs/RESULTS.md,
# section 8.6. Each row changes one lever of the preset (or, for "paper", takes the
# paper's recipe), trains seeds 0, 1 and 2 with one thread each, two runs at a time, and
# scores every run on the 100 held-out states of section 8 against the committed
# multi-start reference. Results go to OUT_DIR/ablation.csv, one line per run.
#
# The rows run at 300 epochs (the preset's schedule compressed to 300 epochs), not the
# preset's 800, so that 12 rows x 3 seeds fit in about two hours of the 2-core machine;
# the row "preset800" is the full preset for the budget lever.
set -euo pipefail
OUT=${1:?usage: ablation-bicycles5.sh OUT_DIR [ROW ...]}
shift
HT=${HT:-./target/release/host-trainer}
HELD=${HELD:-$OUT/held5.csv}
REF=${REF:-docs/results/issue10/held5-opt-ms.csv}
EPOCHS=${EPOCHS:-300}
SEEDS=${SEEDS:-"0 1 2"}
JOBS=${JOBS:-2}
mkdir -p "$OUT"
[ -f "$HELD" ] || "$HT" sample --problem bicycles --count 100 --seed 424242 --out "$HELD" > /dev/null

# row name -> the flags it adds to `train --problem bicycles`. The rows up to fixed800
# were measured against the preset as it was until 2026-12-21 (300 fresh states every
# epoch), so they pin those two flags ($OLD); the preset now trains one fixed set of 200
# (row fixed200, no flags).
row_flags() {
  local e=$EPOCHS OLD="--batch 300 --resample true"
  case $1 in
    paper)      echo "--mode jfb --scheduler plateau --lr 1e-2 --batch 300 --resample false --solver gradient --epochs 150" ;;
    preset800)  echo "$OLD" ;;
    fixed200)   echo "" ;;
    batch200)   echo "--batch 200 --resample true" ;;
    batch150)   echo "--batch 150 --resample true" ;;
    base)       echo "--epochs $e $OLD" ;;
    epochs150)  echo "--epochs 150 $OLD" ;;
    fixed)      echo "--epochs $e --batch 300 --resample false" ;;
    plateau)    echo "--epochs $e --scheduler plateau $OLD" ;;
    constant)   echo "--epochs $e --scheduler constant $OLD" ;;
    warm)       echo "--epochs $e --scheduler warm-restarts --restart-period 20 --restart-mult 2 $OLD" ;;
    batch100)   echo "--epochs $e --batch 100 --resample true" ;;
    jfb)        echo "--epochs $e --mode jfb $OLD" ;;
    implicit)   echo "--epochs $e --mode implicit $OLD" ;;
    jfbk5)      echo "--epochs $e --mode jfb-k --unroll-k 5 $OLD" ;;
    width64)    echo "--epochs $e --width 64 $OLD" ;;
    depth2)     echo "--epochs $e --depth 2 $OLD" ;;
    rank2)      echo "--epochs $e --rank 2 $OLD" ;;
    time025)    echo "--epochs $e --time-scale 0.25 $OLD" ;;
    time4)      echo "--epochs $e --time-scale 4 $OLD" ;;
    hjb)        echo "--epochs $e --hjb-penalty ${HJB_PENALTY:-1} $OLD" ;;
    terminal)   echo "--epochs $e --terminal-penalty ${TERMINAL_PENALTY:-1} $OLD" ;;
    *) echo "unknown row $1" >&2; return 1 ;;
  esac
}

ROWS=("$@")
[ ${#ROWS[@]} -gt 0 ] || ROWS=(paper base jfb implicit fixed plateau warm batch100 jfbk5 width64 depth2 rank2)

run_one() {
  local row=$1 seed=$2 dir="$OUT/$1-s$2"
  local flags
  flags=$(row_flags "$row")
  if [ ! -f "$dir/weights.json" ]; then
    rm -rf "$dir"
    local t0 t1
    t0=$(date +%s)
    # shellcheck disable=SC2086
    "$HT" train --problem bicycles --seed "$seed" --threads 1 --val-size 100 --val-every 50 \
      $flags --quiet --out "$dir" > "$dir.log" 2>&1 || {
      echo "$row seed $seed: training failed, see $dir.log" >&2
      return 1
    }
    t1=$(date +%s)
    echo $((t1 - t0)) > "$dir/wall_seconds"
  fi
  local line
  line=$(HT=$HT docs/results/issue10/heldout-ratio.sh "$dir/weights.json" "$HELD" "$REF" 1)
  local ratio worst
  ratio=$(sed -E 's/.* ratio ([0-9.]+) .*/\1/' <<< "$line")
  worst=$(sed -E 's/.* worst ([0-9.]+) .*/\1/' <<< "$line")
  local val
  val=$(python3 -c "import json,sys; print(json.load(open(sys.argv[1])).get('final_val_loss',''))" "$dir/summary.json" 2>/dev/null || true)
  echo "$row,$seed,$ratio,$worst,$val,$(cat "$dir/wall_seconds"),\"$flags\"" >> "$OUT/ablation.csv"
}
export -f run_one row_flags
export OUT HT HELD REF EPOCHS

[ -f "$OUT/ablation.csv" ] || echo "row,seed,heldout_ratio,worst,final_val_loss,wall_seconds,flags" > "$OUT/ablation.csv"
for row in "${ROWS[@]}"; do
  row_flags "$row" > /dev/null
  for s in $SEEDS; do echo "$row $s"; done
done | xargs -P "$JOBS" -L 1 bash -c 'run_one "$0" "$1"'
