"""``lapjax bench learner``: env steps/s and gradient updates/s of one vmapped chunk.

For the paper network (900-900-60, BN, batch 16, 1 env per seed) and the fast one
(the ``fast`` preset's network, batch and env count) at 1, 8 and 32 vmapped seeds, in
one run on one machine: compile once per (size, seeds), run one warm-up chunk, then
time ``--iters`` iterations (every iteration: one env step of every env of every seed
and ``updates_per_iter`` updates per seed).  Also times the two replay buffers' insert
under vmap (the measurement behind the fast preset's ``replay = "ring"``).
"""

from __future__ import annotations

import argparse
import json
import time


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seeds", default="1,8,32", help="comma-separated vmapped seed counts")
    p.add_argument("--iters", type=int, default=20, help="timed iterations per case")
    p.add_argument("--json", action="store_true")


def _case(name: str, settings: dict, seeds: int, iters: int) -> dict:
    import jax
    import jax.numpy as jnp

    from lapjax import presets, training

    s = presets.apply_overrides(settings, {"seeds": seeds, "warmup_steps": 0,
                                           "chunk_steps": iters * settings["num_envs"]})
    env, cfg, prog = training.program_for(s)
    runs = training.run_table(s, [{}])
    hp = training.build_hparams(s, env, runs)
    t0 = time.time()
    st = prog.init(training._run_keys(runs), hp)
    st, out = prog.chunk(st, hp, jnp.int32(0))
    jax.block_until_ready(out)
    compile_s = time.time() - t0
    t0 = time.time()
    st, out = prog.chunk(st, hp, jnp.int32(cfg.chunk_iters))
    jax.block_until_ready(out)
    dt = time.time() - t0
    steps = cfg.chunk_iters * cfg.num_envs * seeds
    updates = cfg.chunk_iters * cfg.updates_per_iter * seeds
    return {"network": name, "hidden": list(cfg.network.hidden), "batch": cfg.batch_size,
            "num_envs": cfg.num_envs, "seeds": seeds, "env_steps_per_s": steps / dt,
            "updates_per_s": updates / dt, "first_chunk_s": compile_s, "timed_s": dt}


def _replay_case(kind: str, seeds: int, size: int = 200_000, n: int = 16) -> dict:
    import jax
    import jax.numpy as jnp

    from lapjax.agents.ddpg import Transition
    from lapjax.agents.replay import make_buffer

    dummy = Transition(jnp.zeros(20), jnp.zeros(3), jnp.zeros(()), jnp.zeros(20), jnp.zeros(()))
    buf = make_buffer(kind, size, dummy, 256)
    rows = jax.tree.map(lambda x: jnp.zeros((seeds, n) + x.shape), dummy)
    ins = jax.jit(jax.vmap(buf.insert_internal), donate_argnums=0)
    st = jax.vmap(buf.init)(jax.random.split(jax.random.PRNGKey(0), seeds))
    st = ins(st, rows)
    jax.block_until_ready(st)
    t0 = time.time()
    for _ in range(50):
        st = ins(st, rows)
    jax.block_until_ready(st)
    return {"replay": kind, "seeds": seeds, "capacity": size, "insert_ms": (time.time() - t0) / 50 * 1e3}


def run(args) -> int:
    import jax

    from lapjax import presets
    from lapjax.errors import InputError

    try:
        seed_list = [int(x) for x in args.seeds.split(",")]
    except ValueError:
        raise InputError(f"--seeds: got {args.seeds!r}, allowed e.g. 1,8,32") from None
    if any(s < 1 for s in seed_list) or args.iters < 1:
        raise InputError("--seeds and --iters must be >= 1")
    rows = []
    for name, base in (("paper", presets.preset("paper")), ("fast", presets.preset("fast"))):
        for seeds in seed_list:
            rows.append(_case(name, base, seeds, args.iters))
            if not args.json:
                r = rows[-1]
                print(f"{r['network']:>6} {str(tuple(r['hidden'])):>16} batch {r['batch']:>4} "
                      f"envs {r['num_envs']:>3} seeds {r['seeds']:>3}: "
                      f"{r['env_steps_per_s']:>10.0f} env steps/s {r['updates_per_s']:>9.0f} "
                      f"updates/s  (first chunk incl. compile {r['first_chunk_s']:.1f} s)", flush=True)
    replay = [_replay_case(k, s) for k in ("brax", "ring") for s in (1, 8)]
    res = {"device": str(jax.devices()[0]), "cases": rows, "replay_insert": replay}
    if args.json:
        print(json.dumps(res, indent=1))
    else:
        for r in replay:
            print(f"replay {r['replay']:>4} x{r['seeds']} seeds, capacity {r['capacity']}: "
                  f"insert of 16 rows {r['insert_ms']:.2f} ms")
    return 0
