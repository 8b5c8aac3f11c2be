#!/usr/bin/env bash
# Training speed of two tedi-weights binaries side by side, in one run on this machine:
#   scripts/bench_train_ab.sh OLD_BINARY NEW_BINARY [CONFIG] [DATASET] [ROUNDS] [PAUSE_PID]
# Each round runs `train --max-steps 75` with each binary (the new one with 1 thread, then
# with its default threads), alternating so that both see the same machine, and prints the
# seconds per step between steps 25 and 75 of train's own log (start-up left out).
# PAUSE_PID (optional): a process stopped for the measurement (e.g. a training campaign).
set -euo pipefail
old=$1; new=$2
config=${3:-models/default/config-scratch.json}
dataset=${4:-data/cmu-dance.tedids}
rounds=${5:-3}
pause=${6:-}
work=$(mktemp -d)
trap '[ -n "$pause" ] && kill -CONT "$pause" 2>/dev/null; rm -rf "$work"' EXIT
[ -n "$pause" ] && kill -STOP "$pause"
one() {  # name binary threads
  rm -rf "$work/run"
  TEDI_TRAIN_THREADS=$3 "$2" train --config "$config" --dataset "$dataset" --out "$work/run" --max-steps 75 >/dev/null
  awk -F, -v n="$1" 'NR==2{a=$9} NR==4{printf "%-22s %.3f s/step\n", n, ($9-a)/50}' "$work/run/log.csv"
}
for r in $(seq "$rounds"); do
  echo "round $r"
  one "old" "$old" 1
  one "new, 1 thread" "$new" 1
  one "new, default threads" "$new" ""
done
