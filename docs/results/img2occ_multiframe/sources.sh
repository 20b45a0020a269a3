#!/usr/bin/env bash
# Rendered-depth error per class (`rwref eval occ-sources`, val) of one run of
# docs/results/table1_terms/run.sh (issue 19, docs/results.md "Table 1, one extra at a time").
# Run from the repository root, alone, after `bash docs/results/table1_terms/run.sh NAME SEED`:
#   bash docs/results/img2occ_multiframe/sources.sh NAME SEED [DATA] [WORK]
set -euo pipefail
NAME=${1:?usage: sources.sh NAME SEED [DATA] [WORK]}
SEED=${2:?usage: sources.sh NAME SEED [DATA] [WORK]}
DATA=${3:-tiny_data/generated/tiny}
WORK=${4:-/tmp/table1_terms}
RUN="$WORK/${NAME}_seed$SEED/step_00300/checkpoint.npz"
test -f "$RUN" || { echo "sources.sh: no $RUN (run table1_terms/run.sh $NAME $SEED first)" >&2; exit 2; }
.venv/bin/rwref eval occ-sources --checkpoint "$RUN" --data "$DATA" --split val --no-progress \
  --out "docs/results/img2occ_multiframe/sources_${NAME}_seed$SEED.json"
