"""The host driver: runs a setting's program chunk by chunk and writes its run directory.

:func:`run_training` is everything around the pure program (:mod:`lapjax.train.program`) that
touches the outside world: the run-directory lock, Ctrl-C handling at chunk boundaries,
device placement, the progress bar, ``metrics.csv`` / ``eval.csv`` / ``summary.json``
(:mod:`lapjax.runs.rundir`), orbax checkpoints after every chunk and the resume that continues
from the last one.  Nothing here is traced.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from lapjax import jsonout
from lapjax.runs.devices import (
    RUNS_AXIS,
    Placement,
    agree,
    pad_runs,
    placement,
    sharded_program,
    to_host,
)
from lapjax.errors import InputError
from lapjax.train.evaluation import eval_keys, summarize_runs
from lapjax.train.program import (
    ChunkOut,
    budget,
    build_hparams,
    chunk_program,
    chunk_trainer,
    policy_params,
    program_for,
    run_keys,
    run_table,
)
from lapjax.runs.rundir import (
    CSV_NEWLINE,
    EVAL_FIELDS,
    METRIC_FIELDS,
    RUN_FORMAT,
    fmt,
    read_run_record,
    truncate_csv,
    write_atomic,
)


class NonFiniteLoss(RuntimeError):
    """A loss became NaN/inf; the message names the env step and the seed."""


def episode_rows(out: ChunkOut, runs: list[dict], start_iter: int, num_envs: int,
                  episode_counts: list[int]) -> list[list]:
    """metrics.csv rows of the episodes that ended in a chunk, in (iteration, env) order.

    ``steps_to_target`` is the episode's length: the step of completion when
    ``success`` is 1, otherwise the training step limit (``train_episode_length``, or
    ``episode_length`` when that is 0) -- the paper's Fig. 15/17 quantity.
    """
    import numpy as np

    done = np.asarray(out.done)
    ret = np.asarray(out.ep_return)
    steps = np.asarray(out.ep_steps)
    succ = np.asarray(out.success)
    rows = []
    for r, run in enumerate(runs):
        it, e = np.nonzero(done[r])
        for a, b in zip(it, e):
            episode_counts[r] += 1
            rows.append([run["run"], run["seed"], int((start_iter + a + 1) * num_envs),
                         episode_counts[r], float(ret[r, a, b]), int(steps[r, a, b]),
                         int(succ[r, a, b])])
    return rows


def divergences(out: ChunkOut, runs: list[dict], start_iter: int, num_envs: int,
                known=()) -> dict[int, dict]:
    """The runs that diverged in a chunk (its ``frozen`` output, or a non-finite loss
    when there is none), except the run indices in ``known``: ``{run index: {"env_step",
    "iteration", "loss"}}`` with ``loss`` "critic", "actor" (the first non-finite one) or
    "parameters" (finite losses but non-finite network weights after the update)."""
    import numpy as np

    critic, actor = np.asarray(out.critic_loss), np.asarray(out.actor_loss)
    bad = (np.asarray(out.frozen) if out.frozen is not None else
           ~(np.isfinite(critic) & np.isfinite(actor)))  # (runs, iters)
    found = {}
    for r in np.nonzero(bad.any(-1))[0]:
        if int(r) in known:
            continue
        it = int(np.argmax(bad[r]))
        which = ("critic" if not np.isfinite(critic[r, it]) else
                 "actor" if not np.isfinite(actor[r, it]) else "parameters")
        found[int(r)] = {"env_step": int((start_iter + it + 1) * num_envs),
                         "iteration": int(start_iter + it), "loss": which}
    return found


def divergence_text(run: dict, d: dict) -> str:
    """``non-finite critic loss at env step N (iteration I) of seed S (run R, grid)``."""
    what = (f"non-finite {d['loss']} loss" if d["loss"] != "parameters" else
            "non-finite network parameters (after a finite loss)")
    grid = {k: v for k, v in run.items() if k not in ("run", "grid", "seed")}
    return (f"{what} at env step {d['env_step']} (iteration {d['iteration']}) of seed "
            f"{run['seed']} (run {run['run']}{', ' + str(grid) if grid else ''})")


def check_finite(out: ChunkOut, runs: list[dict], start_iter: int, num_envs: int,
                 known=()) -> None:
    """Raise :class:`NonFiniteLoss` naming the first run that diverged in the chunk; the
    run indices in ``known`` (diverged in an earlier chunk, still frozen) are not news."""
    found = divergences(out, runs, start_iter, num_envs, known)
    if found:
        r = min(found, key=lambda k: (found[k]["iteration"], k))
        raise NonFiniteLoss(f"{divergence_text(runs[r], found[r])}; training stopped, the "
                            "last good checkpoint is kept")


def _eval_rows(stats: list[dict], runs, env_steps: int, final: bool) -> list[list]:
    """The ``eval.csv`` rows of one evaluation, one per run."""
    return [[run["run"], run["seed"], env_steps] + [s[k] for k in EVAL_FIELDS[3:-1]] + [int(final)]
            for run, s in zip(runs, stats)]


class Interrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM stopped training at a chunk boundary, after that chunk's
    checkpoint; the message says how to resume.  ``exit_code``: 130 after SIGINT, 143
    after SIGTERM (128 + the signal number, the shell's convention)."""

    def __init__(self, message: str = "", exit_code: int = 130):
        super().__init__(message)
        self.exit_code = exit_code


TERM_GRACE_ENV = "LAPJAX_TERM_GRACE_S"
TERM_GRACE_S = 60.0  # default time the chunk in flight gets after a SIGTERM


class _DeferredStop:
    """While training: the first SIGINT (Ctrl-C) or SIGTERM (what Slurm, ``timeout`` and
    ``kill`` send) asks to stop at the next chunk boundary, after its checkpoint
    (``flag["stop"]``, ``flag["signal"]``); a second one of either aborts at once (the last
    checkpoint stays intact).

    After a SIGTERM the chunk in flight gets a grace period (``LAPJAX_TERM_GRACE_S``,
    default 60 s): if its checkpoint is not written by then, the process says which
    checkpoint it keeps and how many env steps per run are lost, and exits 143 (a grace of
    0 s: at once, whether the signal comes during a chunk or between two).  Python
    runs signal handlers only between bytecodes, not while the main thread waits for a
    compiled chunk, so the signals are also written to a wakeup socket
    (``signal.set_wakeup_fd``) that a watcher thread reads as they arrive; the watcher
    keeps the grace period and the second-signal abort.  A no-op off the main thread."""

    SIGNALS = ("SIGINT", "SIGTERM")

    def __enter__(self) -> dict:
        import signal
        import socket
        import threading

        self.flag = {"stop": False, "signal": None, "saved_env_steps": None, "finished": False}
        self.old, self._sock = {}, None
        if threading.current_thread() is not threading.main_thread():
            return self.flag
        for name in self.SIGNALS:
            self.old[name] = signal.signal(getattr(signal, name), self._on_signal)
        self._sock = socket.socketpair()
        for s in self._sock:
            s.setblocking(False)
        self._sock[1].setblocking(True)
        self._old_fd = signal.set_wakeup_fd(self._sock[0].fileno(), warn_on_full_buffer=False)
        self._done = threading.Event()
        threading.Thread(target=self._watch, name="lapjax-signals", daemon=True).start()
        return self.flag

    def _on_signal(self, signum, frame) -> None:
        import signal
        import sys

        if self.flag["stop"]:  # the watcher aborts on a second signal; here too, in case
            self._abort(signum)
        name = signal.Signals(signum).name
        if name == "SIGTERM" and self._grace() <= 0:  # no grace: at once, in whichever of
            self._give_up(0.0)  # this handler and the watcher sees the signal first
        self.flag["stop"], self.flag["signal"] = True, name
        what = "Ctrl-C" if name == "SIGINT" else name
        print(f"\nlapjax: {what}: stopping after the current chunk and its checkpoint "
              "(a second Ctrl-C or SIGTERM aborts at once)", file=sys.stderr, flush=True)

    def _watch(self) -> None:
        """Signals as they arrive (the C-level handler writes each one's number)."""
        import signal
        import threading

        seen, timer = 0, None
        while not self._done.is_set():
            try:
                data = self._sock[1].recv(64)
            except OSError:
                return
            if not data:
                return
            for signum in data:
                if signum not in (signal.SIGINT, signal.SIGTERM):
                    continue
                seen += 1
                if seen > 1:
                    self._abort(signum)
                if signum == signal.SIGTERM and timer is None:
                    grace = self._grace()
                    timer = threading.Timer(grace, self._give_up, args=(grace,))
                    timer.daemon = True
                    timer.start()
        if timer is not None:
            timer.cancel()

    @staticmethod
    def _grace() -> float:
        import os

        return float(os.environ.get(TERM_GRACE_ENV, TERM_GRACE_S))

    def _lost(self) -> str:
        saved = self.flag["saved_env_steps"]
        return ("no checkpoint was saved by this process" if saved is None else
                f"the last checkpoint (env step {saved} per run) is kept and what was trained "
                "after it is lost")

    def _abort(self, signum) -> None:
        import os
        import signal
        import sys

        if self._done.is_set():
            return
        print(f"lapjax: second signal ({signal.Signals(signum).name}): aborting; {self._lost()}; "
              "rerun the same command with --resume (train) or as it was (sweep) to continue",
              file=sys.stderr, flush=True)
        os._exit(128 + int(signum))

    def _give_up(self, grace: float) -> None:
        import os
        import sys

        if self._done.is_set() or self.flag.get("finished"):  # the last checkpoint is
            return  # written: the run ends as it would have, the grace no longer applies
        print(f"lapjax: SIGTERM: the chunk in flight did not finish within {grace:g} s "
              f"({TERM_GRACE_ENV}); exiting: {self._lost()}; rerun the same command with "
              "--resume (train) or as it was (sweep) to continue", file=sys.stderr, flush=True)
        os._exit(143)

    def exit_code(self) -> int:
        return 143 if self.flag["signal"] == "SIGTERM" else 130

    def __exit__(self, *exc) -> None:
        import signal

        if self._sock is None:
            return
        self._done.set()
        signal.set_wakeup_fd(self._old_fd)
        try:
            self._sock[0].send(b"\0")  # wakes the watcher, which then sees _done and ends
        except OSError:
            pass
        for name, old in self.old.items():
            signal.signal(getattr(signal, name), old)
        for s in self._sock:
            s.close()


class _Programs(NamedTuple):
    init: Any
    chunk_of: Any  # iters -> chunk function
    evaluate: Any


def _programs(settings: dict, prog, cfg, where: Placement) -> _Programs:
    if not where.sharded:
        return _Programs(prog.init, lambda it: prog.chunk if it == cfg.chunk_iters else
                         chunk_program(settings, it), prog.evaluate)
    full = sharded_program(prog.trainer, where.mesh)

    def chunk_of(it):
        if it == cfg.chunk_iters:
            return full.chunk
        return sharded_program(chunk_trainer(settings, it), where.mesh).chunk

    return _Programs(full.init, chunk_of, full.evaluate)


# =========================================================================== the chunk loop

def run_training(settings: dict, grid: dict | None, out_dir, *, resume: bool = False,
                 progress: bool = True, max_chunks: int | None = None,
                 plot: bool = True, mesh=None, on_chunk=None, tracker=None,
                 fail_on_diverge: bool = False, zipped=()) -> dict:
    """Train every run (grid point x seed) as one vmapped program; write DIR's files.
    ``zipped``: grid keys that vary together (:func:`lapjax.train.presets.grid_points`).

    One writer per run directory: the whole call holds ``DIR/.lock``
    (:mod:`lapjax.runs.runlock`); a second writer is refused with InputError naming the pid.
    Ctrl-C stops at the next chunk boundary after its checkpoint and raises
    :class:`Interrupted` (a ``KeyboardInterrupt``) saying how to resume.

    The budget is exact (:func:`budget`): ``total_steps`` env steps rounded up to whole
    steps of all ``num_envs`` envs (said on stderr when it rounds), the last chunk
    shorter when the chunk does not divide it.  ``metrics.csv`` / ``eval.csv`` end every
    line in ``"\n"`` and a resume rewrites them byte for byte.

    Devices: the runs are laid over ``mesh`` (default :func:`run_mesh`, every device of
    every process), padded to a multiple of its size; the padding appears in no output.
    With several processes (:func:`distributed_init`) every process calls this with the
    same arguments, each holds only its devices' runs, outputs are gathered
    (:func:`to_host`) and written by process 0, checkpoints by all (orbax).

    ``max_chunks`` stops after that many chunks in this call (tests use it to simulate a
    killed process; ``resume=True`` continues).  ``on_chunk(info)``, if given, is called
    after every chunk's checkpoint with ``env_steps`` (this chunk's, all runs), ``success``
    (episodes that ended in it) and ``eval`` (the latest mean evaluation success or None).
    ``tracker`` (a :class:`lapjax.runs.tracking.Tracker`, process 0 only) is started before the
    first chunk (with the env steps of the checkpoint a resume continues from), given
    every chunk's metrics.csv / eval.csv rows and host ChunkOut after its checkpoint, and
    closed at the end, also after an error.

    A run whose losses or weights turn non-finite is *frozen* from that iteration (the
    program keeps its last finite state and masks its outputs, :func:`lapjax.train.program.
    make_train`): one warning line on stderr names it, the other runs go on, and
    ``summary.json`` gives its ``diverged_at`` env step and ``diverged_loss``.  With one
    run, or ``fail_on_diverge``, :class:`NonFiniteLoss` stops training instead (the last
    good checkpoint is kept).
    Returns the summary dict (``{}`` when stopped before the end).
    """
    from pathlib import Path

    from lapjax.runs import runlock

    out = Path(out_dir)
    if resume:
        read_run_record(out)  # not a run directory: refused before anything is created
    lock = runlock.acquire(out) if jax.process_index() == 0 else None
    ok = False
    try:
        with _DeferredStop() as flag:
            summary = _train_locked(settings, grid, out, resume=resume, progress=progress,
                                    max_chunks=max_chunks, plot=plot, stop=flag, mesh=mesh,
                                    on_chunk=on_chunk, tracker=tracker,
                                    fail_on_diverge=fail_on_diverge, zipped=zipped)
        ok = True
        return summary
    finally:
        if tracker is not None:
            tracker.close(ok)
        if lock is not None:
            lock.release()


class _Plan(NamedTuple):
    """A setting resolved once into everything its training needs (nothing changes it)."""

    settings: dict
    out: Any  # Path
    record: dict  # run.json
    runs: list
    env: Any
    prog: Any
    programs: _Programs
    bud: Any  # Budget
    where: Placement
    keys_host: Any
    eval_keys: Any
    writer: bool  # process 0 writes the files

    @property
    def n_runs(self) -> int:
        return len(self.runs)

    @property
    def n_env(self) -> int:
        return self.settings["num_envs"]

    def env_steps_after(self, chunks: int) -> int:
        return min(chunks * self.bud.chunk_iters, self.bud.total_iters) * self.n_env


def _resolve(settings: dict, grid: dict | None, out, mesh, zipped=()) -> _Plan:
    from lapjax.train.presets import grid_points

    grid = grid or {}
    runs = run_table(settings, grid_points(grid, zipped))
    record = {"settings": {k: list(v) if isinstance(v, tuple) else v for k, v in settings.items()},
              "grid": grid, "runs": runs, "format": RUN_FORMAT}
    if zipped:
        record["zip"] = [k for k in grid if k in set(zipped)]
    if len(grid) > 1:  # run.json sorts its keys: the product order of the grid, kept
        record["grid_order"] = list(grid)
    env, cfg, prog = program_for(settings)
    bud = budget(settings)
    writer = jax.process_index() == 0
    where = placement(len(runs), mesh)
    return _Plan(settings, out, record, runs, env, prog, _programs(settings, prog, cfg, where),
                 bud, where, run_keys(runs),
                 where.whole(eval_keys(settings["lesion_seed"], settings["eval_n"])), writer)


class _Tally:
    """Where a run stands between chunks: rows written, episodes counted, the latest
    evaluation, divergences (what a checkpoint's meta saves)."""

    def __init__(self, plan: _Plan, meta: dict | None):
        meta = meta or {}
        self.first_chunk = meta["chunk"] + 1 if meta else 0
        self.metric_rows = meta.get("metric_rows", 0)
        self.eval_rows = meta.get("eval_rows", 0)
        self.episode_counts = meta.get("episode_counts", [0] * plan.n_runs)
        self.wall_before = meta.get("wall_s", 0.0)
        self.last_stats = meta.get("last_eval")
        self.final_stats = self.last_stats if self.first_chunk >= plan.bud.n_chunks else None
        self.diverged = {int(r): d for r, d in meta.get("diverged", {}).items()}
        self.stopped = bool(meta.get("stopped", False))  # ended early at stop_at_success
        if self.stopped:  # a resume of a run that ended at its target: nothing left to do
            self.first_chunk, self.final_stats = plan.bud.n_chunks, self.last_stats
        self.t_start = 0.0

    def meta(self, plan: _Plan, chunk: int, wall: float) -> dict:
        m = {"chunk": chunk, "metric_rows": self.metric_rows, "eval_rows": self.eval_rows,
             "episode_counts": self.episode_counts, "wall_s": wall, "last_eval": self.last_stats,
             "diverged": {str(r): d for r, d in sorted(self.diverged.items())}}
        if plan.where.sharded:
            m["padded_runs"] = plan.where.padded
        if self.stopped:
            m["stopped"] = True
        return m


def _check_record(plan: _Plan, resume: bool) -> None:
    """A resume must keep the settings; a new run must not overwrite one (it writes run.json)."""
    import json

    from lapjax.runs import checkpoint as ckpt

    out, record = plan.out, plan.record
    if resume:
        saved = read_run_record(out)
        mine = json.loads(json.dumps(record["settings"]))
        diff = sorted(k for k in set(saved.get("settings", {})) | set(mine)
                      if saved.get("settings", {}).get(k) != mine.get(k))
        if saved.get("grid") != json.loads(json.dumps(record["grid"])):
            diff.append("grid")
        if saved.get("zip", []) != record.get("zip", []):
            diff.append("zip")
        if not diff and saved.get("runs") != json.loads(json.dumps(record["runs"])):
            diff.append("run order")  # the same grid, its product rebuilt in another order
        if diff:
            raise ckpt.CheckpointError(
                f"--resume: {out} was trained with different settings "
                f"(differs in: {', '.join(diff)}); resume without changing them")
        return
    if (out / "checkpoints").exists() and any((out / "checkpoints").iterdir()):
        raise InputError(f"--out: got {str(out)!r}, allowed a new directory or --resume "
                         "(it already holds a run)")
    if plan.writer:
        ckpt.write_run_json(out, record)


def _start(plan: _Plan, resume: bool):
    """(state, hparams on the devices, progress): a fresh init with empty CSVs, or the last
    checkpoint with the CSVs cut back to the rows it had written."""
    from lapjax.runs import checkpoint as ckpt

    hp_host = build_hparams(plan.settings, plan.env, plan.runs)
    if resume:
        if ckpt.latest_step(plan.out) is None:
            raise ckpt.CheckpointError(
                f"--resume: {plan.out} has no checkpoint: the run stopped before its first "
                "chunk finished, so nothing was saved; start it again without --resume (same "
                "--out)")
        state, meta = _restore(plan.out, plan.prog, plan.keys_host, hp_host, plan.where)
        if plan.writer:
            truncate_csv(plan.out / "metrics.csv", meta["metric_rows"], METRIC_FIELDS)
            truncate_csv(plan.out / "eval.csv", meta["eval_rows"], EVAL_FIELDS)
        prog = _Tally(plan, meta)
        return state, _hparams(plan, prog) if prog.diverged else plan.where.place(hp_host), prog
    hp = plan.where.place(hp_host)
    state = plan.programs.init(plan.where.place(plan.keys_host), hp)
    if plan.writer:
        for name, header in (("metrics.csv", METRIC_FIELDS), ("eval.csv", EVAL_FIELDS)):
            (plan.out / name).write_text(",".join(header) + CSV_NEWLINE, newline="")
    return state, hp, _Tally(plan, None)


def _hparams(plan: _Plan, prog: _Tally):
    """The runs' HParams on the devices, the diverged runs frozen."""
    frozen = [r in prog.diverged for r in range(plan.n_runs)]
    return plan.where.place(build_hparams(plan.settings, plan.env, plan.runs, frozen))


def _append_csv(path, rows) -> None:
    import csv

    with open(path, "a", newline="") as fh:
        csv.writer(fh, lineterminator=CSV_NEWLINE).writerows([[fmt(v) for v in r] for r in rows])


def _one_chunk(plan: _Plan, prog: _Tally, state, hp, c: int, fail_on_diverge: bool):
    """Train chunk ``c``, record its episodes (and divergences), evaluate when due.
    Returns (state, hp, host ChunkOut, metric rows, eval rows)."""
    import sys

    import numpy as np

    bud, n_env, runs = plan.bud, plan.n_env, plan.runs
    start_iter, iters = c * bud.chunk_iters, bud.iters_of(c)
    where = plan.where
    state, out = plan.programs.chunk_of(iters)(
        state, hp, where.whole(np.int32(start_iter)) if where.sharded else jnp.int32(start_iter))
    out = to_host(out, plan.n_runs)
    found = divergences(out, runs, start_iter, n_env, prog.diverged)
    if found and (fail_on_diverge or plan.n_runs == 1):
        check_finite(out, runs, start_iter, n_env, prog.diverged)
    for r in sorted(found):  # frozen by the program from that iteration; the rest go on
        prog.diverged[r] = found[r]
        if plan.writer:
            print(f"lapjax: warning: {divergence_text(runs[r], found[r])}: that run "
                  "is frozen there and counted as censored (success 0); the other "
                  "runs go on (--fail-on-diverge stops instead)", file=sys.stderr)
    if found:
        hp = _hparams(plan, prog)
    rows = episode_rows(out, runs, start_iter, n_env, prog.episode_counts)
    if plan.writer:
        _append_csv(plan.out / "metrics.csv", rows)
    prog.metric_rows += len(rows)
    env_steps = (start_iter + iters) * n_env
    is_last = c == bud.n_chunks - 1
    erows = []
    every = plan.settings["eval_every"]
    if is_last or env_steps // every > (start_iter * n_env) // every:
        ev = to_host(plan.programs.evaluate(policy_params(state, plan.settings), hp,
                                            plan.eval_keys, int(plan.settings["episode_length"])),
                     plan.n_runs)
        prog.last_stats = summarize_runs(ev, len(runs))
        stop_at = float(plan.settings.get("stop_at_success", 0.0))
        ratio_at = float(plan.settings.get("stop_at_ratio", 0.0))
        if not is_last and stop_at > 0 and reached_target(prog.last_stats, prog.diverged,
                                                          stop_at, ratio_at):
            is_last = prog.stopped = True  # this evaluation is the final one
        erows = _eval_rows(prog.last_stats, runs, env_steps, is_last)
        if plan.writer:
            _append_csv(plan.out / "eval.csv", erows)
        prog.eval_rows += len(erows)
        if is_last:
            prog.final_stats = prog.last_stats
    return state, hp, out, rows, erows


def reached_target(stats: list[dict], diverged: dict, stop_at: float,
                   ratio_at: float = 0.0) -> bool:
    """``stop_at_success``: every run not in ``diverged`` has an evaluation success rate
    of at least ``stop_at`` and, with ``ratio_at`` > 0 (``stop_at_ratio``), a median steps
    to target ÷ IK minimum of at most ``ratio_at`` (true when every run diverged: none has
    anything left to learn)."""
    def ok(s):
        if s["success_rate"] < stop_at:
            return False
        return ratio_at <= 0 or s["median_ratio_to_min"] <= ratio_at  # NaN: not reached

    return all(ok(s) for r, s in enumerate(stats) if r not in diverged)


def _chunk_info(plan: _Plan, prog: _Tally, out: ChunkOut, iters: int, dt: float) -> dict:
    """What the progress line and ``on_chunk`` show of a chunk: its env steps (all runs),
    the success and mean return of the episodes that ended in it, the latest evaluation."""
    import numpy as np

    done = np.asarray(out.done)
    n_ep = max(int(done.sum()), 1)
    steps = iters * plan.n_env * plan.n_runs
    return {"env_steps": steps, "success": float(np.asarray(out.success)[done].sum()) / n_ep,
            "reward": float(np.asarray(out.ep_return)[done].sum()) / n_ep,
            "eval": None if prog.last_stats is None else
            float(np.mean([s["success_rate"] for s in prog.last_stats])),
            "steps_per_s": steps / dt}


def _finish(plan: _Plan, prog: _Tally, state, plot: bool) -> dict:
    """summary.json (and the plot) once the last chunk is done; {} before that."""
    import time

    if prog.final_stats is None:  # stopped early (max_chunks): no summary yet
        return {}
    wall = prog.wall_before + (time.time() - prog.t_start)
    counters = to_host((state.env_steps, state.updates), plan.n_runs)
    summary = _summary(plan.runs, prog.final_stats, counters, wall, prog.diverged)
    if prog.stopped:
        summary["stopped_at_success"] = float(plan.settings["stop_at_success"])
        ratio_at = float(plan.settings.get("stop_at_ratio", 0.0))
        if ratio_at > 0:
            summary["stopped_at_ratio"] = ratio_at
        summary["note"] += ("; the runs ended before their budget, at the first evaluation "
                            "where every run reached stop_at_success"
                            + (" and stop_at_ratio" if ratio_at > 0 else ""))
    if plan.writer:
        write_atomic(plan.out / "summary.json", jsonout.dumps(summary, indent=1))
        if plot:
            from lapjax.report.curves import plot_run

            plot_run(plan.out)
    return summary


def _train_locked(settings: dict, grid: dict | None, out, *, resume: bool, progress: bool,
                  max_chunks: int | None, plot: bool, stop: dict, mesh=None,
                  on_chunk=None, tracker=None, fail_on_diverge: bool = False,
                  zipped=()) -> dict:
    """:func:`run_training` with DIR locked: resolve once, then one chunk at a time."""
    import sys
    import time
    from pathlib import Path

    from lapjax.runs import checkpoint as ckpt
    from lapjax.runs.progress import Progress

    plan = _resolve(settings, grid, Path(out), mesh, zipped)
    _check_record(plan, resume)
    bud, n = plan.bud, plan.n_env
    if bud.env_steps != settings["total_steps"] and plan.writer:
        print(f"lapjax: total_steps {settings['total_steps']} is not a multiple of num_envs "
              f"{n}: training {bud.env_steps} env steps ({bud.total_iters} steps of all "
              f"{n} envs)", file=sys.stderr)
    state, hp, prog = _start(plan, resume)
    prog.t_start, saved = time.time(), plan.env_steps_after(prog.first_chunk)
    if tracker is not None and plan.writer:
        tracker.start(plan.record, resume_env_steps=saved if resume else None)
    if prog.first_chunk > 0:  # resumed: the checkpoint a SIGTERM's grace period would keep
        stop["saved_env_steps"] = saved
    # the chunk info's env steps are summed over the runs: so are the bar's total and start
    bar = Progress(plan.bud.env_steps * plan.n_runs, saved * plan.n_runs, f"train x{plan.n_runs}",
                   progress and plan.writer)
    last = plan.bud.n_chunks - 1
    with bar:
        for c in range(prog.first_chunk, last + 1):
            if max_chunks is not None and c - prog.first_chunk >= max_chunks:
                break
            t0 = time.time()
            state, hp, chunk_out, rows, erows = _one_chunk(plan, prog, state, hp, c,
                                                           fail_on_diverge)
            info = _chunk_info(plan, prog, chunk_out, plan.bud.iters_of(c), time.time() - t0)
            wall = prog.wall_before + (time.time() - prog.t_start)
            ckpt.save(plan.out, c, state, prog.meta(plan, c, wall))
            stop["saved_env_steps"] = env_steps = plan.env_steps_after(c + 1)
            if c == last or prog.stopped:
                stop["finished"] = True  # a SIGTERM from here on lets _finish end the run
            if tracker is not None and plan.writer:
                tracker.log_chunk(env_steps, rows, erows, chunk_out)
            bar.chunk(info)
            if on_chunk is not None:
                on_chunk({k: info[k] for k in ("env_steps", "success", "eval")})
            if prog.stopped:  # every run reached stop_at_success at this chunk's evaluation
                break
            if agree(stop["stop"]) and c != last:
                raise Interrupted(
                    f"interrupted ({stop.get('signal') or 'stop'}): stopped after chunk {c + 1} "
                    f"of {plan.bud.n_chunks} (env step {env_steps} of {plan.bud.env_steps}), "
                    f"checkpoint saved; continue with: lapjax train --resume --out {plan.out}",
                    143 if stop.get("signal") == "SIGTERM" else 130)
    return _finish(plan, prog, state, plot)


def _restore(out, prog, keys_host, hp_host, where: Placement):
    """(state laid out as ``where`` says, meta) of the latest checkpoint.  A checkpoint
    holds the padded runs of the device count that wrote it (``meta["padded_runs"]``);
    on another count the real runs are taken out and padded again."""
    from jax.sharding import NamedSharding, PartitionSpec

    from lapjax.runs import checkpoint as ckpt

    B = where.n_runs
    meta0 = ckpt.read_meta(out)
    saved = meta0.get("padded_runs", B)
    like = jax.eval_shape(prog.init, pad_runs(keys_host, saved), pad_runs(hp_host, saved))
    # orbax restores another writer's layout (device or process count) only into a target
    # sharding: the runs axis where the count allows, else whole arrays
    if where.sharded:
        spec = PartitionSpec(RUNS_AXIS) if saved % where.mesh.size == 0 else PartitionSpec()
        sharding = NamedSharding(where.mesh, spec)
    else:
        sharding = ckpt.host_target(meta0)
    state, meta, _ = ckpt.restore(out, like, sharding=sharding)
    if not where.sharded:
        state = jax.tree.map(lambda x: jnp.asarray(x[:B]), state)
    elif saved != where.padded or sharding.spec != PartitionSpec(RUNS_AXIS):
        state = where.place(to_host(state, B))
    return state, meta


def _summary(runs, stats, counters, wall: float, diverged: dict | None = None) -> dict:
    """summary.json: per run its final evaluation, counters and ``diverged_at`` /
    ``diverged_loss`` (None unless it diverged); ``mean`` over runs, a diverged run's
    success rate counted as 0 (censored)."""
    import numpy as np

    diverged = diverged or {}
    per = []
    env_steps, updates = (np.asarray(c) for c in counters)
    for r, run in enumerate(runs):
        d = diverged.get(r)
        per.append({**run, **stats[r], "env_steps": int(env_steps[r]), "updates": int(updates[r]),
                    "wall_s": wall, "diverged_at": None if d is None else d["env_step"],
                    "diverged_loss": None if d is None else d["loss"]})
    keys = [k for k in per[0] if k not in ("run", "grid", "seed", "diverged_at") and
            isinstance(per[0][k], (int, float)) and not isinstance(per[0][k], bool)]

    def value(r, p, k):
        return 0.0 if k == "success_rate" and r in diverged else p[k]

    mean = {k: float(np.nanmean([value(r, p, k) for r, p in enumerate(per)])) if not all(
        isinstance(p[k], float) and math.isnan(p[k]) for p in per) else math.nan for k in keys}
    from lapjax.runs.devices import device_record

    note = "wall_s is the wall time of the whole vmapped program (all runs together)"
    if diverged:
        note += ("; mean success_rate counts the diverged runs as 0, their own entries keep "
                 "the evaluation of their frozen policy")
    return {"mean": mean, "runs": per, "n_runs": len(per), "device": device_record(),
            "note": note}
