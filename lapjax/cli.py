"""Command line: ``lapjax plan | train | evaluate | render | bench | demo``.

The CLI is the thin shell around the pure core.  Each subcommand lives in its own
module under :mod:`lapjax.commands` exposing ``add_arguments(parser)`` and
``run(args) -> int``; this file only dispatches.  Bad user input raises
:class:`lapjax.errors.InputError` (or ``ValueError``) anywhere below; it is turned
into one line on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from lapjax.errors import InputError

# name -> (module under lapjax.commands, one-line help)
_COMMANDS: dict[str, tuple[str, str]] = {
    "plan": ("plan", "preoperative plan of one lesion (incision, base, entry angle)"),
    "train": ("train", "train DDPG/TD3 agents on randomized lesions"),
    "evaluate": ("evaluate", "score a trained run on a fixed lesion set"),
    "render": ("render", "draw an episode of a policy as a GIF"),
    "bench": ("bench", "side-by-side benchmarks: planner | env | learner"),
    "demo": ("demo", "the README's main job: small training run, plan, success rate, plot"),
    "info": ("info", "versions, backend, devices, processes and XLA flags in force"),
}


class _Parser(argparse.ArgumentParser):
    """argparse that exits 2 with one line (argparse's own convention) on bad flags."""

    def error(self, message: str):  # noqa: D401 - argparse API
        self.exit(2, f"{self.prog}: error: {message}\n")


def _build() -> tuple[argparse.ArgumentParser, dict[str, object]]:
    parser = _Parser(prog="lapjax", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    modules: dict[str, object] = {}
    for name, (mod_name, help_) in _COMMANDS.items():
        try:
            mod = importlib.import_module(f"lapjax.commands.{mod_name}")
        except ModuleNotFoundError as e:  # a command whose module is not built yet
            if e.name != f"lapjax.commands.{mod_name}":
                raise
            continue
        p = sub.add_parser(name, help=help_, description=help_)
        mod.add_arguments(p)
        modules[name] = mod
    return parser, modules


def main(argv: list[str] | None = None) -> int:
    parser, modules = _build()
    args = parser.parse_args(argv)
    try:
        return int(modules[args.command].run(args) or 0)
    except (InputError, ValueError) as e:
        print(f"lapjax {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:  # training's Interrupted says how to resume
        print(f"lapjax {args.command}: {e or 'interrupted'}", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
