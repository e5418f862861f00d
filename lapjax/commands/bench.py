"""``lapjax bench planner|env|learner|sweep|sample-efficiency``: dispatch to :mod:`lapjax.bench` modules."""

from __future__ import annotations

import argparse
import importlib

_BENCHES = {
    "planner": "jitted vmapped planner vs float64 NumPy/SciPy reference",
    "env": "env steps/s: jitted vmapped env vs NumPy vectorised vs per-env loop",
    "learner": "DDPG env steps/s and updates/s for 1-32 (CPU) or 1-1024 vmapped seeds",
    "sweep": "a sweep's env steps/s and updates/s for 1-128 vmapped runs on 1, 2, 4 devices",
    "sample-efficiency": "env steps and updates each method needs to reach 90 / 95 % success",
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="bench", required=True, parser_class=type(p))
    for name, help_ in _BENCHES.items():
        try:
            mod = importlib.import_module(f"lapjax.bench.{name.replace('-', '_')}")
        except ModuleNotFoundError as e:
            if e.name != f"lapjax.bench.{name.replace('-', '_')}":
                raise
            continue
        bp = sub.add_parser(name, help=help_.replace("%", "%%"),  # argparse %-formats help
                            description=help_)
        mod.add_arguments(bp)
        bp.set_defaults(_bench_module=mod)


def run(args: argparse.Namespace) -> int:
    return args._bench_module.run(args)
