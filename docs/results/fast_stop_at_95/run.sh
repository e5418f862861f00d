#!/bin/bash
# `lapjax train --preset fast` stopped at 95 %, whole process, a cold then a warm
# compilation cache, for seed 0 / lesion seed 0 and seed 100 / lesion seed 1
# (docs/results/cheap_learning.md §9). Run from the repository root with lapjax installed;
# writes runs/stoptime/.
set -euo pipefail
mkdir -p runs/stoptime
for sl in "0 0" "100 1"; do
  set -- $sl; S=$1; L=$2
  C=runs/stoptime/cache-$S; rm -rf "$C"
  for k in cold warm; do
    O=runs/stoptime/out-$S-$k; rm -rf "$O"
    /usr/bin/time -f "seed $S $k wall %e s" env LAPJAX_COMPILATION_CACHE="$C" lapjax train --preset fast \
      --set stop_at_success=0.95 --set chunk_steps=200000 --set eval_every=200000 \
      --set seed_offset="$S" --set lesion_seed="$L" --no-progress --out "$O" > "runs/stoptime/$S-$k.log" 2>&1
    tail -1 "runs/stoptime/$S-$k.log"
  done
done
