#!/usr/bin/env bash
# Fixed-point streams of one blob over many seeds: per seed the soak's lowest 500-frame block
# of running variance over the run as a share of the validation data's mean (3.65e-3 m^2,
# models/default/eval/report.md) and the activation clamps; then a summary line.
#
#   scripts/soak_seeds.sh BLOB BLOCK FIRST_SEED LAST_SEED [FRAMES]   (FRAMES default 2000)
#
# e.g. scripts/soak_seeds.sh models/default/model.tedi 4 11 50
# The block includes frames 0-499, so it is a proxy of eval's "lowest block after frame 500".
set -euo pipefail
cd "$(dirname "$0")/.."
if [ $# -lt 4 ]; then
  echo "usage: $0 BLOB BLOCK FIRST_SEED LAST_SEED [FRAMES]" >&2
  exit 2
fi
BLOB=$1 BLOCK=$2 FIRST=$3 LAST=$4 FRAMES=${5:-2000}
[ -f "$BLOB" ] || { echo "no blob file $BLOB" >&2; exit 2; }
for v in "$BLOCK" "$FIRST" "$LAST" "$FRAMES"; do
  [[ $v =~ ^[0-9]+$ ]] || { echo "'$v' is not a whole number" >&2; exit 2; }
done
S=target/release/tedi-sim
[ -x $S ] || cargo build --release -p tedi-host-sim >&2
DATA_MEAN=3.65e-3
TMP=$(mktemp)
ERR=$(mktemp)
trap 'rm -f "$TMP" "$ERR"' EXIT
echo "seed lowest_block_over_data_mean clamps"
for seed in $(seq "$FIRST" "$LAST"); do
  out=$($S soak --frames "$FRAMES" --block "$BLOCK" --seed "$seed" --model "$BLOB" --json 2>"$ERR") ||
    { echo "seed $seed: tedi-sim soak failed:" >&2; grep -v "frames/s" "$ERR" >&2; exit 1; }
  python3 -c 'import json, sys
r = json.loads(sys.argv[2])
clamps = sum(r["layer_saturations"]) + r["sampler_saturations"]
print("%d %.3f %d" % (r["seed"], r["variance_lowest_block_m2"] / float(sys.argv[1]), clamps))' "$DATA_MEAN" "$out" |
    tee -a "$TMP"
done
sort -g -k2 "$TMP" | awk '
  { n++; v[n] = $2; c += $3; if ($3 > 0) cs++; if ($2 < 0.1) lo1++; if ($2 < 0.5) lo5++ }
  END {
    if (n == 0) exit 1
    med = (n % 2) ? v[(n + 1) / 2] : (v[n / 2] + v[n / 2 + 1]) / 2
    printf "%d seeds: median %.2f, lowest %.2f, under 0.1 (collapsed) %d, under 0.5 %d; %d clamps in %d streams\n",
      n, med, v[1], lo1 + 0, lo5 + 0, c, cs + 0
  }'
