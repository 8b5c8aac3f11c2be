#!/usr/bin/env bash
# Regenerates every figure in BENCHMARKS.md into out/benchmarks/ (about 45 minutes on the
# 2-core machine, most of it the million-frame soak; the float eval needs ../shared/data).
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p out/benchmarks
cargo build --release -p tedi-weights -p tedi-host-sim
W=target/release/tedi-weights
S=target/release/tedi-sim
# Performance side by side (one thread for burn's float network).
RAYON_NUM_THREADS=1 $W bench --passes 40 | tee out/benchmarks/bench.md
# Sizes and costliest layers of the blob.
$W inspect --blob models/default/model.tedi | tee out/benchmarks/blob.txt
# Float vs fixed: one pass and streaming on shared noise, decoder agreement.
cargo test --release -p tedi-tests --test quantized -- --nocapture 2>&1 | grep -E "PassError|per-frame RMS|300 frames" | tee out/benchmarks/quantized.txt
# Firmware: flash, RAM, stack, instructions per frame under QEMU.
python3 firmware-example/measure.py | tee out/benchmarks/firmware.txt
# Quality of the float schedules (H = 0 vs 8, B = 1, 2, 4): needs the dataset file.
if [ -f data/cmu-dance.tedids ]; then
  $W eval --model models/default --dataset data/cmu-dance.tedids --out out/benchmarks/eval --frames 5000 --rollouts 4
fi
# One million fixed-point frames.
$S soak --frames 1000000 --block 4 --seed 1 | tee out/benchmarks/soak.txt
