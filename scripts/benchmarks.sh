#!/usr/bin/env bash
# Regenerates every figure in BENCHMARKS.md into out/benchmarks/.
#
#   scripts/benchmarks.sh             about 25-40 minutes on the 2-core machine (the million-frame
#                                     soak is 14-18 of them, the side-by-side comparison 6-10)
#   scripts/benchmarks.sh --retrain   also retrains the two ablation models from scratch
#                                     (ramp-only levels, fixed-window baseline; 65 minutes,
#                                     both at once on the 2 cores) instead of using the
#                                     committed ones in models/ablations/
#
# The quality figures need data/cmu-dance.tedids, built here from ../shared/data when missing.
# The committed benchmarks/compare/ and models/default/eval/ are what this script wrote.
set -euo pipefail
cd "$(dirname "$0")/.."
RETRAIN=0
[ "${1:-}" = "--retrain" ] && RETRAIN=1
OUT=out/benchmarks
mkdir -p "$OUT"
cargo build --release -p tedi-weights -p tedi-host-sim
W=target/release/tedi-weights
S=target/release/tedi-sim
# Performance side by side (one thread for burn's float network).
RAYON_NUM_THREADS=1 $W bench --passes 40 | tee "$OUT/bench.md"
# Sizes and costliest layers of the blob.
$W inspect --blob models/default/model.tedi | tee "$OUT/blob.txt"
# Float vs fixed: one pass and streaming on shared noise, decoder agreement.
cargo test --release -p tedi-tests --test quantized -- --nocapture 2>&1 | grep -E "PassError|per-frame RMS|300 frames" | tee "$OUT/quantized.txt"
# Firmware: flash, RAM, stack, instructions per frame under QEMU.
python3 firmware-example/measure.py | tee "$OUT/firmware.txt"
# Quality: every variant on the same primer, seed, data and metrics.
if [ ! -f data/cmu-dance.tedids ] && [ -d ../shared/data/cmu-dance ]; then
  $W dataset --input ../shared/data/cmu-dance --output data/cmu-dance.tedids --keep-rest-frames
fi
if [ -f data/cmu-dance.tedids ]; then
  if [ $RETRAIN = 1 ]; then
    for n in ramp-only window; do
      $W train --config research/configs/$n.json --dataset data/cmu-dance.tedids --out runs/$n > runs/$n.log 2>&1 &
    done
    wait
    for n in ramp-only window; do
      $W export-model --run runs/$n --dataset data/cmu-dance.tedids --out models/ablations/$n --default-schedule 1 \
        --licence "$(python3 -c "import json;print(json.load(open('models/default/meta.json'))['licence'])")" \
        --provenance "tedi-weights train --config research/configs/$n.json --dataset data/cmu-dance.tedids --out runs/$n"
    done
  fi
  $W compare --model models/default --ramp-only models/ablations/ramp-only --window models/ablations/window \
    --blob models/default/model.tedi --dataset data/cmu-dance.tedids --out "$OUT/compare" --frames 5000 --rollouts 4 \
    --alive-seeds 4 --alive-frames 2000
  # Collapse over twelve more seeds, the blob's B = 4 (staggered) and B = 1 schedules (float own
  # noise, float core noise, fixed point).
  for b in "14x4 staggered" 56x1; do
    $W compare --model models/default --blob models/default/model.tedi --dataset data/cmu-dance.tedids \
      --out "$OUT/collapse-${b%% *}" --frames 1050 --rollouts 1 --alive-seeds 12 --alive-frames 2000 --seed 10 --only "$b"
  done
  $W eval --model models/default --dataset data/cmu-dance.tedids --out "$OUT/eval" --frames 5000 --rollouts 4
else
  echo "SKIPPED the quality figures: no data/cmu-dance.tedids and no ../shared/data/cmu-dance"
fi
# One million fixed-point frames.
$S soak --frames 1000000 --block 4 --seed 1 | tee "$OUT/soak.txt"
