#!/bin/bash
# A model folder cut to the H=8 56x1 schedule (its config's other inference schedules dropped,
# meta.json's default_schedule set to 0), then `tedi-weights eval` on COUNT seeds from FIRST:
# the per-seed comparisons of research/skating/ (the per-seed tables) use it.
#
#     bash scripts/one_schedule_eval.sh MODEL_DIR OUT_DIR FIRST COUNT
#
# OUT_DIR gets a copy of MODEL_DIR and its report in OUT_DIR/eval; it must not exist yet, so
# nothing is overwritten. Needs data/cmu-dance.tedids (weights-tool/README.md, Data preparation) and a release build.
set -euo pipefail
if [ $# -ne 4 ]; then
  echo "usage: $0 MODEL_DIR OUT_DIR FIRST COUNT" >&2
  exit 2
fi
MODEL=$1; OUT=$2; FIRST=$3; COUNT=$4
[ -f "$MODEL/config.json" ] && [ -f "$MODEL/meta.json" ] || { echo "$MODEL has no config.json and meta.json" >&2; exit 1; }
[ ! -e "$OUT" ] || { echo "$OUT exists; give a new folder" >&2; exit 1; }
[ -f data/cmu-dance.tedids ] || { echo "data/cmu-dance.tedids is missing (weights-tool/README.md, Data preparation)" >&2; exit 1; }
cp -r "$MODEL" "$OUT"
rm -rf "$OUT/eval"
python3 - "$OUT" <<'PY'
import json, sys
d = sys.argv[1]
c = json.load(open(d + "/config.json"))
keep = [s for s in c["inference"] if (s["history"], s["slots"], s["block"]) == (8, 56, 1)]
if len(keep) != 1:
    sys.exit(f"{d}/config.json has no single H=8 56x1 schedule: {c['inference']}")
c["inference"] = keep
json.dump(c, open(d + "/config.json", "w"), indent=2)
m = json.load(open(d + "/meta.json"))
m["default_schedule"] = 0
json.dump(m, open(d + "/meta.json", "w"), indent=2)
PY
cargo run --release -q -p tedi-weights -- eval --model "$OUT" --dataset data/cmu-dance.tedids \
  --out "$OUT/eval" --frames 5000 --rollouts 4 --seed "$FIRST" --seeds "$COUNT"
