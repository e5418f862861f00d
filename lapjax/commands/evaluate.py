"""``lapjax evaluate --run DIR``: score a trained run's deterministic policies on a lesion set.

    lapjax evaluate --run runs/fast                     # the run's own evaluation set
    lapjax evaluate --run runs/fast --lesion-seed 7 --n 2000 --json
"""

from __future__ import annotations

import argparse
import math

from lapjax import jsonout
from lapjax.errors import InputError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--run", required=True, help="run directory written by lapjax train")
    p.add_argument("--lesion-seed", type=int, default=None,
                   help="seed of the lesion set (default: the run's lesion_seed)")
    p.add_argument("--n", type=int, default=None, help="number of lesions (default: eval_n)")
    p.add_argument("--json", action="store_true", help="print JSON")


def evaluate_run(run_dir, lesion_seed: int | None = None, n: int | None = None) -> dict:
    import jax

    from lapjax.train import evaluation, program
    from lapjax.runs import rundir

    if n is not None and n < 1:
        raise InputError(f"--n: got {n}, allowed >= 1")
    if lesion_seed is not None and not 0 <= lesion_seed <= 2**32 - 1:
        raise InputError(f"--lesion-seed: got {lesion_seed}, allowed 0..{2**32 - 1}")
    from lapjax.train.splits import check_sealed

    check_sealed(None, None, lesion_seed, "--lesion-seed")
    settings, runs, env, prog, hp, state = rundir.load_run(run_dir)
    seed = settings["lesion_seed"] if lesion_seed is None else lesion_seed
    n = settings["eval_n"] if n is None else n
    ev = jax.device_get(prog.evaluate(program.policy_params(state, settings), hp, evaluation.eval_keys(seed, n),
                                      int(settings["episode_length"])))
    per = [{**run, **s} for run, s in zip(runs, evaluation.summarize_runs(ev, len(runs)))]
    keys = [k for k in per[0] if k not in ("run", "grid", "seed") and isinstance(per[0][k], float)]
    mean = {k: float(sum(p[k] for p in per) / len(per)) for k in keys}
    return {"run_dir": str(run_dir), "lesion_seed": seed, "n": n, "mean": mean, "runs": per}


def run(args) -> int:
    res = evaluate_run(args.run, args.lesion_seed, args.n)
    if args.json:
        print(jsonout.dumps(res, indent=1))
        return 0
    cols = ["success_rate", "median_steps_to_target", "p90_steps_to_target",
            "median_min_steps", "median_ratio_to_min", "mean_total_reward"]
    print(f"{res['n']} lesions, lesion seed {res['lesion_seed']}")
    print(f"{'run':>4} {'seed':>4} " + " ".join(f"{c:>22}" for c in cols))
    for p in res["runs"] + [{"run": "mean", "seed": "", **res["mean"]}]:
        vals = " ".join(f"{p.get(c, math.nan):>22.3f}" for c in cols)
        print(f"{p['run']!s:>4} {p['seed']!s:>4} {vals}")
    return 0
