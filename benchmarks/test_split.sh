#!/usr/bin/env bash
# The sealed test split, once per method's tuned winner (docs/results/tuning/README.md):
# training seeds 1000-1009, evaluation lesion seed 2, off-policy 30k env steps evaluated
# every 5k, PPO 1M every 50k. Every method it runs appends a line to
# docs/results/test_ledger.csv (commit that file with the results). Needs the winners in
# lapjax/bench/tuned.json (python benchmarks/tune.py score --write) and the peers extra.
# SB3 trains on one CPU thread, so two of its seeds run at a time (--sb3-workers 2). A
# method finished earlier into OUT is reused; a peer interrupted between seeds goes on.
#
#   bash benchmarks/test_split.sh [OUT]        (default docs/results/test, committed)
#   python benchmarks/heldout_table.py docs/results/test --png docs/img/test_methods.png
set -euo pipefail
OUT=${1:-docs/results/test}
exec lapjax bench sample-efficiency --split test \
    --methods td3-tuned,sac-tuned,crossq-tuned,brax-sac-tuned,brax-ppo-tuned,sb3-td3-her-tuned \
    --sb3-workers 2 --no-plot --out "$OUT"
