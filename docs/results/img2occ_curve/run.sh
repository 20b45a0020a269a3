#!/usr/bin/env bash
# The Img2Occ learning curve of docs/results.md (Table 1): the tiny preset's default
# training, one run of 3000 end-to-end steps per seed, scored on val with the label rule
# at 300, 1000, 2000 and 3000 steps (POINTS=300,1000 stops the run early, on the same
# schedule; FLAGS="..." adds training options). Run as it is, the script measures today's
# default; each committed file's "options" say what it trained:
#   curve_seedS.json       the old default: frame t alone, L_term on
#                          (FLAGS="--multi-frame 0 --termination-weight 3 --metric-depth-weight 0")
#   curve_k2_seedS.json    K = 2, no L_term (TAG=k2_ FLAGS="--metric-depth-weight 0")
#   curve_k2md_seedS.json  today's default: K = 2, no L_term, L_md on frame t (TAG=k2md_)
# Run from the repository root, alone (2 threads):
#   bash docs/results/img2occ_curve/run.sh SEED [DATA] [WORK]
set -euo pipefail
SEED=${1:?usage: run.sh SEED [DATA] [WORK]}
DATA=${2:-tiny_data/generated/tiny}
WORK=${3:-/tmp/img2occ_curve}
HERE=docs/results/img2occ_curve
TAG=${TAG:-}
start=$(date +%s)
.venv/bin/rwref eval learning-curve --data "$DATA" --preset tiny --out "$WORK/${TAG}seed$SEED" \
  --points "${POINTS:-300,1000,2000,3000}" --steps 3000 --seed "$SEED" --val-every 500 \
  --val-samples 8 --no-progress ${FLAGS:-}
cp "$WORK/${TAG}seed$SEED/curve.json" "$HERE/curve_${TAG}seed$SEED.json"
cp "$WORK/${TAG}seed$SEED/run/val_history.json" "$HERE/val_history_${TAG}seed$SEED.json"
echo "${TAG}seed $SEED: $(( $(date +%s) - start )) s on $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ *//')" \
  >> "$HERE/times.log"
