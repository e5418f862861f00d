"""The ``planning_by_gradient`` study: the plan's sensitivities, and the arm's base placed
for a cohort by gradient and by a grid search of the same wall time
(:mod:`lapjax.model.sensitivity`).  ``python -m lapjax.bench.planning_study --out DIR``
writes DIR/results.json, sensitivity.csv, sensitivity_map.csv, trajectory.csv and
grid.csv; ``notebooks/planning_by_gradient.ipynb`` reads them.

Two cohorts of ``n`` patients x lesions (seed 0, :func:`~lapjax.model.sensitivity.
sample_cohort`): the paper's mechanism (a2 = a3 = 0.22, a4 = 0.15 m), where the paper's
base already serves every patient and the base is placed to maximise the *worst*
patient's feasibility margin; and a shorter arm (a2 = a3 = a4 = 0.15 m), where it does
not, and the base is placed to maximise the fraction served.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import time
from pathlib import Path

import numpy as np

#: the two scenarios: name -> (mechanism links, objective kind)
SCENARIOS = {"paper_arm": ({"a2": 0.22, "a3": 0.22, "a4": 0.15}, "worst"),
             "short_arm": ({"a2": 0.15, "a3": 0.15, "a4": 0.15}, "fraction")}
PAPER_BASE = (0.23, -0.02)
EXAMPLE_LESION = (0.035, 0.02, 0.03)


def wilson(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """95 % Wilson score interval of a proportion k / n (``z`` the normal 97.5 % point)."""
    p = k / n
    d = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / d
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, mid - half), min(1.0, mid + half)


def _sensitivity_rows(params, lesion) -> list[dict]:
    """Autodiff derivatives at the worked example beside float64 central differences of
    the reference planner (:mod:`lapjax.model.reference`)."""
    from lapjax.model import sensitivity as S
    from lapjax.model.reference import plan_ref

    jac = S.jacobians(params, lesion)
    rows = []
    for name, d in jac.items():
        fd = _reference_derivative(params, lesion, name, plan_ref)
        for q, a, b in zip(S.QUANTITIES, np.asarray(d), fd):
            rows.append({"input": name, "quantity": q, "autodiff": float(a), "fd64": float(b)})
    return rows


def _reference_derivative(params, lesion, name: str, plan_ref, h: float = 1e-6) -> np.ndarray:
    """Central difference of the float64 reference plan's outputs (incision, beta, depth,
    margin) with respect to one input."""
    def out(p, les):
        r = plan_ref(p, les)
        d = {k: np.asarray(getattr(p, k), np.float64) for k in ("a2", "a3", "a4", "d7_max",
                                                                 "d_min", "base_xy")}
        ground = np.linalg.norm(r.incision[:2] - d["base_xy"])
        m = min(r.depth - d["d_min"], d["d7_max"] - r.depth,
                d["a2"] + d["a3"] - (ground + d["a4"]), abs(ground - d["a4"]) - abs(d["a2"] - d["a3"]))
        return np.r_[r.incision, r.beta, r.depth, m]

    les = np.asarray(lesion, np.float64)
    if name.startswith("lesion_"):
        e = np.zeros(3)
        e["xyz".index(name[-1])] = h
        return (out(params, les + e) - out(params, les - e)) / (2 * h)
    # a float64 field value: the reference reads the fields with numpy.asarray(..., float64),
    # so the step is not rounded to float32
    v = float(getattr(params, name))
    hi, lo = (params.replace(**{name: np.float64(v + s)}) for s in (h, -h))
    return (out(hi, les) - out(lo, les)) / (2 * h)


def _sensitivity_map(params, n_side: int) -> list[dict]:
    """Derivatives of depth and margin with respect to the gas volume and a_p over a grid of
    lesions (x, y in ±8 cm, z = 3 cm)."""
    import jax
    import jax.numpy as jnp

    from lapjax.model import sensitivity as S

    xs = np.linspace(-0.08, 0.08, n_side)
    grid = jnp.asarray([[x, y, 0.03] for y in xs for x in xs], jnp.float32)

    def one(les):
        j = S.jacobians(params, les)
        return jnp.stack([j["gas_volume"], j["a_p"]]), S.outputs(params, les)

    d, out = jax.jit(jax.vmap(one))(grid)
    d, out = np.asarray(d), np.asarray(out)
    feasible = np.asarray(jax.jit(jax.vmap(lambda l: S.plan(params, l).feasible))(grid))
    rows = []
    for k, les in enumerate(np.asarray(grid)):
        rows.append({"x": float(les[0]), "y": float(les[1]), "z": float(les[2]),
                     "feasible": bool(feasible[k]), "depth": float(out[k, 4]),
                     "margin": float(out[k, 5]),
                     "ddepth_dV": float(d[k, 0, 4]), "dmargin_dV": float(d[k, 0, 5]),
                     "dincision_dV": float(np.linalg.norm(d[k, 0, :3])),
                     "ddepth_dap": float(d[k, 1, 4]), "dmargin_dap": float(d[k, 1, 5])})
    return rows


def _scenario(name: str, n: int, steps: int, grid_side: int | None, log) -> tuple[dict, list, list]:
    """One cohort: gradient ascent from the paper's base, then a grid search given the same
    wall time (or ``grid_side`` points a side), and the exact feasibility of each base."""
    import jax
    import jax.numpy as jnp

    from lapjax.model import sensitivity as S
    from lapjax.model.planner import PlannerParams

    links, kind = SCENARIOS[name]
    base = PlannerParams.create(**links)
    params, lesions = S.sample_cohort(jax.random.PRNGKey(0), n, base)
    slacks = jax.jit(S.slacks)
    opt = S.optimise_base(params, lesions, PAPER_BASE, steps=steps, kind=kind)
    log(f"{name}: gradient {steps} steps in {opt['wall_s']:.1f} s (compile {opt['compile_s']:.1f} s)")
    f = jax.jit(lambda b: S.objective(b, params, lesions, kind=kind))
    jax.block_until_ready(f(jnp.asarray(PAPER_BASE, jnp.float32)))
    t0 = time.perf_counter()
    for _ in range(5):
        jax.block_until_ready(f(jnp.asarray(PAPER_BASE, jnp.float32)))
    per_eval = (time.perf_counter() - t0) / 5
    side = grid_side or max(2, int(math.sqrt(opt["wall_s"] / per_eval)))
    xs = np.linspace(0.16, 0.40, side)
    ys = np.linspace(-0.15, 0.15, side)
    grid = S.grid_search(params, lesions, xs, ys, kind=kind)
    log(f"{name}: grid {side}x{side} in {grid['wall_s']:.1f} s")
    bases = {"paper": np.asarray(PAPER_BASE), "gradient": opt["best"], "grid": grid["best"]}
    out = {"links": links, "objective_kind": kind, "n": n, "steps": steps,
           "gradient_wall_s": opt["wall_s"], "gradient_compile_s": opt["compile_s"],
           "objective_eval_s": per_eval, "grid_side": side, "grid_wall_s": grid["wall_s"],
           "bases": {}}
    for b_name, b in bases.items():
        frac, ok = S.feasible_fraction(jnp.asarray(b, jnp.float32), params, lesions)
        s = np.asarray(slacks(jnp.asarray(b, jnp.float32), params, lesions))
        k = int(np.asarray(ok).sum())
        out["bases"][b_name] = {
            "base_xy": [float(v) for v in b], "objective": float(f(jnp.asarray(b, jnp.float32))),
            "feasible": k, "feasible_fraction": k / n, "feasible_ci95": list(wilson(k, n)),
            "worst_margin_m": float(s.min()), "p10_margin_m": float(np.percentile(s, 10)),
            "median_margin_m": float(np.median(s))}
    traj = [{"step": i, "x": float(b[0]), "y": float(b[1]), "objective": float(v)}
            for i, (b, v) in enumerate(zip(opt["base"], opt["objective"]))]
    cells = [{"x": float(x), "y": float(y), "objective": float(grid["objective"][iy, ix])}
             for iy, y in enumerate(ys) for ix, x in enumerate(xs)]
    return out, traj, cells


def _write_csv(path: Path, rows: list[dict], extra: dict | None = None) -> None:
    rows = [{**(extra or {}), **r} for r in rows]
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)


def run(out, *, n: int = 1024, steps: int = 150, map_side: int = 33,
        grid_side: int | None = None, log=print) -> dict:
    """The whole study into ``out``; returns results.json's content."""
    from lapjax import jsonout
    from lapjax.model.planner import PlannerParams
    from lapjax.runs.devices import device_record

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    params = PlannerParams.paper()
    sens = _sensitivity_rows(params, EXAMPLE_LESION)
    _write_csv(out / "sensitivity.csv", sens)
    _write_csv(out / "sensitivity_map.csv", _sensitivity_map(params, map_side))
    results = {"date": time.strftime("%Y-%m-%d"), "cohort_seed": 0,
               "example_lesion": list(EXAMPLE_LESION), "paper_base": list(PAPER_BASE),
               "max_rel_err_autodiff_vs_fd64": max(
                   abs(r["autodiff"] - r["fd64"]) / max(abs(r["fd64"]), 1e-3) for r in sens),
               "scenarios": {}}
    trajs, cells = [], []
    for name in SCENARIOS:
        res, traj, grid = _scenario(name, n, steps, grid_side, log)
        results["scenarios"][name] = res
        trajs += [{"scenario": name, **r} for r in traj]
        cells += [{"scenario": name, **r} for r in grid]
    _write_csv(out / "trajectory.csv", trajs)
    _write_csv(out / "grid.csv", cells)
    results["wall_s"] = time.perf_counter() - t0
    results["device"] = device_record()
    (out / "results.json").write_text(jsonout.dumps(results, indent=1))
    return results


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m lapjax.bench.planning_study",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--n", type=int, default=1024, help="patients x lesions per cohort")
    ap.add_argument("--steps", type=int, default=150, help="gradient steps")
    ap.add_argument("--map-side", type=int, default=33, help="lesion grid of the maps")
    a = ap.parse_args(argv)
    run(a.out, n=a.n, steps=a.steps, map_side=a.map_side)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
