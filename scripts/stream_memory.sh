#!/usr/bin/env bash
# Resident memory of an endless stream: `tedi-sim stream --frames 0` (B = 4, as fast as the
# core goes, or paced at 30 fps with REALTIME=1) sampled every SAMPLE seconds for SECONDS, then
# stopped with SIGTERM (which finishes the files).
# Usage: [REALTIME=1] scripts/stream_memory.sh [SECONDS [SAMPLE]]
set -euo pipefail
seconds=${1:-90}
sample=${2:-15}
out=$(mktemp -d)
cargo build -q --release -p tedi-host-sim
# A copy, so that a rebuild during a long measurement does not meet a running executable.
cp target/release/tedi-sim "$out.bin"
pace=()
if [ "${REALTIME:-0}" = 1 ]; then pace=(--realtime); fi
"$out.bin" stream "$out" --frames 0 --block 4 "${pace[@]}" > "$out.log" 2>&1 &
pid=$!
trap 'kill -TERM $pid 2>/dev/null || true' EXIT
echo "seconds  VmRSS_kB  stream.jsonl_MB"
for ((t = sample; t <= seconds; t += sample)); do
  sleep "$sample"
  rss=$(awk '/VmRSS/ {print $2}' /proc/$pid/status)
  mb=$(du -m "$out/.tedi-sim-partial-$pid/stream.jsonl" | cut -f1)
  echo "$t  $rss  $mb"
done
kill -TERM $pid
wait $pid || true
trap - EXIT
grep "interrupted" "$out.log"
rm -rf "$out" "$out.log" "$out.bin"
