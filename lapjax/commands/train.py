"""``lapjax train``: train DDPG/TD3 on randomized lesions (one vmapped program).

    lapjax train --preset fast --out runs/fast
    lapjax train --preset paper --seeds 2 --total-steps 60000 --set actor_lr=1e-4 --out runs/p
    lapjax train --sweep sweeps/lr_grid.toml --out runs/grid
    lapjax train --resume --out runs/fast          # continue a killed run
"""

from __future__ import annotations

import argparse
import sys

from lapjax.errors import InputError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", default=None, help="paper | fast (default fast)")
    p.add_argument("--seeds", type=int, default=None, help="number of seeds (vmapped)")
    p.add_argument("--descriptor", default=None, help="state descriptor: paper20 | joints")
    p.add_argument("--reward", default=None, help="reward name (lapjax.rewards)")
    p.add_argument("--total-steps", type=int, default=None, help="env steps per seed")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override any preset key (repeatable), e.g. --set actor_lr=3e-4")
    p.add_argument("--sweep", default=None, help="sweep file (TOML) whose [grid] is vmapped")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--out", required=True, help="run directory")


def resolve(args) -> tuple[dict, dict]:
    """(settings, grid) from the CLI flags; raises InputError on bad values."""
    from lapjax import presets

    grid: dict = {}
    sweep_preset, sweep_set = None, {}
    if args.sweep:
        sweep_preset, sweep_set, grid = presets.load_sweep(args.sweep)
    name = args.preset or sweep_preset or "fast"
    settings = presets.preset(name)
    settings = presets.apply_overrides(settings, sweep_set, flag="--sweep [set]")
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
    presets.validate({**settings, **{k: v for k, v in grid.items()}})
    return settings, grid


def run(args) -> int:
    from pathlib import Path

    from lapjax import training

    if Path(args.out).exists() and not Path(args.out).is_dir():
        raise InputError(f"--out: got {args.out!r}, allowed a run directory (it is a file)")
    explicit = any([args.preset, args.seeds, args.descriptor, args.reward, args.total_steps,
                    args.set, args.sweep])
    if args.resume and not explicit:
        rec = training.read_run_record(args.out)
        settings, grid = dict(rec["settings"]), rec.get("grid", {})
        settings["hidden"] = tuple(settings["hidden"])
    else:
        settings, grid = resolve(args)
    try:
        summary = training.run_training(settings, grid, args.out, resume=args.resume,
                                        progress=not args.no_progress)
    except training.NonFiniteLoss as e:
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
