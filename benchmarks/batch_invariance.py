"""Seed 0's (and seed 1's) actor after one chunk, hashed, in several layouts of one process.

    JAX_NUM_CPU_DEVICES=4 python benchmarks/batch_invariance.py fast 1:0 2:0 1:1 8:4 2:2

Each ``RUNS:DEVICES`` argument trains ``RUNS`` seeds for one 2,048-step chunk of the preset
(warm-up 1,024): ``DEVICES`` 0 is the plain jitted program of one device, otherwise
:func:`lapjax.runs.devices.sharded_program` over that many devices.  Equal hashes = the same
bits (docs/results/batch_invariance.md).  Add ``--set run_block=N`` style overrides as a
JSON object in ``LAPJAX_OVERRIDES`` (e.g. ``'{"run_block": 4}'``).
"""

import hashlib
import json
import os
import sys
import time

import jax
import numpy as np

from lapjax.runs import devices
from lapjax.train import presets, program


def main(preset: str, layouts: list[tuple[int, int]]) -> None:
    over = {"seeds": 8, "total_steps": 2048, "chunk_steps": 2048, "warmup_steps": 1024,
            **json.loads(os.environ.get("LAPJAX_OVERRIDES", "{}"))}
    s = presets.apply_overrides(presets.preset(preset), over)
    env, cfg, prog = program.program_for(s)

    def digest(state, r):
        leaves = jax.tree.leaves(state.agent.actor)
        return hashlib.sha1(b"".join(np.asarray(x)[r].tobytes() for x in leaves)).hexdigest()[:10]

    for n, ndev in layouts:
        t = time.time()
        runs = program.run_table({**s, "seeds": n}, [{}])
        hp = program.build_hparams(s, env, runs)
        keys = program.run_keys(runs)
        if ndev == 0:
            st = prog.init(keys, hp)
            st, _ = prog.chunk(st, hp, np.int32(0))
        else:
            mesh = devices.run_mesh(jax.devices()[:ndev])
            where = devices.Placement(mesh, n, devices.padded_count(n, mesh), True)
            sp = devices.sharded_program(prog.trainer, mesh)
            hpp = where.place(jax.device_get(hp))
            st = sp.init(where.place(np.asarray(keys)), hpp)
            st, _ = sp.chunk(st, hpp, where.whole(np.int32(0)))
        st = jax.device_get(st)
        hashes = " ".join(digest(st, r) for r in range(min(n, 2)))
        print(f"runs {n} devices {ndev or 'plain'} (run_block {cfg.run_block}): {hashes}  "
              f"({time.time() - t:.0f} s)", flush=True)


if __name__ == "__main__":
    main(sys.argv[1], [tuple(map(int, a.split(":"))) for a in sys.argv[2:]])
