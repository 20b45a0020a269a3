#!/bin/bash
# Table 6 (issue 20): two of these run side by side, one thread each (the better throughput on
# 2 cores), popping runs from jobs.txt under a lock. vqvae_s0 ran alone with two threads.
# Usage: bash docs/results/table6/worker.sh NAME   (jobs.txt lines: VARIANT ENCODER TRUNKS SEED)
set -uo pipefail
cd /work/main
R=runs/table6
D=tiny_data/generated/tiny
RW=.venv/bin/rwref
W=${1:?usage: worker.sh NAME}
export OPENBLAS_NUM_THREADS=1 NUMBA_NUM_THREADS=1
log() { echo "[$(date +%H:%M:%S)] worker $1: $2" >> $R/times.log; }
while true; do
  job=$(flock $R/jobs.lock bash -c "head -1 $R/jobs.txt; sed -i 1d $R/jobs.txt")
  [ -z "$job" ] && break
  set -- $job; var=$1; enc=$2; tr=$3; seed=$4
  name=${var}_${enc}_${tr}_s$seed; extra="--encoder $enc --trunks $tr"
  [ $var = vqvae ] && { name=vqvae_s$seed; extra=""; }
  V=$R/$name; t0=$(date +%s); log $W "start $name"
  if $RW train vae --data $D --preset tiny --variant $var $extra --seed $seed --out $V --no-progress > $V.log 2>&1; then
    touch $V/.done; log $W "done $name $(( $(date +%s) - t0 )) s"
  else
    log $W "FAILED $name (see $V.log)"
  fi
done
log $W "no jobs left"
