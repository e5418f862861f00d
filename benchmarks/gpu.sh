#!/usr/bin/env bash
# The prepared GPU benchmark: <= 10 minutes on one H100-class GPU, one JSON, one table.
#
#   benchmarks/gpu.sh [--out DIR]      # on a GPU machine (pip install -e '.[cuda12]')
#   benchmarks/gpu.sh --small          # every step on the CPU at tiny sizes (the test suite)
#
# Steps (each a `lapjax` command in its own process, with its own time slice; the slices
# sum to 9.5 minutes): lapjax info; bench env (1 .. 1M envs); bench learner at the paper,
# fast and efficient sizes (1 .. 1024 vmapped seeds, also as runs of 100k env steps per hour); the paper protocol (10 seeds, up to the full
# 1.2M env steps per seed: as many as fit its slice at the measured rate); the fast
# preset's wall time to 95 % success; bench sweep.  Writes DIR/gpu.json and DIR/table.md
# (default DIR: runs/gpu-bench) and prints the table.  Details: benchmarks/gpu.py.
# Python: $PYTHON, else the repository's .venv, else python3.  Matmul precision: set
# JAX_DEFAULT_MATMUL_PRECISION=highest for full float32 (GPUs default to TF32).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
py="${PYTHON:-}"
if [[ -z "$py" ]]; then
  if [[ -x "$here/../.venv/bin/python" ]]; then py="$here/../.venv/bin/python"; else py=python3; fi
fi
exec "$py" "$here/gpu.py" "$@"
