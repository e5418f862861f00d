"""``lapjax bench sweep``: total env steps/s and updates/s of a sweep's runs axis.

One setting (``--preset``, default ``fast``), its runs (seeds) vmapped in one program,
for ``--runs`` (default 1, 8, 32, 128) runs, each laid over the first ``k`` devices
for every ``k`` in ``--devices`` (default 1, 2, 4) that the machine has, exactly as
``lapjax sweep`` lays them (:mod:`lapjax.runs.devices`); a run count that the device count
does not divide is padded with extra runs, computed but not counted.  Per case: the
ahead-of-time ``compile_s``, then one warm-up chunk and ``--repeats`` timed chunks of
``--iters`` iterations, best kept.  On a CPU with fewer than ``--cpu-devices`` devices it
reruns itself with ``JAX_NUM_CPU_DEVICES`` set (those devices share the machine's cores,
so they measure the partitioning's overhead).  ``--small`` is a tiny case for the tests;
``--time-limit S`` skips (and lists) the cases that would run past S seconds.  What each
number counts: docs/CONTRACTS.md, "Benchmarks".
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

from lapjax import jsonout
from lapjax.errors import InputError

RUNS = (1, 8, 32, 128)
DEVICES = (1, 2, 4)
SMALL_RUNS = (3,)
SMALL_DEVICES = (1, 2)
# a tiny static setting for --small (the test suite's size)
SMALL = {"hidden": (16, 16), "num_envs": 4, "batch_size": 16, "buffer_size": 2048,
         "task_pool": 8, "episode_length": 60}
_FORCED_ENV = "LAPJAX_BENCH_SWEEP_FORCED"  # set in the child so it does not spawn again


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", default="fast", help="the setting timed (default fast)")
    p.add_argument("--runs", default=None, help="comma-separated run counts (default 1,8,32,128)")
    p.add_argument("--devices", default=None,
                   help="comma-separated device counts (default 1,2,4; those not present are skipped)")
    p.add_argument("--iters", type=int, default=None,
                   help="iterations per timed chunk (default 200 on an accelerator, 20 on a CPU, "
                        "--small 4)")
    p.add_argument("--repeats", type=int, default=2, help="timed chunks per case, best kept")
    p.add_argument("--cpu-devices", type=int, default=4,
                   help="on a CPU with fewer devices, rerun in a subprocess with this many "
                        "forced CPU devices (0: no)")
    p.add_argument("--time-limit", type=float, default=None, metavar="S",
                   help="skip the remaining cases once S seconds would be passed (a case is "
                        "predicted to take as long as the previous one); skipped cases are listed")
    p.add_argument("--small", action="store_true", help="tiny setting, runs 3, devices 1,2 (tests)")
    p.add_argument("--run-block", type=int, default=None, metavar="B",
                   help="the setting's run_block: runs vmapped together, blocks of them in "
                        "sequence (default: the preset's, 0 = auto: 1 on a CPU); a B of at "
                        "least the run count is one vmap over all runs, the layout before "
                        "run_block")
    p.add_argument("--json", action="store_true", help="print the results as JSON only")


def _ints(text: str | None, default, flag: str) -> list[int]:
    if text is None:
        return list(default)
    try:
        vals = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        vals = []
    if not vals or any(v < 1 for v in vals):
        raise InputError(f"{flag}: got {text!r}, allowed comma-separated integers >= 1")
    return sorted(set(vals))


def _place(tree, mesh):
    """Every leaf's leading (runs) axis over the mesh's runs axis -- the layout
    :func:`lapjax.runs.devices.shard_runs` gives host data, here from device arrays (no host
    round trip of the replay buffers)."""
    import jax
    from jax.sharding import NamedSharding, PartitionSpec

    from lapjax.runs.devices import RUNS_AXIS

    return jax.device_put(tree, NamedSharding(mesh, PartitionSpec(RUNS_AXIS)))


def measure(settings: dict, runs_list: list[int], devices_list: list[int], iters: int,
            repeats: int, log=None, time_limit: float | None = None) -> dict:
    """Time every (runs, devices) case present on this machine; the result dict."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from lapjax.runs import devices
    from lapjax.train import presets, program

    n_dev = jax.device_count()
    s = presets.apply_overrides(settings, {"warmup_steps": 0,
                                           "chunk_steps": iters * settings["num_envs"]})
    meshes = {k: devices.run_mesh(jax.devices()[:k]) for k in devices_list if k <= n_dev}
    cases = [(n, k) for k in meshes for n in runs_list]
    skipped = [k for k in devices_list if k > n_dev]
    n_max = max([devices.padded_count(n, meshes[k]) for n, k in cases], default=1)
    s_max = presets.apply_overrides(s, {"seeds": n_max})
    env, cfg, prog = program.program_for(s_max)
    runs_max = program.run_table(s_max, [{}])
    hp_max = program.build_hparams(s_max, env, runs_max)
    t0 = time.perf_counter()
    state_max = jax.block_until_ready(prog.init(program.run_keys(runs_max), hp_max))
    init_s = time.perf_counter() - t0
    rows, skipped_time = [], []
    t_start, last = time.perf_counter(), 0.0
    for n, k in cases:
        if time_limit is not None and time.perf_counter() - t_start + last > time_limit:
            skipped_time.append({"runs": n, "devices": k})
            continue
        t_case = time.perf_counter()
        mesh = meshes[k]
        m = devices.padded_count(n, mesh)
        take = lambda x: jnp.array(x[:m])  # noqa: E731 - a copy: the chunk donates its state
        if k == 1:  # one device: the plain jitted program, as lapjax sweep runs it there
            hp, state = jax.tree.map(take, hp_max), jax.tree.map(take, state_max)
            chunk_fn = prog.chunk
            it = lambda i: jnp.int32(i)  # noqa: E731
        else:  # the sweep driver's shard_map program over a mesh of the first k devices
            hp = _place(jax.tree.map(take, hp_max), mesh)
            state = _place(jax.tree.map(take, state_max), mesh)
            chunk_fn = devices.sharded_program(prog.trainer, mesh).chunk
            it = lambda i: devices.replicate(np.int32(i), mesh)  # noqa: E731
        t0 = time.perf_counter()
        chunk = chunk_fn.lower(state, hp, it(0)).compile()
        compile_s = time.perf_counter() - t0
        state, out = chunk(state, hp, it(0))  # warm-up
        jax.block_until_ready(out)
        best = float("inf")
        for r in range(repeats):
            start_r = it((r + 1) * cfg.chunk_iters)
            t0 = time.perf_counter()
            state, out = chunk(state, hp, start_r)
            jax.block_until_ready(out)
            best = min(best, time.perf_counter() - t0)
        steps = cfg.chunk_iters * cfg.num_envs * n
        updates = cfg.chunk_iters * cfg.updates_per_iter * n
        shards = {d.id for d in state.env_steps.sharding.device_set}
        rows.append({"runs": n, "devices": k, "padded_runs": m, "devices_used": len(shards),
                     "compile_s": compile_s, "timed_s": best,
                     "env_steps_per_s": steps / best, "updates_per_s": updates / best})
        if log:
            log(format_row(rows[-1]))
        del state, out, hp
        last = time.perf_counter() - t_case
    return {"benchmark": "sweep", "preset_hidden": list(cfg.network.hidden),
            "num_envs": cfg.num_envs, "batch_size": cfg.batch_size,
            "updates_per_iter": cfg.updates_per_iter, "iters_per_chunk": cfg.chunk_iters,
            "repeats": repeats, "init_s": init_s, "devices_skipped": skipped, "rows": rows,
            "skipped_for_time": skipped_time}


def training_run_block(settings: dict) -> int:
    """The run_block the timed program used (the setting's, or auto's choice)."""
    from lapjax.train.program import run_block

    return run_block(settings)


def format_row(r: dict) -> str:
    pad = f" (padded to {r['padded_runs']})" if r["padded_runs"] != r["runs"] else ""
    return (f"runs {r['runs']:>4} devices {r['devices']}: {r['env_steps_per_s']:>12,.0f} env steps/s "
            f"{r['updates_per_s']:>10,.0f} updates/s  compile {r['compile_s']:.1f} s{pad}")


def format_table(res: dict) -> str:
    from lapjax.runs.devices import device_label

    lines = [f"sweep benchmark on {device_label(res['device'])}: hidden {tuple(res['preset_hidden'])}, "
             f"{res['num_envs']} envs and batch {res['batch_size']} per run"
             + (f", run_block {res['run_block']}" if res.get("run_block") else "")]
    if res.get("forced_cpu_devices"):
        lines.append(f"({res['forced_cpu_devices']} forced CPU devices sharing {res['cpu_cores']} "
                     "cores: multi-device rows measure partitioning overhead, not added compute)")
    lines.append(f"{'runs':>6} {'devices':>7} {'env steps/s':>14} {'updates/s':>12} "
                 f"{'compile s':>10} {'padded':>7}")
    for r in res["rows"]:
        lines.append(f"{r['runs']:>6} {r['devices']:>7} {r['env_steps_per_s']:>14,.0f} "
                     f"{r['updates_per_s']:>12,.0f} {r['compile_s']:>10.1f} {r['padded_runs']:>7}")
    if res["devices_skipped"]:
        lines.append(f"device counts not present here: {res['devices_skipped']}")
    if res.get("skipped_for_time"):
        lines.append("skipped for --time-limit: " + ", ".join(
            f"{c['runs']} runs x {c['devices']} devices" for c in res["skipped_for_time"]))
    return "\n".join(lines)


def _child_argv(args) -> list[str]:
    argv = ["bench", "sweep", "--preset", args.preset, "--repeats", str(args.repeats),
            "--cpu-devices", str(args.cpu_devices), "--json"]
    for flag, v in (("--runs", args.runs), ("--devices", args.devices), ("--iters", args.iters),
                    ("--time-limit", args.time_limit), ("--run-block", args.run_block)):
        if v is not None:
            argv += [flag, str(v)]
    if args.small:
        argv.append("--small")
    prec = getattr(args, "matmul_precision", None)
    return ([sys.executable, "-m", "lapjax.cli"] + (["--matmul-precision", prec] if prec else [])
            + argv)


def run(args: argparse.Namespace) -> int:
    import jax

    from lapjax.train import presets
    from lapjax.runs.devices import device_record

    runs_list = _ints(args.runs, SMALL_RUNS if args.small else RUNS, "--runs")
    devices_list = _ints(args.devices, SMALL_DEVICES if args.small else DEVICES, "--devices")
    iters = (args.iters if args.iters is not None else 4 if args.small
             else 20 if jax.default_backend() == "cpu" else 200)
    for flag, v in (("--iters", iters), ("--repeats", args.repeats)):
        if v < 1:
            raise InputError(f"{flag}: got {v}, allowed >= 1")
    if args.time_limit is not None and args.time_limit <= 0:
        raise InputError(f"--time-limit: got {args.time_limit}, allowed > 0")
    if args.cpu_devices < 0:
        raise InputError(f"--cpu-devices: got {args.cpu_devices}, allowed >= 0")
    settings = presets.preset(args.preset)
    if args.small:
        settings = presets.apply_overrides(settings, SMALL)
    if args.run_block is not None:
        if args.run_block < 0:
            raise InputError(f"--run-block: got {args.run_block}, allowed >= 0 (0: auto)")
        settings = presets.apply_overrides(settings, {"run_block": args.run_block})

    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    want = min(max(devices_list), args.cpu_devices)
    if (jax.default_backend() == "cpu" and jax.device_count() < want
            and not os.environ.get(_FORCED_ENV)):
        env = {**os.environ, "JAX_NUM_CPU_DEVICES": str(args.cpu_devices), _FORCED_ENV: "1"}
        log(f"lapjax bench sweep: rerunning with {args.cpu_devices} forced CPU devices "
            f"(JAX_NUM_CPU_DEVICES), which share this machine's {os.cpu_count()} cores")
        p = subprocess.run(_child_argv(args), env=env, stdout=subprocess.PIPE, text=True)
        if p.returncode != 0:
            return p.returncode
        res = json.loads(p.stdout)
    else:
        res = measure(settings, runs_list, devices_list, iters, args.repeats, log=log,
                      time_limit=args.time_limit)
        res["device"] = device_record()
        res["preset"] = args.preset
        res["small"] = bool(args.small)
        res["run_block"] = training_run_block(settings)
        res["cpu_cores"] = os.cpu_count()
        forced = os.environ.get("JAX_NUM_CPU_DEVICES") if jax.default_backend() == "cpu" else None
        res["forced_cpu_devices"] = int(forced) if forced else None
    if args.json:
        print(jsonout.dumps(res, indent=1))
    else:
        print(format_table(res))
    return 0
