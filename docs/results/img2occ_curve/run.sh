#!/usr/bin/env bash
# The Img2Occ learning curve of docs/results.md (Table 1): the tiny preset's default
# training, one run of 3000 end-to-end steps per seed, scored on val with the label rule
# at 300, 1000, 2000 and 3000 steps (POINTS=300,1000 stops the run early, on the same
# schedule). The committed curve_seed*.json are of the old default: no multi-frame labels,
# L_term on (K = 0, L_term weight 3: the "options" in each file); run today, the
# script measures the current default (K = 2, no L_term). Run from the repository root,
# alone (2 threads):
#   bash docs/results/img2occ_curve/run.sh SEED [DATA] [WORK]
set -euo pipefail
SEED=${1:?usage: run.sh SEED [DATA] [WORK]}
DATA=${2:-tiny_data/generated/tiny}
WORK=${3:-/tmp/img2occ_curve}
HERE=docs/results/img2occ_curve
start=$(date +%s)
.venv/bin/rwref eval learning-curve --data "$DATA" --preset tiny --out "$WORK/seed$SEED" \
  --points "${POINTS:-300,1000,2000,3000}" --steps 3000 --seed "$SEED" --val-every 500 \
  --val-samples 8 --no-progress
cp "$WORK/seed$SEED/curve.json" "$HERE/curve_seed$SEED.json"
cp "$WORK/seed$SEED/run/val_history.json" "$HERE/val_history_seed$SEED.json"
echo "seed $SEED: $(( $(date +%s) - start )) s on $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ *//')" \
  >> "$HERE/times.log"
