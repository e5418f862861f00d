"""Python-side trace + lower time of a preset's init, chunk and evaluation programs.

What a run pays before XLA compiles anything (and all it pays besides reading the
executables back when JAX's persistent compilation cache is warm):

    python benchmarks/trace_time.py --preset fast
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp

from lapjax.train import presets
from lapjax.train.evaluation import eval_keys
from lapjax.train.program import (build_hparams, chunk_program, policy_params, program_for,
                                  run_keys)


def main(argv=None) -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--preset", default="fast")
    p.add_argument("--chunk-iters", type=int, default=1000)
    a = p.parse_args(argv)
    s = presets.preset(a.preset)
    s["seeds"] = 1
    t0 = time.perf_counter()
    env, _, prog = program_for(s)
    runs = [{"seed": 0, "run": 0}]
    hp = build_hparams(s, env, runs)
    prog.init.lower(run_keys(runs), hp)
    t1 = time.perf_counter()
    state = jax.eval_shape(prog.init, run_keys(runs), hp)
    chunk_program(s, a.chunk_iters).lower(state, hp, jnp.int32(0))
    t2 = time.perf_counter()
    prog.evaluate.lower(policy_params(state, s), hp, eval_keys(0, s["eval_n"]),
                        int(s["episode_length"]))
    t3 = time.perf_counter()
    print(f"{a.preset}: trace + lower  init {t1 - t0:.2f} s  chunk {t2 - t1:.2f} s  "
          f"evaluation {t3 - t2:.2f} s  total {t3 - t0:.2f} s")


if __name__ == "__main__":
    main()
