"""``lapjax train``: train DDPG/TD3 on randomized lesions (one vmapped program).

One setting and its seeds; grids of hyperparameters and static choices are sweeps
(``lapjax sweep FILE --out DIR``, :mod:`lapjax.runs.sweep`).

    lapjax train --preset fast --out runs/fast
    lapjax train --preset paper --seeds 2 --total-steps 60000 --set actor_lr=1e-4 --out runs/p
    lapjax train --resume --out runs/fast          # continue a killed run
"""

from __future__ import annotations

import argparse
import sys

from lapjax.errors import InputError

# the names lapjax.env.descriptors.names() / lapjax.env.rewards.names() return, spelled out so that
# --help does not import JAX (tests/test_readme.py checks that the lists agree)
DESCRIPTORS = ("fine", "joints", "margin", "paper20")
REWARDS = ("log", "paper", "potential", "sparse", "tutorial")


def add_arguments(p: argparse.ArgumentParser) -> None:
    from lapjax.train.presets import PRESETS

    p.add_argument("--preset", default=None,
                   help=f"{' | '.join(sorted(PRESETS))} (default fast; lapjax/train/presets.py)")
    p.add_argument("--seeds", type=int, default=None, help="number of seeds (vmapped)")
    p.add_argument("--descriptor", default=None,
                   help=f"state descriptor: {' | '.join(DESCRIPTORS)} (lapjax.env.descriptors)")
    p.add_argument("--reward", default=None,
                   help=f"reward: {' | '.join(REWARDS)} (lapjax.env.rewards)")
    p.add_argument("--total-steps", type=int, default=None, help="env steps per seed")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override any preset key (repeatable), e.g. --set actor_lr=3e-4")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--fail-on-diverge", action="store_true",
                   help="stop when any seed's loss turns non-finite (default: that seed is "
                        "frozen and recorded, the others go on; one seed always stops)")
    p.add_argument("--out", required=True, help="run directory")
    p.add_argument("--log", action="append", default=[], choices=("tensorboard", "wandb"),
                   metavar="BACKEND", help="experiment tracking, repeatable: tensorboard "
                   "(event files in DIR/tb/) | wandb (lapjax.runs.tracking; pip install "
                   "'lapjax[track]')")


def resolve(args) -> tuple[dict, dict]:
    """(settings, grid) from the CLI flags; raises InputError on bad values."""
    from lapjax.train import presets

    settings = presets.preset(args.preset or "fast")
    flags = {}
    if args.seeds is not None:
        flags["seeds"] = args.seeds
    if args.descriptor is not None:
        flags["descriptor"] = args.descriptor
    if args.reward is not None:
        flags["reward"] = args.reward
    if args.total_steps is not None:
        flags["total_steps"] = args.total_steps
    for k, v in flags.items():
        if k in ("seeds", "total_steps") and (not isinstance(v, int) or v < 1):
            raise InputError(f"--{k.replace('_', '-')}: got {v}, allowed >= 1")
    settings = presets.apply_overrides(settings, flags, flag="flag")
    settings = presets.apply_overrides(settings, presets.parse_sets(args.set))
    from lapjax.train import settings as table
    from lapjax.train.splits import check_sealed

    check_sealed(table.value(settings, "seed_offset"), table.value(settings, "seeds"),
                 table.value(settings, "lesion_seed"), "--seeds/--set seed_offset/lesion_seed")
    return settings, {}


def run(args) -> int:
    from pathlib import Path

    from lapjax.runs import driver, rundir

    if Path(args.out).exists() and not Path(args.out).is_dir():
        raise InputError(f"--out: got {args.out!r}, allowed a run directory (it is a file)")
    explicit = any([args.preset, args.seeds, args.descriptor, args.reward, args.total_steps,
                    args.set])
    if args.resume and not explicit:
        rec = rundir.read_run_record(args.out)
        settings, grid = dict(rec["settings"]), rec.get("grid", {})
        grid = {k: grid[k] for k in rec.get("grid_order", grid)}  # the product order trained
        zipped = rec.get("zip", [])
        settings["hidden"] = tuple(settings["hidden"])
    else:
        settings, grid = resolve(args)
        zipped = []
    from lapjax.runs import tracking

    tracker = tracking.make(getattr(args, "log", None), args.out)  # missing package: exit 2
    try:
        summary = driver.run_training(settings, grid, args.out, resume=args.resume,
                                        progress=not args.no_progress, tracker=tracker,
                                        fail_on_diverge=args.fail_on_diverge, zipped=zipped)
    except driver.NonFiniteLoss as e:
        print(f"lapjax train: error: {e}", file=sys.stderr)
        return 1
    m = summary.get("mean", {})
    print(f"success_rate {m.get('success_rate', float('nan')):.3f}  "
          f"median_steps_to_target {m.get('median_steps_to_target', float('nan')):.1f}  "
          f"(IK minimum median {m.get('median_min_steps', float('nan')):.1f}, "
          f"ratio {m.get('median_ratio_to_min', float('nan')):.2f})  "
          f"env_steps {m.get('env_steps', 0):.0f}  updates {m.get('updates', 0):.0f}  "
          f"wall {m.get('wall_s', 0):.0f} s  -> {args.out}")
    return 0
