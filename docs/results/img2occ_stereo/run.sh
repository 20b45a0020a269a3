#!/usr/bin/env bash
# Temporal stereo depth (issue 19 item 3, docs/results.md): the tiny preset's default 300-step
# Img2Occ run with the stereo depth head (--stereo), scored on val with the label rule, and
# the rendered-depth error per class (`rwref eval occ-sources`) of it and of the same run
# without the head (the "default" run of docs/results/table1_terms/run.sh, seed SEED).
# Run from the repository root, alone (2 threads), after table1_terms/run.sh default SEED:
#   bash docs/results/img2occ_stereo/run.sh SEED [DATA] [WORK] [MONO_RUN]
set -euo pipefail
SEED=${1:?usage: run.sh SEED [DATA] [WORK] [MONO_RUN]}
DATA=${2:-tiny_data/generated/tiny}
WORK=${3:-/tmp/img2occ_stereo}
MONO=${4:-/tmp/table1_terms/default_seed$SEED}
HERE=docs/results/img2occ_stereo
test -f "$MONO/step_00300/checkpoint.npz" || { echo "run.sh: no $MONO/step_00300/checkpoint.npz" >&2; exit 2; }
start=$(date +%s)
.venv/bin/rwref eval learning-curve --data "$DATA" --preset tiny --out "$WORK/stereo_seed$SEED" \
  --points 300 --steps 300 --seed "$SEED" --val-every 300 --val-samples 8 --no-progress --stereo \
  --multi-frame 0 --termination-weight 3 --metric-depth-weight 0   # table1_terms's `default` row
cp "$WORK/stereo_seed$SEED/curve.json" "$HERE/stereo_seed$SEED.json"
echo "stereo seed $SEED: $(( $(date +%s) - start )) s on $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ *//')" \
  >> "$HERE/times.log"
for which in stereo mono; do
  run="$WORK/stereo_seed$SEED"; [ "$which" = mono ] && run="$MONO"
  .venv/bin/rwref eval occ-sources --checkpoint "$run/step_00300/checkpoint.npz" --data "$DATA" \
    --split val --no-progress --out "$HERE/sources_${which}_seed$SEED.json"
done
