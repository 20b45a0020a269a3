#!/usr/bin/env bash
# The picture of docs/results.md (Table 1, "Looking at it") and notebook 03: one tiny val
# sample's ground truth beside the 300-step labels of Eq. 7 alone, of the old default
# objective (all extras, the current frame alone), of multi-frame labels K = 2 without L_term,
# and of today's default (that + L_md on frame t): the runs of docs/results/table1_terms/run.sh,
# seed 0; a bird's-eye row and a side view through the ten rows around the ego, inside
# mask_camera.
#   bash docs/results/img2occ_views/run.sh [DATA] [TERMS_WORK]
set -euo pipefail
DATA=${1:-tiny_data/generated/tiny}
TERMS=${2:-/tmp/table1_terms}
HERE=docs/results/img2occ_views
SCENE=scene-0009
TOKEN=$(ls "$DATA/gts/$SCENE" | sort | sed -n 20p)      # the 20th keyframe of the scene
REL="$SCENE/$TOKEN/labels.npz"
.venv/bin/rwref view panels "$DATA/gts/$REL" --y-band 95:105 --scale 2 \
  --pred "Eq. 7 alone (--paper-loss), 300 steps=$TERMS/paper_seed0/labels_00300/gts/$REL" \
  --pred "old default (frame t only), 300 steps=$TERMS/default_seed0/labels_00300/gts/$REL" \
  --pred "frames t-2..t+2, no L_term, 300 steps=$TERMS/no_term_mf2_seed0/labels_00300/gts/$REL" \
  --pred "default (t-2..t+2, + L_md), 300 steps=$TERMS/no_term_mf2_md_seed0/labels_00300/gts/$REL" \
  --out "$HERE/val_$SCENE.png" --json "$HERE/val_$SCENE.json"
