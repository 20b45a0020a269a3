#!/bin/bash
# Issue 20 item 5: the landed tiny runs evaluated on the held-out test split (scenes 11-12).
# Tokens and Img2Occ labels are re-exported on the 12-scene set (the same checkpoints; the
# train and val scenes are unchanged), then Table 1, the reconstruction and Tables 2-3.
set -euo pipefail
cd /work/main
D=tiny_data/generated/tiny
R=runs/test_split
RW=.venv/bin/rwref
log() { echo "[$(date +%H:%M:%S)] $*" | tee -a $R/times.log; }
step() { local name=$1; shift; if [ ! -f $R/$name.done ]; then log "start $name"; "$@" >> $R/$name.log 2>&1; touch $R/$name.done; log "done $name"; fi; }
step tokens_amvae $RW tokens export --checkpoint runs/tiny/vae/checkpoint.npz --data $D --out runs/tiny/tokens --overwrite
step tokens_vqvae $RW tokens export --checkpoint runs/tokenizer_study/vqvae/checkpoint.npz --data $D --out runs/tokenizer_study/tokens_vqvae --overwrite
step labels $RW labels generate --checkpoint runs/tiny/img2occ/checkpoint.npz --data $D --out runs/tiny/labels --no-progress
for sp in test val; do
  step occ_$sp $RW eval occ --pred runs/tiny/labels --data $D --split $sp --method "RenderWorld (rwref, Img2Occ)" --out-md $R/table1_occupancy_$sp.md
  step vae_$sp $RW eval vae --checkpoint runs/tiny/vae/checkpoint.npz --data $D --split $sp --out $R/vae_reconstruction_$sp.json
done
step camera_view .venv/bin/python -c "from pathlib import Path; from rwref.pipeline.cli import camera_view; camera_view(Path('$D'), Path('runs/tiny/labels'), Path('runs/tiny/camera_data'))"
step camtok $RW tokens export --checkpoint runs/tiny/vae/checkpoint.npz --data runs/tiny/camera_data --out runs/tiny/tokens_camera --overwrite
step tables_test $RW eval world --checkpoint runs/tiny/world --tokens runs/tiny/tokens --tokens-camera runs/tiny/tokens_camera --data $D --split test --out-md $R/tables2_3_forecast_plan_test.md --no-progress
for seed in 0 1; do
  for tok in amvae vqvae; do
    T=runs/tokenizer_study/tokens_$tok; [ $tok = amvae ] && T=runs/tiny/tokens
    step world_${tok}_s$seed $RW eval world --checkpoint runs/tokenizer_study/world_${tok}_s$seed --tokens $T --data $D --split test --out-md $R/eval_${tok}_s${seed}_test.md --no-progress
  done
done
log "eval.sh done"
