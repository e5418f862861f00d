"""``lapjax bench learner``: env steps/s and gradient updates/s of one vmapped chunk.

For the paper network (900-900-60, BN, batch 16, 1 env per seed), the fast one (the
``fast`` preset's network, batch and env count) and the efficient one (128x128 LayerNorm
critics, hindsight replay, 3-step returns, the ``efficient`` preset's ``updates_per_iter``
updates per vector step), for several vmapped seed counts, in one run on one machine:
compile once per (network, seeds), run one warm-up chunk, then time ``--iters`` iterations
(every iteration: one env step of every env of every seed and ``updates_per_iter`` updates
per seed).  Also times the two replay buffers' insert under vmap (the measurement behind
the fast preset's ``replay = "ring"``).  Seed counts (``--seeds``): :func:`default_seeds`
(1, 8, 32 on a CPU; up to 1024 on an accelerator).  A case that runs out of device memory
is recorded with its error instead of ending the benchmark; ``--time-limit S`` skips (and
lists) the cases that would run past S seconds.  ``--small`` shrinks the networks and
buffers (32-32-8 / 32-32, buffer 4096; 20,000 for hindsight replay) for the tests.
"""

from __future__ import annotations

import argparse
import sys
import time

from lapjax import jsonout
from lapjax.errors import InputError

CPU_SEEDS = (1, 8, 32)
RUN_STEPS = 100_000  # the env steps of one run in runs_of_100k_per_hour
ACCELERATOR_SEEDS = (1, 8, 32, 128, 512, 1024)
NETWORKS = ("paper", "fast", "efficient")
SMALL = {"paper": {"hidden": (32, 32, 8), "buffer_size": 4096},
         "fast": {"hidden": (32, 32), "buffer_size": 4096, "task_pool": 16},
         # replay "her" keeps (2 * episode_length + 1) * num_envs = 19,216 rows at least
         "efficient": {"hidden": (32, 32), "buffer_size": 20_000, "task_pool": 16}}


def default_seeds(backend: str) -> tuple[int, ...]:
    """The vmapped seed counts measured by default on a backend ("cpu", "gpu", "tpu")."""
    return CPU_SEEDS if backend == "cpu" else ACCELERATOR_SEEDS


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seeds", default=None,
                   help="comma-separated vmapped seed counts (default 1,8,32 on a CPU, "
                        "1,8,32,128,512,1024 on an accelerator)")
    p.add_argument("--networks", default=",".join(NETWORKS),
                   help="paper,fast,efficient (default all three)")
    p.add_argument("--agents", default="ddpg",
                   help="comma-separated agents (lapjax.agents.registry: ddpg,td3,sac,crossq), "
                        "each at every network size (default ddpg: the sizes' own learner)")
    p.add_argument("--iters", type=int, default=20, help="timed iterations per case")
    p.add_argument("--time-limit", type=float, default=None, metavar="S",
                   help="skip the remaining cases once S seconds would be passed (a case is "
                        "predicted to take as long as the previous one); skipped cases are listed")
    p.add_argument("--small", action="store_true", help="tiny networks and buffers (tests)")
    p.add_argument("--json", action="store_true")


def _parse_list(text: str, flag: str, allowed=None) -> list:
    items = [x.strip() for x in text.split(",") if x.strip()]
    if allowed is not None:
        bad = [x for x in items if x not in allowed]
        if bad or not items:
            raise InputError(f"{flag}: got {text!r}, allowed a comma-separated subset of "
                             f"{','.join(allowed)}")
        return items
    try:
        vals = [int(x) for x in items]
    except ValueError:
        vals = []
    if not vals or any(v < 1 for v in vals):
        raise InputError(f"{flag}: got {text!r}, allowed comma-separated integers >= 1, e.g. 1,8,32")
    return vals


def _is_oom(e: Exception) -> bool:
    return "RESOURCE_EXHAUSTED" in str(e) or "out of memory" in str(e).lower()


def _case(name: str, settings: dict, seeds: int, iters: int, agent: str = "ddpg") -> dict:
    import jax
    import jax.numpy as jnp

    from lapjax.train import presets, program

    over = {"seeds": seeds, "warmup_steps": 0, "chunk_steps": iters * settings["num_envs"]}
    if agent != "ddpg":
        over["agent"] = agent
    s = presets.apply_overrides(settings, over)
    env, cfg, prog = program.program_for(s)
    runs = program.run_table(s, [{}])
    hp = program.build_hparams(s, env, runs)
    row = {"network": name, "agent": agent, "hidden": list(cfg.network.hidden), "batch": cfg.batch_size,
           "num_envs": cfg.num_envs, "buffer_size": cfg.buffer_size, "seeds": seeds}
    try:
        t0 = time.time()
        st = prog.init(program.run_keys(runs), hp)
        st, out = prog.chunk(st, hp, jnp.int32(0))
        jax.block_until_ready(out)
        compile_s = time.time() - t0
        t0 = time.time()
        st, out = prog.chunk(st, hp, jnp.int32(cfg.chunk_iters))
        jax.block_until_ready(out)
        dt = time.time() - t0
    except Exception as e:  # noqa: BLE001 - only device-memory exhaustion is recorded
        if not _is_oom(e):
            raise
        return {**row, "error": "out of device memory: " + str(e).splitlines()[0][:200]}
    steps = cfg.chunk_iters * cfg.num_envs * seeds
    updates = cfg.chunk_iters * cfg.updates_per_iter * seeds
    return {**row, "env_steps_per_s": steps / dt, "updates_per_s": updates / dt,
            # the throughput as whole runs: how many seeds x 100k env steps an hour trains
            # at this rate (the preset's own update ratio; compile and evaluation apart)
            "runs_of_100k_per_hour": steps / dt * 3600 / RUN_STEPS,
            "first_chunk_s": compile_s, "timed_s": dt}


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


def format_row(r: dict) -> str:
    head = (f"{r['network']:>9} {r.get('agent', 'ddpg'):>6} {str(tuple(r['hidden'])):>16} batch {r['batch']:>4} "
            f"envs {r['num_envs']:>3} seeds {r['seeds']:>5}: ")
    if "error" in r:
        return head + r["error"]
    return head + (f"{r['env_steps_per_s']:>10.0f} env steps/s {r['updates_per_s']:>9.0f} "
                   f"updates/s {r['runs_of_100k_per_hour']:>8.1f} runs of 100k steps/h  "
                   f"(first chunk incl. compile {r['first_chunk_s']:.1f} s)")


def run(args) -> int:
    import jax

    from lapjax.train import presets
    from lapjax.runs.devices import device_label, device_record

    backend = jax.default_backend()
    seed_list = (_parse_list(args.seeds, "--seeds") if args.seeds is not None
                 else list(default_seeds(backend)))
    networks = _parse_list(args.networks, "--networks", NETWORKS)
    from lapjax.agents import registry

    agents = _parse_list(args.agents, "--agents", registry.names())
    if args.iters < 1:
        raise InputError(f"--iters: got {args.iters}, allowed >= 1")
    if args.time_limit is not None and args.time_limit <= 0:  # before anything is printed
        raise InputError(f"--time-limit: got {args.time_limit}, allowed > 0")
    dev = device_record()
    if not args.json:
        print(f"learner benchmark on {device_label(dev)}", flush=True)
    rows, skipped = [], []
    t_start, last = time.time(), 0.0
    for name in networks:
        base = presets.preset(name)
        if args.small:
            base = presets.apply_overrides(base, SMALL[name])
        for agent, seeds in ((a, n) for a in agents for n in seed_list):
            if args.time_limit is not None and time.time() - t_start + last > args.time_limit:
                skipped.append({"network": name, "agent": agent, "seeds": seeds})
                continue
            t0 = time.time()
            rows.append(_case(name, base, seeds, args.iters, agent))
            last = time.time() - t0
            print(format_row(rows[-1]), file=sys.stderr if args.json else sys.stdout, flush=True)
    cap = 4096 if args.small else 200_000
    replay = [_replay_case(k, s, size=cap) for k in ("brax", "ring") for s in (1, 8)]
    res = {"benchmark": "learner", "device": dev, "small": bool(args.small),
           "iters": args.iters, "cases": rows, "replay_insert": replay,
           "skipped_for_time": skipped}
    if args.json:
        print(jsonout.dumps(res, indent=1))
    else:
        if skipped:
            print(f"skipped for --time-limit {args.time_limit:g} s: "
                  + ", ".join(f"{c['network']} {c['agent']} x{c['seeds']}" for c in skipped))
        for r in replay:
            print(f"replay {r['replay']:>4} x{r['seeds']} seeds, capacity {r['capacity']}: "
                  f"insert of 16 rows {r['insert_ms']:.2f} ms")
    return 0
