"""``lapjax bench planner``: plans/s of the jitted, vmapped planner vs the float64
NumPy/SciPy per-lesion reference (:mod:`lapjax.model.reference`), measured in the same run;
``vmap(plan)`` over the whole batch and :func:`lapjax.model.planner.plan_many` (chunks of
4096 lesions under ``lax.map``) side by side at every size."""

from __future__ import annotations

import argparse
import time

import numpy as np

from lapjax import jsonout
from lapjax.errors import InputError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--sizes", type=int, nargs="+", default=[1, 100, 10_000, 100_000], help="lesion batch sizes for JAX")
    p.add_argument("--ref-lesions", type=int, default=20, help="lesions planned by the SciPy reference")
    p.add_argument("--repeats", type=int, default=3, help="timed repeats per JAX size (best is reported)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")


def sample_lesions(key, n: int, params):
    """Lesions spread over the lower abdomen (|x| ≤ 0.5 a_p, |y| ≤ 0.5 b_p, 0 ≤ z ≤ 0.08)."""
    import jax
    import jax.numpy as jnp

    lo = jnp.array([-0.5 * params.a_p, -0.5 * params.b_p, 0.0])
    hi = jnp.array([0.5 * params.a_p, 0.5 * params.b_p, 0.08])
    return jax.random.uniform(key, (n, 3), minval=lo, maxval=hi)


def run_bench(sizes, ref_lesions: int, repeats: int, seed: int) -> dict:
    import jax

    from lapjax.model.planner import PlannerParams, plan, plan_many
    from lapjax.model.reference import plan_ref

    params = PlannerParams.paper()
    impls = {"jax jit(vmap(plan)) float32": jax.jit(jax.vmap(plan, in_axes=(None, 0))),
             "jax jit(plan_many) float32": jax.jit(plan_many)}
    rows = []
    key = jax.random.PRNGKey(seed)
    ref_les = np.asarray(sample_lesions(key, ref_lesions, params), np.float64)
    t0 = time.perf_counter()
    for les in ref_les:
        plan_ref(params, les)
    ref_s = time.perf_counter() - t0
    ref_rate = ref_lesions / ref_s
    rows.append({"impl": "numpy/scipy float64 (per lesion)", "batch": 1, "plans_per_s": ref_rate, "compile_s": 0.0, "speedup": 1.0})
    for name, f in impls.items():
        for n in sizes:
            les = sample_lesions(key, n, params)
            t0 = time.perf_counter()
            jax.block_until_ready(f(params, les))
            compile_s = time.perf_counter() - t0
            best = float("inf")
            for _ in range(repeats):
                t0 = time.perf_counter()
                jax.block_until_ready(f(params, les))
                best = min(best, time.perf_counter() - t0)
            rate = n / best
            rows.append({"impl": name, "batch": n, "plans_per_s": rate, "compile_s": compile_s,
                         "speedup": rate / ref_rate})
    from lapjax.runs.devices import device_record

    return {"benchmark": "planner", "device": device_record(), "rows": rows}


def run(args: argparse.Namespace) -> int:
    if any(n < 1 for n in args.sizes):
        raise InputError(f"--sizes: got {' '.join(map(str, args.sizes))}, allowed integers >= 1")
    for flag, v in (("--ref-lesions", args.ref_lesions), ("--repeats", args.repeats)):
        if v < 1:
            raise InputError(f"{flag}: got {v}, allowed >= 1")
    out = run_bench(args.sizes, args.ref_lesions, args.repeats, args.seed)
    if args.json:
        print(jsonout.dumps(out))
        return 0
    from lapjax.runs.devices import device_label

    print(f"planner benchmark on {device_label(out['device'])} (same run, same machine)")
    print(f"{'implementation':36s} {'batch':>8s} {'plans/s':>12s} {'compile s':>10s} {'x ref':>9s}")
    for r in out["rows"]:
        print(f"{r['impl']:36s} {r['batch']:8d} {r['plans_per_s']:12.1f} {r['compile_s']:10.2f} {r['speedup']:9.1f}")
    return 0
