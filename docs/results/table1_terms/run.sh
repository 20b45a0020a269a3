#!/usr/bin/env bash
# Table 1, one extra term at a time (issue 19 item 5, docs/results.md): the tiny preset's
# 300-step Img2Occ run with the paper's objective (Eq. 7 alone, --paper-loss) and with each
# of rwref's extras added back alone, scored on val with the label rule
# (`rwref eval learning-curve` with one point: train, calibrate, write labels, score).
# Run from the repository root, alone (2 threads):
#   bash docs/results/table1_terms/run.sh NAME SEED [DATA] [WORK]
# NAME: paper | class_weights | depth_net | termination | sem2d | warmup | default | helpful |
#       no_term | no_term_mf1 | no_term_mf2 | no_term_mf2_md | no_term_mf2_md_all
set -euo pipefail
NAME=${1:?usage: run.sh NAME SEED [DATA] [WORK]}
SEED=${2:?usage: run.sh NAME SEED [DATA] [WORK]}
DATA=${3:-tiny_data/generated/tiny}
WORK=${4:-/tmp/table1_terms}
HERE=docs/results/table1_terms
case "$NAME" in
  # every row names its multi-frame K and its L_term and L_md weights, so that it means the
  # same whatever the library's defaults are (K = 0 here is the current frame alone, as every
  # row before the multi-frame ones was run; --paper-loss sets every extra to 0)
  paper)         FLAGS=(--paper-loss --multi-frame 0) ;;
  class_weights) FLAGS=(--paper-loss --multi-frame 0 --class-weights inv_sqrt) ;;
  depth_net)     FLAGS=(--paper-loss --multi-frame 0 --depth-net-weight 1) ;;
  termination)   FLAGS=(--paper-loss --multi-frame 0 --termination-weight 3) ;;
  sem2d)         FLAGS=(--paper-loss --multi-frame 0 --sem2d-weight 1) ;;
  warmup)        FLAGS=(--paper-loss --multi-frame 0 --encoder-steps 1200) ;;
  # all the extras: the default objective before L_term was turned off
  default)       FLAGS=(--multi-frame 0 --termination-weight 3 --metric-depth-weight 0) ;;
  # the extras that helped one at a time, together: a candidate default
  helpful)       FLAGS=(--paper-loss --multi-frame 0 --class-weights inv_sqrt --sem2d-weight 1 --encoder-steps 1200) ;;
  # the default without the one extra that hurt on every seed (L_term), and that objective
  # on the cameras of the keyframes t-K..t+K too (multi-frame 2D labels, issue 19 item 2)
  no_term)       FLAGS=(--termination-weight 0 --multi-frame 0 --metric-depth-weight 0) ;;
  no_term_mf1)   FLAGS=(--termination-weight 0 --multi-frame 1 --metric-depth-weight 0) ;;
  no_term_mf2)   FLAGS=(--termination-weight 0 --multi-frame 2 --metric-depth-weight 0) ;;
  # today's default plus the scale-aware depth term L_md (weight 1): Eq. 6 is a Pearson
  # term, blind to the depth's scale, and the default's rendered depth is 20-24 % off
  no_term_mf2_md) FLAGS=(--termination-weight 0 --multi-frame 2 --metric-depth-weight 1) ;;
  # ... and L_md on the neighbours' cameras too (inside L_nb)
  no_term_mf2_md_all) FLAGS=(--termination-weight 0 --multi-frame 2 --metric-depth-weight 1
                             --neighbour-metric-depth-weight 1) ;;
  *) echo "run.sh: unknown NAME $NAME" >&2; exit 2 ;;
esac
start=$(date +%s)
.venv/bin/rwref eval learning-curve --data "$DATA" --preset tiny --out "$WORK/${NAME}_seed$SEED" \
  --points 300 --steps 300 --seed "$SEED" --val-every 300 --val-samples 8 --no-progress \
  "${FLAGS[@]}"
cp "$WORK/${NAME}_seed$SEED/curve.json" "$HERE/${NAME}_seed$SEED.json"
echo "$NAME seed $SEED: $(( $(date +%s) - start )) s on $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ *//')" \
  >> "$HERE/times.log"
