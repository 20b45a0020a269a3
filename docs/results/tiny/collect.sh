#!/usr/bin/env bash
# docs/results.md's pipeline numbers from one `rwref pipeline --preset tiny` run: the tables
# the pipeline wrote on the held-out test split (RUN/tables) are copied to
# docs/results/tiny_test/ (*_test.*), and the same checkpoints are scored on val with the
# pipeline's own commands and --split val (RUN/val_tables), copied to docs/results/tiny/.
# Run from the repository root, alone, after the pipeline:
#   bash docs/results/tiny/collect.sh [RUN] [DATA]
set -euo pipefail
RUN=${1:-runs/tiny}
D=${2:-tiny_data/generated/tiny}
RW=.venv/bin/rwref
for f in table1_occupancy tables2_3_forecast_plan; do
  test -f "$RUN/tables/$f.json" || { echo "collect.sh: no $RUN/tables/$f.json (run the pipeline first)" >&2; exit 2; }
done
V="$RUN/val_tables"
mkdir -p "$V"
$RW eval occ --pred "$RUN/labels" --data "$D" --split val --method "RenderWorld (rwref, Img2Occ)" \
  --out-md "$V/table1_occupancy.md"
$RW eval vae --checkpoint "$RUN/vae/checkpoint.npz" --data "$D" --split val \
  --out "$V/vae_reconstruction.json"
$RW eval world --checkpoint "$RUN/world" --tokens "$RUN/tokens" --tokens-camera "$RUN/tokens_camera" \
  --data "$D" --split val --out-md "$V/tables2_3_forecast_plan.md" --no-progress
for f in table1_occupancy.json table1_occupancy.md tables2_3_forecast_plan.json \
         tables2_3_forecast_plan.md vae_reconstruction.json; do
  cp "$RUN/tables/$f" "docs/results/tiny_test/${f%.*}_test.${f##*.}"
  cp "$V/$f" "docs/results/tiny/$f"
done
cp "$RUN/pipeline_summary.json" docs/results/tiny/pipeline_summary.json
cp "$RUN/img2occ/calibration.json" docs/results/tiny/img2occ_calibration.json
cp "$RUN/img2occ/metrics.json" docs/results/tiny/img2occ_metrics.json
cp "$RUN/vae/metrics.json" docs/results/tiny/vae_metrics.json
cp "$RUN/world/metrics.json" docs/results/tiny/world_metrics.json
