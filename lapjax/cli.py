"""Command line: ``lapjax plan | train | sweep | evaluate | render | bench | demo | info``.

The CLI is the thin shell around the pure core.  Each subcommand lives in its own
module under :mod:`lapjax.commands` exposing ``add_arguments(parser)`` and
``run(args) -> int``; this file only dispatches.  Bad user input raises
:class:`lapjax.errors.InputError` (or ``ValueError``) anywhere below; it is turned
into one line on stderr and exit code 2, never a traceback.

``--matmul-precision {default,high,highest}`` (before or after the command name) sets
JAX's ``jax_default_matmul_precision`` before any computation (GPUs run float32 matmuls
in TF32 unless it is ``highest``); compiled programs persist in JAX's compilation cache
(:func:`enable_compilation_cache`: ``~/.cache/lapjax/xla`` or ``LAPJAX_COMPILATION_CACHE``,
``0`` turns it off).  Both in full: docs/CONTRACTS.md, "CLI".
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path

from lapjax.errors import InputError, LostProcess

# name -> (module under lapjax.commands, one-line help)
_COMMANDS: dict[str, tuple[str, str]] = {
    "plan": ("plan", "preoperative plan of one lesion (incision, base, entry angle)"),
    "train": ("train", "train DDPG/TD3 agents on randomized lesions"),
    "sweep": ("sweep", "train a sweep file (groups x grid x seeds) over every device and host; "
                       "sweep report DIR"),
    "evaluate": ("evaluate", "score a trained run on a fixed lesion set"),
    "render": ("render", "draw an episode of a policy as a GIF"),
    "bench": ("bench", "side-by-side benchmarks: planner | env | learner | sweep | "
                       "sample-efficiency"),
    "demo": ("demo", "the README's main job: small training run, plan, success rate, plot"),
    "info": ("info", "versions, backend, devices, processes and XLA flags in force"),
}


MATMUL_PRECISIONS = ("default", "high", "highest")
_PRECISION_HELP = ("float32 matmul precision (jax_default_matmul_precision): default | high "
                   "(TF32 on recent NVIDIA GPUs) | highest (full float32); default: "
                   "JAX_DEFAULT_MATMUL_PRECISION or JAX's default")


def _add_precision(p: argparse.ArgumentParser, top: bool = False) -> None:
    """``--matmul-precision`` on ``p`` and on every subcommand parser below it.  Below the
    top it defaults to SUPPRESS, so a subparser leaves the value given before it alone."""
    p.add_argument("--matmul-precision", choices=MATMUL_PRECISIONS,
                   default=None if top else argparse.SUPPRESS, help=_PRECISION_HELP)
    for action in p._actions:  # argparse keeps subparsers as a private action kind
        if isinstance(action, argparse._SubParsersAction):
            for sub_p in dict.fromkeys(action.choices.values()):
                _add_precision(sub_p)


def apply_matmul_precision(value: str | None) -> None:
    """Set JAX's default matmul precision (``None``: leave it as it is)."""
    if value is None:
        return
    if value not in MATMUL_PRECISIONS:
        raise InputError(f"--matmul-precision: got {value!r}, allowed {', '.join(MATMUL_PRECISIONS)}")
    import jax

    jax.config.update("jax_default_matmul_precision", value)


#: where compiled XLA programs persist between runs unless LAPJAX_COMPILATION_CACHE says
#: otherwise (a directory, or 0/off/false/no for none)
DEFAULT_CACHE = Path.home() / ".cache" / "lapjax" / "xla"


def compilation_cache_dir() -> Path | None:
    """The persistent compilation cache directory the CLI uses (None: off)."""
    value = os.environ.get("LAPJAX_COMPILATION_CACHE")
    if value is None or value.strip() == "":
        return DEFAULT_CACHE
    if value.strip().lower() in ("0", "off", "false", "no"):
        return None
    return Path(value).expanduser()


def enable_compilation_cache(path: Path | None = None) -> Path | None:
    """Turn on JAX's persistent compilation cache at ``path`` (default
    :func:`compilation_cache_dir`): a program compiled by an earlier run, with the same
    shapes, flags and jax version, is read back instead of compiled again.  A directory
    that cannot be created turns the cache off with one line on stderr.  Results do not
    depend on it: a cached executable is the one XLA would have built."""
    path = compilation_cache_dir() if path is None else path
    if path is None:
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        print(f"lapjax: compilation cache off ({path}: {e.strerror})", file=sys.stderr)
        return None
    import jax

    jax.config.update("jax_compilation_cache_dir", str(path))
    # every program of a run takes a second or more to compile on a CPU; cache them all
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    # a size limit makes JAX lock the cache's reads and writes (filelock, a dependency):
    # several processes on one cache never read a half-written entry
    jax.config.update("jax_compilation_cache_max_size", 8 << 30)
    _give_orphans_an_access_time(path)
    return path


def _give_orphans_an_access_time(path: Path) -> None:
    """Write the missing ``KEY-atime`` of every ``KEY-cache`` entry in ``path`` (time 0:
    the first to evict).  With a size limit, jax 0.9.2's cache reads every entry's atime
    before each write, and one entry without it (written with no size limit, or by a
    process killed between its two files) makes every later write fail, so the cache stops
    growing (jax-ml/jax#39880, fixed in 0.10, which brax's trainers cannot use yet)."""
    suffix = "-cache"
    try:
        for entry in path.glob(f"*{suffix}"):
            atime = entry.with_name(entry.name[: -len(suffix)] + "-atime")
            if not atime.exists():
                atime.write_bytes((0).to_bytes(8, "little"))
    except OSError:  # a read-only or vanishing cache: JAX reports what it cannot write
        pass


# A compilation-cache hit makes XLA's C++ runtime log one warning line per run ("Assume
# version compatibility. PjRt-IFRT does not track XLA executable versions."), harmless and
# alarming.  That log level is read once, when jaxlib loads, so it is set here, before any
# command imports JAX, and only where the user has not chosen one (TF_CPP_MIN_LOG_LEVEL=0
# shows XLA's C++ warnings again).
if "TF_CPP_MIN_LOG_LEVEL" not in os.environ and compilation_cache_dir() is not None:
    os.environ["TF_CPP_MIN_LOG_LEVEL"] = "2"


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
    _add_precision(parser, top=True)
    return parser, modules


def main(argv: list[str] | None = None) -> int:
    parser, modules = _build()
    args = parser.parse_args(argv)
    try:
        apply_matmul_precision(getattr(args, "matmul_precision", None))
        enable_compilation_cache()
        return int(modules[args.command].run(args) or 0)
    except LostProcess as e:  # before ValueError: JAX's runtime errors may be one
        print(f"lapjax {args.command}: error: {e}", file=sys.stderr, flush=True)
        return e.exit_code
    except (InputError, ValueError) as e:
        print(f"lapjax {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:  # training's Interrupted says how to resume
        print(f"lapjax {args.command}: {e or 'interrupted'}", file=sys.stderr)
        return getattr(e, "exit_code", 130)  # 143 after SIGTERM


if __name__ == "__main__":
    sys.exit(main())
