"""``lapjax demo``: the README's main job: the ``fast`` preset's full budget (2.4M env steps).

Plans the paper's example lesion (incision, base, entry angle), trains the ``fast``
preset for ``--total-steps`` env steps, prints the evaluation success rate and
steps-to-target against the kinematic minimum, and writes ``curves.png``.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="runs/demo", help="run directory (default runs/demo)")
    p.add_argument("--total-steps", type=int, default=2_400_000,
                   help="training env steps (default 2400000, the fast preset's budget: about "
                        "2 min on a 2-core CPU)")
    p.add_argument("--eval-n", type=int, default=1000, help="evaluation lesions")
    p.add_argument("--no-progress", action="store_true")


def run(args) -> int:
    import jax.numpy as jnp

    from lapjax.train import presets
    from lapjax.runs import driver
    from lapjax.commands import plan as plan_cmd
    from lapjax.errors import InputError
    from lapjax.model.planner import PlannerParams, plan

    if args.total_steps < 1:
        raise InputError(f"--total-steps: got {args.total_steps}, allowed >= 1")
    settings = presets.apply_overrides(presets.preset("fast"), {  # before anything is printed
        "total_steps": args.total_steps, "eval_n": args.eval_n,
        "chunk_steps": min(presets.FAST["chunk_steps"], args.total_steps),
        "eval_every": args.total_steps})
    params = PlannerParams.paper()
    lesion = jnp.asarray([0.035, 0.02, 0.03], jnp.float32)
    print("Plan of the paper's example lesion:")
    print(plan_cmd.report(plan_cmd.plan_to_dict(plan(params, lesion), params)))
    out = Path(args.out)
    if (out / "checkpoints").exists():  # a previous demo: start afresh, unless in use
        import shutil

        from lapjax.runs import runlock

        with runlock.acquire(out):  # refuses a directory another process is writing
            for child in out.iterdir():
                if child.name != runlock.LOCK_NAME:
                    shutil.rmtree(child) if child.is_dir() else child.unlink()
    print(f"Training the fast preset for {args.total_steps} env steps -> {out}")
    summary = driver.run_training(settings, {}, out, progress=not args.no_progress)
    m = summary["mean"]
    print(f"Evaluation on {args.eval_n} unseen lesions: success rate {m['success_rate']:.3f}, "
          f"median steps to target {m['median_steps_to_target']:.1f} "
          f"(IK minimum median {m['median_min_steps']:.1f}, median ratio "
          f"{m['median_ratio_to_min']:.2f})")
    print(f"Learning curves: {out / 'curves.png'}")
    return 0
