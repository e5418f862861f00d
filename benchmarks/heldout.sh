#!/usr/bin/env bash
# The validation table (docs/benchmarks.md): every method in one
# `lapjax bench sample-efficiency` invocation, trained on the validation seeds (100 ...)
# and scored on lesion seed 1.  These seeds helped choose the efficient preset, so they
# are a validation split, not a test. Each method has its own seed count, evaluation
# interval and budget; the brax SAC and SB3 peers run 5 seeds where their CPU cost forces
# it. A method whose result file in OUT records its current settings and this protocol
# is reused, so an interrupted run loses at most the method it was running.
#
#   bash benchmarks/heldout.sh [OUT]        (default runs/heldout; the sb3 methods need
#                                            pip install -e '.[peers]')
#   python benchmarks/heldout_table.py OUT --png docs/img/heldout_methods.png
set -euo pipefail
OUT=${1:-runs/heldout}
exec lapjax bench sample-efficiency \
    --methods efficient,efficient-utd-2,efficient-utd-4,efficient-gamma-0.95,efficient-gamma-0.98,efficient-128-envs,efficient-128-envs-pd1,fast,sac-utd-1,sac-utd-2,sac-utd-4,sac-utd-1-paper,sb3-td3-her,sb3-td3-her-paper,ppo-256,ppo-256-paper,ppo-1024 \
    --seeds 10 --seed-offset 100 --lesion-seed 1 --eval-every 10000 \
    --eval-every-of efficient=5000 --eval-every-of efficient-utd-2=5000 \
    --eval-every-of efficient-utd-4=5000 \
    --budget-of efficient-gamma-0.95=50000 \
    --budget-of efficient-gamma-0.98=100000 \
    --eval-every-of efficient-128-envs=200000 \
    --eval-every-of efficient-128-envs-pd1=200000 \
    --eval-every-of fast=200000 \
    --seeds-of sac-utd-1=5 --budget-of sac-utd-1=50000 \
    --seeds-of sac-utd-2=5 --budget-of sac-utd-2=50000 \
    --seeds-of sac-utd-4=5 --budget-of sac-utd-4=30000 \
    --seeds-of sac-utd-1-paper=5 --budget-of sac-utd-1-paper=50000 \
    --seeds-of sb3-td3-her=5 --budget-of sb3-td3-her=30000 \
    --seeds-of sb3-td3-her-paper=5 --budget-of sb3-td3-her-paper=30000 \
    --budget-of ppo-256=1000000 --eval-every-of ppo-256=100000 \
    --budget-of ppo-256-paper=1000000 --eval-every-of ppo-256-paper=100000 \
    --budget-of ppo-1024=1000000 --eval-every-of ppo-1024=100000 \
    --no-plot --out "$OUT"
