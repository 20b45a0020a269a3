#!/bin/bash
# The world model on VQ-VAE tokens and on AM-VAE tokens (issue 20 item 4): same world-model
# settings (the tiny preset), seeds 0 and 1, evaluated on the val split.
set -euo pipefail
cd /work/main
R=runs/tokenizer_study
D=tiny_data/generated/tiny
RW=.venv/bin/rwref
log() { echo "[$(date +%H:%M:%S)] $*" | tee -a $R/times.log; }
if [ ! -f $R/vqvae/checkpoint.npz ] || [ ! -f $R/vqvae/.done ]; then
  log "train vae vqvae"; $RW train vae --data $D --preset tiny --variant vqvae --out $R/vqvae --seed 0 --no-progress > $R/vqvae.log 2>&1; touch $R/vqvae/.done
fi
[ -d $R/tokens_vqvae ] || { log "tokens vqvae"; $RW tokens export --checkpoint $R/vqvae/checkpoint.npz --data $D --out $R/tokens_vqvae --overwrite >> $R/vqvae.log 2>&1; }
for seed in 0 1; do
  for tok in amvae vqvae; do
    T=$R/tokens_$tok; [ $tok = amvae ] && T=runs/tiny/tokens
    W=$R/world_${tok}_s$seed
    if [ ! -f $W/.done ]; then
      log "train world $tok seed $seed"; $RW train world --tokens $T --data $D --preset tiny --out $W --seed $seed --no-progress > $W.log 2>&1; touch $W/.done
    fi
    if [ ! -f $R/eval_${tok}_s$seed.json ]; then
      log "eval world $tok seed $seed"; $RW eval world --checkpoint $W --tokens $T --data $D --split val --out-md $R/eval_${tok}_s$seed.md --no-progress >> $W.log 2>&1
    fi
  done
done
log "all done"
