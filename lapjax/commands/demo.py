"""``lapjax demo``: the README's main job, in three steps said as they happen.

Plans the paper's example lesion (incision, base, entry angle); trains the ``fast``
preset until its deterministic policy reaches ``--stop-at`` (95 %) success on 1000
unseen lesions, evaluated every 200k env steps, or at most ``--total-steps`` (2.4M);
prints the success rate and steps-to-target against the kinematic minimum, and writes
``curves.png``.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="runs/demo", help="run directory (default runs/demo)")
    p.add_argument("--total-steps", type=int, default=2_400_000,
                   help="most training env steps (default 2400000, the fast preset's budget)")
    p.add_argument("--stop-at", type=float, default=0.95,
                   help="stop at the first evaluation with this success rate (default 0.95; "
                        "0: train the whole budget)")
    p.add_argument("--eval-every", type=int, default=200_000,
                   help="env steps between evaluations (default 200000)")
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
    if args.eval_every < 1:
        raise InputError(f"--eval-every: got {args.eval_every}, allowed >= 1")
    if not 0.0 <= args.stop_at <= 1.0:
        raise InputError(f"--stop-at: got {args.stop_at}, allowed 0 .. 1")
    every = min(args.eval_every, args.total_steps)
    settings = presets.apply_overrides(presets.preset("fast"), {  # before anything is printed
        "total_steps": args.total_steps, "eval_n": args.eval_n, "chunk_steps": every,
        "eval_every": every, "stop_at_success": args.stop_at})
    params = PlannerParams.paper()
    lesion = jnp.asarray([0.035, 0.02, 0.03], jnp.float32)
    print("1/3  Planning the laparoscope arm for the paper's example lesion "
          "(optimum incision, base and entry angle):")
    print(plan_cmd.report(plan_cmd.plan_to_dict(plan(params, lesion), params)))
    out = Path(args.out)
    if (out / "checkpoints").exists():  # a previous demo: start afresh, unless in use
        import shutil

        from lapjax.runs import runlock

        with runlock.acquire(out):  # refuses a directory another process is writing
            for child in out.iterdir():
                if child.name != runlock.LOCK_NAME:
                    shutil.rmtree(child) if child.is_dir() else child.unlink()
    until = (f"until {args.stop_at:.0%} of {args.eval_n} unseen lesions are reached, "
             if args.stop_at > 0 else "for ")
    print(f"2/3  Training TD3 (the fast preset: 64 parallel envs) to drive the arm onto "
          f"random lesions, {until}at most {args.total_steps} env steps; evaluating every "
          f"{every} env steps; files in {out}", flush=True)
    summary = driver.run_training(settings, {}, out, progress=not args.no_progress)
    m = summary["mean"]
    how = ("reached the target" if summary.get("stopped_at_success") else
           "used its whole budget")
    print(f"3/3  After {int(m['env_steps'])} env steps ({how}, {m['wall_s']:.0f} s of "
          f"training): success rate {m['success_rate']:.3f} on {args.eval_n} unseen lesions, "
          f"median steps to target {m['median_steps_to_target']:.1f} "
          f"(IK minimum median {m['median_min_steps']:.1f}, median ratio "
          f"{m['median_ratio_to_min']:.2f})")
    print(f"Learning curves: {out / 'curves.png'}")
    return 0
