#!/usr/bin/env bash
# The scorecard of a training campaign's latest checkpoint, so it can be judged before it ends:
#   scripts/campaign_eval.sh RUN DATASET OUT [FRAMES]
# Exports RUN's checkpoint EMA as a model folder (OUT/model), then runs `eval` unconditioned
# ("any", every validation clip) and for each of the model's styles (that style's validation
# clips), and writes OUT/summary.md: the B = 4 staggered schedule's scorecard row of each.
set -euo pipefail
run=$1; dataset=$2; out=$3; frames=${4:-1000}
bin=${TEDI_WEIGHTS:-target/release/tedi-weights}
mkdir -p "$out"
step=$(sed 's/[^0-9]//g' "$run/checkpoint/state.json")
"$bin" export-model --run "$run" --dataset "$dataset" --out "$out/model" --licence "CMU terms (campaign checkpoint)" \
  --provenance "checkpoint of $run at step $step" --default-schedule 4 >/dev/null
styles=$(python3 -c "import json,sys; print(' '.join(['any'] + json.load(open(sys.argv[1]))['styles']))" "$out/model/meta.json")
{
  echo "# $run at step $step: the B = 4 staggered schedule, $frames frames, seed 1"
  echo
  echo "Command: \`scripts/campaign_eval.sh $run $dataset $out $frames\`"
  echo
  echo "| style | lowest block / data | mean running var. / data | Fréchet x data | diversity m (x data) | foot skating x data | support-point skating x data | hip 5th pct. | wrist 95th pct. | joint-angle range | straightness | jerk x data | novelty |"
  echo "|---|---|---|---|---|---|---|---|---|---|---|---|---|"
} > "$out/summary.md"
for s in $styles; do
  "$bin" eval --model "$out/model" --dataset "$dataset" --out "$out/$s" --frames "$frames" --rollouts 2 --seeds 1 --style "$s" >/dev/null
  row=$(grep '^| H=8, 14x4 staggered' "$out/$s/report.md" | head -1 | cut -d'|' -f3-)
  gap=$(grep -o 'train [0-9.]* / validation [0-9.]* over the 8 nearly clean slots' "$out/$s/report.md" | head -1)
  echo "| $s |$row" >> "$out/summary.md"
  echo "- $s: denoising error $gap" >> "$out/gaps.txt"
done
echo >> "$out/summary.md"
cat "$out/gaps.txt" >> "$out/summary.md"
echo "wrote $out/summary.md"
