#!/bin/bash
# Table 4 with forecasting (issue 20 item 4) and more Table 6 seeds. Two of these run side by
# side, one thread each, popping jobs from runs/table4/jobs.txt under a lock:
#   t4 NAME DOWNSAMPLE CHANNELS K   an AM-VAE setting (400 steps, seed 0), its tokens, a world
#                                   model on them (400 steps, seed 0), both evaluated on val
#                                   and test. NAME=base reuses Table 6's AM-VAE seed 0.
#   t6 VARIANT ENCODER TRUNKS SEED  one more Table 6 tokenizer (evaluated afterwards).
set -uo pipefail
cd /work/main
R=runs/table4
R6=runs/table6
D=tiny_data/generated/tiny
RW=.venv/bin/rwref
WORLD_STEPS=400
W=$1
export OPENBLAS_NUM_THREADS=1 NUMBA_NUM_THREADS=1
log() { echo "[$(date +%H:%M:%S)] worker $W: $1" >> $R/times.log; }
run() {  # run NAME CMD...: time one step, log failure, return its status
  local what=$1; shift; local t0=$(date +%s)
  if "$@"; then log "done $what $(( $(date +%s) - t0 )) s"; else log "FAILED $what"; return 1; fi
}
while true; do
  job=$(flock $R/jobs.lock bash -c "head -1 $R/jobs.txt; sed -i 1d $R/jobs.txt")
  [ -z "$job" ] && break
  set -- $job
  if [ "$1" = t4 ]; then
    name=$2; V=$R/vae_$name; T=$R/tokens_$name; M=$R/world_$name
    if [ "$name" = base ]; then V=$R6/amvae_2d_shared_s0; fi
    log "start t4 $name"
    if [ ! -f $V/.done ]; then
      run "vae $name" $RW train vae --data $D --preset tiny --variant amvae --seed 0 --out $V \
          --downsample $3 --latent-channels $4 --codebook-size $5 --no-progress > $R/vae_$name.log 2>&1 \
        && touch $V/.done || continue
    fi
    for s in val test; do
      [ -f $R/vae_${name}_$s.json ] || run "vae eval $name $s" $RW eval vae --checkpoint $V/checkpoint.npz \
          --data $D --split $s --out $R/vae_${name}_$s.json >> $R/vae_$name.log 2>&1
    done
    [ -f $T/.done ] || { run "tokens $name" $RW tokens export --checkpoint $V/checkpoint.npz --data $D \
          --out $T --overwrite >> $R/vae_$name.log 2>&1 && touch $T/.done || continue; }
    [ -f $M/.done ] || { run "world $name" $RW train world --tokens $T --data $D --preset tiny --out $M \
          --steps $WORLD_STEPS --seed 0 --no-progress > $R/world_$name.log 2>&1 && touch $M/.done || continue; }
    for s in val test; do
      [ -f $R/eval_${name}_$s.json ] || run "world eval $name $s" $RW eval world --checkpoint $M --tokens $T \
          --data $D --split $s --out-md $R/eval_${name}_$s.md --no-progress >> $R/world_$name.log 2>&1
    done
  else
    var=$2; enc=$3; tr=$4; seed=$5
    name=${var}_${enc}_${tr}_s$seed; extra="--encoder $enc --trunks $tr"
    [ $var = vqvae ] && { name=vqvae_s$seed; extra=""; }
    V=$R6/$name
    [ -f $V/.done ] || run "t6 $name" $RW train vae --data $D --preset tiny --variant $var $extra --seed $seed \
        --out $V --no-progress > $V.log 2>&1 && touch $V/.done
  fi
done
log "no jobs left"
