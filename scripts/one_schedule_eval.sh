#!/bin/bash
# A model folder cut to one schedule (its config's other inference schedules dropped,
# meta.json's default_schedule set to 0), then `tedi-weights eval` on COUNT seeds from FIRST:
# the per-seed comparisons of research/skating/ and the sampler study of
# research/embedded-schedule/ use it.
#
#     bash scripts/one_schedule_eval.sh MODEL_DIR OUT_DIR FIRST COUNT [H,SLOTS,BLOCK [SAMPLER_JSON]]
#
# The schedule defaults to 8,56,1; SAMPLER_JSON sets that schedule's sampler fields, e.g.
# '{"eta": 2, "noise_scale": 1.3, "noise_scale_above": 48}' (weights-tool/src/config.rs).
#
# OUT_DIR gets a copy of MODEL_DIR and its report in OUT_DIR/eval; it must not exist yet, so
# nothing is overwritten. Needs data/cmu-dance.tedids (weights-tool/README.md, Data preparation) and a release build.
set -euo pipefail
if [ $# -lt 4 ] || [ $# -gt 6 ]; then
  echo "usage: $0 MODEL_DIR OUT_DIR FIRST COUNT [H,SLOTS,BLOCK [SAMPLER_JSON]]" >&2
  exit 2
fi
MODEL=$1; OUT=$2; FIRST=$3; COUNT=$4; LAYOUT=${5:-8,56,1}; SAMPLER=${6:-"{}"}
[ -f "$MODEL/config.json" ] && [ -f "$MODEL/meta.json" ] || { echo "$MODEL has no config.json and meta.json" >&2; exit 1; }
[ ! -e "$OUT" ] || { echo "$OUT exists; give a new folder" >&2; exit 1; }
[ -f data/cmu-dance.tedids ] || { echo "data/cmu-dance.tedids is missing (weights-tool/README.md, Data preparation)" >&2; exit 1; }
cp -r "$MODEL" "$OUT"
rm -rf "$OUT/eval"
python3 - "$OUT" "$LAYOUT" "$SAMPLER" <<'PY'
import json, sys
d, layout, sampler = sys.argv[1], tuple(int(x) for x in sys.argv[2].split(",")), json.loads(sys.argv[3])
c = json.load(open(d + "/config.json"))
keep = [s for s in c["inference"] if (s["history"], s["slots"], s["block"]) == layout]
if len(keep) != 1:
    sys.exit(f"{d}/config.json has no single H={layout[0]} {layout[1]}x{layout[2]} schedule: {c['inference']}")
keep[0].update(sampler)
c["inference"] = keep
# Which schedules' ramps training drew, and the schedules a distillation trained between, name
# blocks the cut config may lack; sampling never reads them.
c["diffusion"].pop("ramp_blocks", None)
c["diffusion"].pop("distill", None)
json.dump(c, open(d + "/config.json", "w"), indent=2)
m = json.load(open(d + "/meta.json"))
m["default_schedule"] = 0
json.dump(m, open(d + "/meta.json", "w"), indent=2)
PY
cargo run --release -q -p tedi-weights -- eval --model "$OUT" --dataset data/cmu-dance.tedids \
  --out "$OUT/eval" --frames 5000 --rollouts 4 --seed "$FIRST" --seeds "$COUNT"
