#!/bin/bash
# Issue 18 item 1 measured as a whole process: `fast` stopped at 95 %, and the
# `efficient-128-envs` settings stopped at 95 % *and* a median path <= 1.02 x IK
# (`stop_at_ratio`), each a cold then a warm compilation cache, for seed 0 / lesion seed 0
# and seed 100 / lesion seed 1 (docs/results/cheap_learning.md §18).  Run from the
# repository root with lapjax installed, alone on the machine; writes runs/pathbar/ and
# prints one CSV row per process (2026-12-24's rows: amd_epyc_2026-12-24.csv).
set -euo pipefail
D=runs/pathbar; mkdir -p "$D"
E128="--preset efficient --set num_envs=128 --set updates_per_iter=1 --set total_steps=3200000
      --set warmup_steps=10000 --set buffer_size=400000 --set stop_at_ratio=1.02"
FAST="--preset fast"
echo "method,seed,lesion_seed,cache,process_s,env_steps,updates,success_rate,median_ratio_to_min,program_wall_s"
for m in fast e128; do
  if [ $m = fast ]; then A=$FAST; else A=$E128; fi
  for sl in "0 0" "100 1"; do
    set -- $sl; S=$1; L=$2
    C=$D/cache-$m-$S; rm -rf "$C"
    for k in cold warm; do
      O=$D/out-$m-$S-$k; rm -rf "$O"
      t0=$(date +%s.%N)
      # shellcheck disable=SC2086
      env LAPJAX_COMPILATION_CACHE="$C" lapjax train $A --set stop_at_success=0.95 \
        --set chunk_steps=200000 --set eval_every=200000 --set seed_offset="$S" \
        --set lesion_seed="$L" --no-progress --out "$O" > "$D/$m-$S-$k.log" 2>&1
      t1=$(date +%s.%N)
      python - "$m" "$S" "$L" "$k" "$(echo "$t1 - $t0" | bc)" "$O/summary.json" <<'PY'
import json, sys
m, s, l, k, t, path = sys.argv[1:]
r = json.load(open(path))["runs"][0]
print(f"{m},{s},{l},{k},{float(t):.1f},{r['env_steps']},{r['updates']},{r['success_rate']},"
      f"{r['median_ratio_to_min']:.3f},{r['wall_s']:.1f}")
PY
    done
  done
done
