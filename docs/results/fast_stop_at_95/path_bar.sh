#!/bin/bash
# Issue 18 item 1 measured as a whole process: `fast` stopped at 95 %, and the settings of
# `efficient-128-envs` (e128) and `efficient-128-envs-pd1` (pd1) stopped at 95 % *and* a
# median path <= 1.02 x IK (`stop_at_ratio`), each a cold then a warm compilation cache,
# for seed 0 / lesion seed 0 and seed 100 / lesion seed 1, evaluations every 200k (pd1:
# every 400k, which divides its 2.4M into whole vector steps of 128 envs)
# (docs/results/cheap_learning.md §18).  Run from the repository root with lapjax
# installed, alone on the machine; writes runs/pathbar/ and prints one CSV row per process
# (2026-12-24's rows: amd_epyc_2026-12-24.csv).  METHODS="pd1" runs one method.
set -euo pipefail
D=runs/pathbar; mkdir -p "$D"
E128="--preset efficient --set num_envs=128 --set updates_per_iter=1 --set total_steps=3200000
      --set warmup_steps=10000 --set buffer_size=400000 --set stop_at_ratio=1.02"
PD1="--preset efficient --set num_envs=128 --set updates_per_iter=1 --set total_steps=2400000
     --set warmup_steps=10000 --set buffer_size=400000 --set policy_delay=1
     --set stop_at_ratio=1.02"
FAST="--preset fast"
[ -n "${NOHEADER:-}" ] || echo "method,seed,lesion_seed,cache,process_s,env_steps,updates,success_rate,median_ratio_to_min,program_wall_s"
for m in ${METHODS:-fast e128 pd1}; do
  EV=200000
  case $m in fast) A=$FAST ;; e128) A=$E128 ;; pd1) A=$PD1; EV=400000 ;; esac
  for sl in "0 0" "100 1"; do
    set -- $sl; S=$1; L=$2
    C=$D/cache-$m-$S; rm -rf "$C"
    for k in cold warm; do
      O=$D/out-$m-$S-$k; rm -rf "$O"
      t0=$(date +%s.%N)
      # shellcheck disable=SC2086
      env LAPJAX_COMPILATION_CACHE="$C" lapjax train $A --set stop_at_success=0.95 \
        --set chunk_steps=$EV --set eval_every=$EV --set seed_offset="$S" \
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
