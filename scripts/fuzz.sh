#!/usr/bin/env bash
# Coverage-guided fuzzing of every parser a user can feed (libFuzzer through cargo-fuzz, with
# AddressSanitizer): BVH, weight blobs (raw bytes, and edits of the real blob with the CRC
# recomputed), rig JSON, guide clips and trajectory CSV into the streamer, servo-link specs.
#
#   scripts/fuzz.sh [SECONDS_PER_TARGET [TARGET...]]   (default 60 s, every target; needs the
#                                                       nightly toolchain)
#
# Each target runs with a 256 MB cap on any single allocation and a 1 GB RSS cap, so
# unbounded memory is a failure like a panic. Crashes land in fuzz/artifacts/<target>/; the
# per-target execution counts go to out/fuzz/summary.md.
set -euo pipefail
cd "$(dirname "$0")/.."
SECS=${1:-60}
shift || true
TARGETS=("$@")
[ ${#TARGETS[@]} -gt 0 ] || TARGETS=(bvh blob_bytes blob_edits rig_json guide_and_trajectory link_spec)
command -v cargo-fuzz >/dev/null || cargo install cargo-fuzz --locked
cargo +nightly fuzz build -O
mkdir -p out/fuzz
seed() { mkdir -p "fuzz/corpus/$1"; }
# Seeds: short real files, so mutations start from valid structure.
seed bvh
for f in data/fixtures/cmu/*.bvh; do head -c 12000 "$f" > "fuzz/corpus/bvh/$(basename "$f")"; done
head -n 160 data/fixtures/cmu/cmu-dance_salsa_01_first480.bvh > fuzz/corpus/bvh/salsa_whole_frames.bvh
seed guide_and_trajectory
{ head -n 200 data/fixtures/cmu/cmu-dance_salsa_01_first480.bvh; printf '\0'; printf '0,0\n0.1,0.02\n0.2,0.05\n'; } \
  > fuzz/corpus/guide_and_trajectory/salsa_and_path
seed rig_json
cp rigs/*.json fuzz/corpus/rig_json/
# Rigs followed by frame bytes (0xFF, then i16 values), so the mapping runs from the start.
for f in rigs/*.json; do
  { cat "$f"; printf '\377'; head -c 6240 models/default/model.tedi | tail -c 2080; } \
    > "fuzz/corpus/rig_json/$(basename "$f" .json)_with_frames"
done
seed link_spec
for s in sim maestro:/dev/ttyACM0 maestro:/dev/ttyACM0@115200#12 ssc32:/dev/ttyUSB0@9600 pca9685:/dev/i2c-1@0x40 \
  bottango:/dev/ttyUSB0 bottango-tcp:127.0.0.1:59225 dynamixel:/dev/ttyUSB0@1000000+release feetech:/dev/ttyACM0 \
  'dynamixel:/dev/ttyUSB0=0-5;maestro:/dev/ttyACM0=head_pan,6-11'; do
  printf '%s' "$s" > "fuzz/corpus/link_spec/$(echo "$s" | tr -c 'a-z0-9' '_')"
done
seed blob_bytes
head -c 4096 models/default/model.tedi > fuzz/corpus/blob_bytes/header
seed blob_edits
printf '\0\0\0\0\0' > fuzz/corpus/blob_edits/none
{
  echo "# Fuzzing summary"
  echo
  echo "\`scripts/fuzz.sh $SECS ${TARGETS[*]}\` on $(date -u +%Y-%m-%d), $SECS s per target, libFuzzer + AddressSanitizer, -malloc_limit_mb=256 -rss_limit_mb=1024."
  echo
  echo "| target | inputs executed | corpus entries | coverage (edges) | crashes |"
  echo "|---|---|---|---|---|"
} > out/fuzz/summary.md
status=0
for t in "${TARGETS[@]}"; do
  max_len=4096
  extra=""
  case $t in
    bvh|guide_and_trajectory) max_len=16384 ;;
    # Each input is a list of edits: longer lists from the start, not after a slow ramp.
    blob_edits) extra="-len_control=0" ;;
  esac
  log=out/fuzz/$t.log
  if cargo +nightly fuzz run -O "$t" -- -max_total_time="$SECS" -max_len=$max_len \
      -malloc_limit_mb=256 -rss_limit_mb=1024 -print_final_stats=1 $extra > "$log" 2>&1; then
    crashes=0
  else
    crashes=1
    status=1
  fi
  execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' | tail -1)
  cov=$(grep -o 'cov: [0-9]*' "$log" | tail -1 | grep -o '[0-9]*')
  corpus=$(find "fuzz/corpus/$t" -type f | wc -l)
  echo "| $t | ${execs:-?} | $corpus | ${cov:-?} | $crashes |" >> out/fuzz/summary.md
  echo "$t: ${execs:-?} inputs, coverage ${cov:-?}, crashes $crashes"
done
cat out/fuzz/summary.md
exit $status
