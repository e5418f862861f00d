"""``lapjax sweep``: train a sweep file's groups x grid x seeds; ``lapjax sweep report``.

    lapjax sweep sweeps/lr_grid.toml --out runs/lr_grid          # rerun: resumes
    lapjax sweep FILE --out DIR --coordinator HOST:PORT --num-processes N --process-id I
    lapjax sweep report runs/lr_grid [--json]

A rerun of the same command continues the sweep (finished groups are skipped, an
interrupted group resumes from its last checkpoint).  Runs are laid over every device;
with ``--coordinator/--num-processes/--process-id`` (or, without them, inside a Slurm
step of several tasks) every process joins one JAX distributed run over all their
devices.  The file format is in :mod:`lapjax.runs.sweep` and docs/INPUTS.md.
"""

from __future__ import annotations

import argparse
import sys

from lapjax.errors import InputError


class _Parser(argparse.ArgumentParser):
    """Errors as InputError: the CLI prints one line and exits 2."""

    def error(self, message: str):  # noqa: D401 - argparse API
        raise InputError(message)


def _train_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="lapjax sweep FILE", description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="sweep directory (a rerun resumes it)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--fail-on-diverge", action="store_true",
                   help="stop the sweep when a run's loss turns non-finite (default: that run "
                        "is frozen, recorded in results.csv as diverged_at, the others go on)")
    p.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="JAX distributed coordinator (process 0's host and a free port)")
    p.add_argument("--num-processes", type=int, default=None, metavar="N")
    p.add_argument("--process-id", type=int, default=None, metavar="I")
    p.add_argument("--log", action="append", default=[], choices=("tensorboard", "wandb"),
                   metavar="BACKEND", help="experiment tracking, repeatable: tensorboard "
                   "(DIR/tb/gNNN/) | wandb (one W&B run per run; lapjax.runs.tracking)")
    _add_precision(p)
    return p


def _add_precision(p: argparse.ArgumentParser) -> None:
    """``--matmul-precision`` after ``sweep FILE`` or ``sweep report DIR`` (their flags are
    parsed here, not by the top-level parser that takes it before the command name)."""
    p.add_argument("--matmul-precision", default=None, choices=("default", "high", "highest"),
                   help="as lapjax --matmul-precision")


def _apply_precision(value: str | None) -> None:
    if value is not None:
        import jax

        jax.config.update("jax_default_matmul_precision", value)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.description = __doc__
    p.add_argument("file", metavar="FILE", help="sweep file (TOML), or 'report' and DIR")
    # the rest is parsed in run(): the flags of a sweep (--out DIR ...) or of a report
    p.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)


def _report_parser() -> argparse.ArgumentParser:
    from lapjax.report import sweep_report

    p = _Parser(prog="lapjax sweep report")
    sweep_report.add_arguments(p)
    _add_precision(p)
    return p


def rest_parser(args: argparse.Namespace) -> argparse.ArgumentParser:
    """The parser of what follows ``sweep FILE`` (a sweep's flags) or ``sweep report``."""
    return _report_parser() if args.file == "report" else _train_parser()


def run(args) -> int:
    p = rest_parser(args)
    if any(a in ("-h", "--help") for a in args.rest):
        p.print_help()
        return 0
    opts = p.parse_args(args.rest)
    if args.file == "report":
        from lapjax.report import sweep_report

        _apply_precision(opts.matmul_precision)
        final = None
        if opts.criterion == "default":
            from lapjax.runs.sweep import evaluate_on_default

            sweep_report.load_results(opts.dir)  # a bad DIR: one line before loading runs
            final = evaluate_on_default(opts.dir)
        return sweep_report.run(opts, final)
    from pathlib import Path

    from lapjax.runs import devices, driver, tracking

    if Path(opts.out).exists() and not Path(opts.out).is_dir():
        raise InputError(f"--out: got {opts.out!r}, allowed a sweep directory (it is a file)")
    tracking.check(opts.log)  # a missing package: exit 2 before anything runs

    # before anything touches a device (the sweep file's validation may)
    devices.distributed_init(opts.coordinator, opts.num_processes, opts.process_id)
    _apply_precision(opts.matmul_precision)
    from lapjax.runs import sweep

    spec = sweep.load(args.file)
    try:
        summary = sweep.run_sweep(spec, opts.out, progress=not opts.no_progress, log=opts.log,
                                     fail_on_diverge=opts.fail_on_diverge)
    except driver.NonFiniteLoss as e:
        print(f"lapjax sweep: error: {e}", file=sys.stderr)
        return 1
    import jax

    if jax.process_index() == 0:
        skipped = sum(g["skipped"] for g in summary["groups"])
        best = max(summary["groups"], key=lambda g: (g["success_rate"] == g["success_rate"],
                                                     g["success_rate"]))  # NaN ranks last
        print(f"{summary['n_groups']} group(s) x {summary['n_runs']} run(s)"
              f"{f', {skipped} finished earlier' if skipped else ''}; best mean final success "
              f"{best['success_rate']:.3f} ({best['name']}) -> {summary['results']}")
    return 0
