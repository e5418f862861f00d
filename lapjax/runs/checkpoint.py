"""Orbax checkpoints of the full (vmapped) training state, plus the run's metadata.

Layout under a run directory ``DIR``::

    DIR/run.json                the resolved settings, grid and run table (written once)
    DIR/checkpoints/<chunk>/    orbax CheckpointManager steps: "state" (the whole
                                TrainState pytree: params, target params, optimiser
                                states, BN statistics, replay buffer, env states, keys,
                                counters) and "meta" (JSON: chunk, rows written, wall s)

Orbax writes each step into a temporary directory and renames it when complete, so a
process killed mid-save leaves the previous step intact (atomic); the manager keeps
the last ``keep`` steps.  Restoring checks the stored tree against the structure,
shapes and dtypes the current settings produce, and any failure (missing files,
truncated data, a different network) becomes one clear :class:`CheckpointError`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from lapjax import jsonout
from lapjax.errors import InputError


class CheckpointError(InputError):
    """A checkpoint is missing, corrupt, or does not match the run's settings."""


def _quiet_closed_loop_tracebacks(failed: bool = False) -> None:
    """A failed tensorstore read can leave callbacks that fire once orbax's asyncio event
    loop is closed; each then prints a "RuntimeError: Event loop is closed" traceback,
    from a tensorstore thread (through ``sys.excepthook``, with no "Exception ignored"
    header), through the ``asyncio`` logger or as an unraisable exception -- before or
    after the one-line error, since the threads race the main one.  The error already
    says what is wrong, so exactly those are dropped; anything else still prints.
    Installed before every restore (idempotent), because the first traceback can
    print before the failure reaches Python.  After a failure (``failed``), asyncio's
    own logging is silenced too: it would repeat the same read error as "Task exception
    was never retrieved" when the abandoned tasks are collected."""
    import logging
    import sys
    import threading

    if failed:
        logging.getLogger("asyncio").setLevel(logging.CRITICAL)
    if getattr(sys.excepthook, "_lapjax_quiet", False):
        return

    def closed_loop(exc) -> bool:
        return isinstance(exc, RuntimeError) and "Event loop is closed" in str(exc)

    class _Quiet(logging.Filter):
        def filter(self, record):
            return not (record.exc_info and closed_loop(record.exc_info[1])
                        or "Event loop is closed" in record.getMessage())

    logging.getLogger("asyncio").addFilter(_Quiet())
    prev_except, prev_unraisable, prev_thread = (sys.excepthook, sys.unraisablehook,
                                                 threading.excepthook)

    def excepthook(tp, value, tb):
        if not closed_loop(value):
            prev_except(tp, value, tb)

    def unraisablehook(u):
        if not closed_loop(u.exc_value):
            prev_unraisable(u)

    def thread_hook(a):
        if not closed_loop(a.exc_value):
            prev_thread(a)

    excepthook._lapjax_quiet = True
    sys.excepthook, sys.unraisablehook, threading.excepthook = (excepthook, unraisablehook,
                                                                thread_hook)


def _manager(run_dir: Path, keep: int = 2) -> ocp.CheckpointManager:
    opts = ocp.CheckpointManagerOptions(max_to_keep=keep, enable_async_checkpointing=False,
                                        create=True)
    return ocp.CheckpointManager(Path(run_dir).absolute() / "checkpoints", options=opts)


def _saved_leaf(x):
    """What orbax is given: a global array that spans processes as is (each process
    writes its own shards, orbax's multi-process save), anything else as NumPy."""
    if isinstance(x, jax.Array) and not x.is_fully_addressable:
        return x
    return np.asarray(x)


def save(run_dir: Path, step: int, state: Any, meta: dict) -> None:
    """Save ``state`` (pytree of arrays) and ``meta`` (JSON) as checkpoint ``step``.
    With several JAX processes every process calls this with its part of the global
    arrays, into the same (shared) directory."""
    mngr = _manager(run_dir)
    host_state = jax.tree.map(_saved_leaf, state)
    mngr.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(host_state),
                                            meta=ocp.args.JsonSave(meta)), force=True)
    mngr.wait_until_finished()
    mngr.close()


def host_target(meta: dict):
    """The target sharding that reads a checkpoint onto this process's first device:
    one written by a sharded run (its ``meta`` records ``padded_runs``) holds another
    writer's layout, which orbax restores only into an explicit sharding; ``None``
    (orbax's default) for an unsharded writer."""
    return jax.sharding.SingleDeviceSharding(jax.local_devices()[0]) if "padded_runs" in meta else None


def latest_step(run_dir: Path) -> int | None:
    d = Path(run_dir) / "checkpoints"
    if not d.is_dir():
        return None
    mngr = _manager(run_dir)
    try:
        return mngr.latest_step()
    finally:
        mngr.close()


def _describe(tree) -> dict[str, tuple]:
    leaves = jax.tree_util.tree_leaves_with_path(tree)
    return {jax.tree_util.keystr(p): (tuple(np.shape(x)), str(np.asarray(x).dtype)
                                      if not hasattr(x, "dtype") else str(x.dtype))
            for p, x in leaves}


def _step_or_latest(run_dir: Path, step: int | None) -> int:
    """``step``, or the latest saved one; CheckpointError when there is none."""
    step = latest_step(run_dir) if step is None else step
    if step is None:
        raise CheckpointError(f"no checkpoint found under {run_dir / 'checkpoints'}")
    return step


def read_meta(run_dir: Path, step: int | None = None) -> dict:
    """The ``meta`` JSON of checkpoint ``step`` (default: the latest)."""
    run_dir = Path(run_dir)
    step = _step_or_latest(run_dir, step)
    _quiet_closed_loop_tracebacks()
    mngr = _manager(run_dir)
    try:
        return mngr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
    except Exception as e:  # orbax raises many types on bad data
        _quiet_closed_loop_tracebacks(failed=True)
        raise CheckpointError(
            f"checkpoint {run_dir}/checkpoints/{step} is corrupt or unreadable "
            f"({type(e).__name__}: {str(e).splitlines()[0][:200] if str(e) else ''})") from None
    finally:
        mngr.close()


def restore(run_dir: Path, like: Any, step: int | None = None,
            sharding=None) -> tuple[Any, dict, int]:
    """Restore (state, meta, step); ``like`` is a pytree with the expected structure.
    ``sharding`` (a ``jax.sharding.Sharding``, e.g. the runs axis over every process's
    devices) restores every leaf as a global array laid out so; default: host arrays."""
    run_dir = Path(run_dir)
    step = _step_or_latest(run_dir, step)
    _quiet_closed_loop_tracebacks()
    mngr = _manager(run_dir)
    try:
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, like)
        if sharding is not None:
            abstract = jax.tree.map(
                lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=sharding), abstract)
        try:
            meta = mngr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
            restored = mngr.restore(
                step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract)))
        except CheckpointError:
            raise
        except Exception as e:  # orbax/tensorstore raise many types on bad data
            _quiet_closed_loop_tracebacks(failed=True)
            raise CheckpointError(
                f"checkpoint {run_dir}/checkpoints/{step} is corrupt, unreadable or does not "
                f"match this run's settings "
                f"({type(e).__name__}: {str(e).splitlines()[0][:200] if str(e) else ''})"
            ) from None
        state = restored["state"]
        got, want = _describe(state), _describe(abstract)
        if set(got) != set(want):
            raise CheckpointError(
                f"checkpoint {run_dir}/checkpoints/{step} does not match this run's settings: "
                f"missing {sorted(set(want) - set(got))[:3]}, unexpected "
                f"{sorted(set(got) - set(want))[:3]}")
        for k in want:
            if got[k] != want[k]:
                raise CheckpointError(
                    f"checkpoint {run_dir}/checkpoints/{step} does not match this run's "
                    f"settings: {k} is {got[k]}, expected {want[k]}")
        return state, meta, step
    finally:
        mngr.close()


def write_run_json(run_dir: Path, data: dict) -> None:
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    tmp = run_dir / "run.json.tmp"
    tmp.write_text(jsonout.dumps(data, indent=1, sort_keys=True))
    tmp.replace(run_dir / "run.json")


def read_run_json(run_dir: Path) -> dict:
    p = Path(run_dir) / "run.json"
    if not p.is_file():
        raise CheckpointError(f"run directory: got {str(run_dir)!r}, allowed a directory written "
                              "by lapjax train (no run.json)")
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{p} is corrupt: {e}") from None
