#!/bin/bash
# Evaluate every finished Table 6 run not yet in table6_{test,val}.json and append it there.
set -euo pipefail
cd /work/main
R=runs/table6
D=tiny_data/generated/tiny
OUT=docs/results/table6
for ck in $R/*/checkpoint.npz; do
  run=$(dirname $ck); [ -f $run/.done ] || continue
  for split in test val; do
    if ! grep -q "\"$PWD/$ck\"" $OUT/table6_$split.json; then
      tmp=$(mktemp --suffix=.json)
      OPENBLAS_NUM_THREADS=1 .venv/bin/rwref eval vae --checkpoint $ck --data $D --split $split --out $tmp > /dev/null
      .venv/bin/python - "$OUT/table6_$split.json" "$tmp" <<'PY'
import json, os, sys
table, new = sys.argv[1], sys.argv[2]
rows = json.load(open(table)) + json.load(open(new))
with open(table + ".tmp", "w") as f:
    json.dump(rows, f, indent=1)
os.replace(table + ".tmp", table)
os.unlink(new)
PY
      echo "added $(basename $run) $split"
    fi
  done
done
