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
from lapjax.train.evaluation import EvalOut, eval_keys, summarize_eval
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
)


class NonFiniteLoss(RuntimeError):
    """A loss became NaN/inf; the message names the env step and the seed."""


def episode_rows(out: ChunkOut, runs: list[dict], start_iter: int, num_envs: int,
                  episode_counts: list[int]) -> list[list]:
    """metrics.csv rows of the episodes that ended in a chunk, in (iteration, env) order.

    ``steps_to_target`` is the episode's length: the step of completion when
    ``success`` is 1, the step limit (600) otherwise -- the paper's Fig. 15/17 quantity.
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


def check_finite(out: ChunkOut, runs: list[dict], start_iter: int, num_envs: int) -> None:
    """Raise :class:`NonFiniteLoss` naming the first run that diverged in the chunk."""
    found = divergences(out, runs, start_iter, num_envs)
    if found:
        r = min(found, key=lambda k: (found[k]["iteration"], k))
        raise NonFiniteLoss(f"{divergence_text(runs[r], found[r])}; training stopped, the "
                            "last good checkpoint is kept")


def _eval_rows(ev: EvalOut, runs, env_steps: int, final: bool) -> tuple[list[list], list[dict]]:
    rows, stats = [], []
    for r, run in enumerate(runs):
        s = summarize_eval(jax.tree.map(lambda x: x[r], ev))
        stats.append(s)
        rows.append([run["run"], run["seed"], env_steps] +
                    [s[k] for k in EVAL_FIELDS[3:-1]] + [int(final)])
    return rows, stats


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
    checkpoint it keeps and how many env steps per run are lost, and exits 143.  Python
    runs signal handlers only between bytecodes, not while the main thread waits for a
    compiled chunk, so the signals are also written to a wakeup socket
    (``signal.set_wakeup_fd``) that a watcher thread reads as they arrive; the watcher
    keeps the grace period and the second-signal abort.  A no-op off the main thread."""

    SIGNALS = ("SIGINT", "SIGTERM")

    def __enter__(self) -> dict:
        import signal
        import socket
        import threading

        self.flag = {"stop": False, "signal": None, "saved_env_steps": None}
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
                    import os

                    grace = float(os.environ.get(TERM_GRACE_ENV, TERM_GRACE_S))
                    timer = threading.Timer(grace, self._give_up, args=(grace,))
                    timer.daemon = True
                    timer.start()
        if timer is not None:
            timer.cancel()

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

        if self._done.is_set():
            return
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
                 fail_on_diverge: bool = False) -> dict:
    """Train every run (grid point x seed) as one vmapped program; write DIR's files.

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
                                    fail_on_diverge=fail_on_diverge)
        ok = True
        return summary
    finally:
        if tracker is not None:
            tracker.close(ok)
        if lock is not None:
            lock.release()


def _train_locked(settings: dict, grid: dict | None, out, *, resume: bool, progress: bool,
                  max_chunks: int | None, plot: bool, stop: dict, mesh=None,
                  on_chunk=None, tracker=None, fail_on_diverge: bool = False) -> dict:
    """:func:`run_training` with DIR locked."""
    import csv
    import json
    import sys
    import time
    from pathlib import Path

    import numpy as np

    from lapjax.runs import checkpoint as ckpt
    from lapjax.train.presets import grid_points

    out = Path(out)
    writer = jax.process_index() == 0  # one process writes the files
    grid = grid or {}
    runs = run_table(settings, grid_points(grid))
    record = {"settings": {k: list(v) if isinstance(v, tuple) else v for k, v in settings.items()},
              "grid": grid, "runs": runs, "format": RUN_FORMAT}
    if resume:
        saved = read_run_record(out)
        if saved.get("settings") != json.loads(json.dumps(record["settings"])) or \
                saved.get("grid") != json.loads(json.dumps(grid)):
            diff = sorted(k for k in set(saved.get("settings", {})) | set(record["settings"])
                          if saved.get("settings", {}).get(k) != json.loads(json.dumps(
                              record["settings"])).get(k))
            raise ckpt.CheckpointError(
                f"--resume: {out} was trained with different settings "
                f"(differs in: {', '.join(diff) or 'grid'}); resume without changing them")
    else:
        if (out / "checkpoints").exists() and any((out / "checkpoints").iterdir()):
            raise InputError(f"--out: got {str(out)!r}, allowed a new directory or --resume "
                             "(it already holds a run)")
        if writer:
            ckpt.write_run_json(out, record)

    env, cfg, prog = program_for(settings)
    bud = budget(settings)
    n_env = cfg.num_envs
    if bud.env_steps != settings["total_steps"] and writer:
        print(f"lapjax: total_steps {settings['total_steps']} is not a multiple of num_envs "
              f"{n_env}: training {bud.env_steps} env steps ({bud.total_iters} steps of all "
              f"{n_env} envs)", file=sys.stderr)
    B = len(runs)
    where = placement(B, mesh)
    progs = _programs(settings, prog, cfg, where)
    hp_host = build_hparams(settings, env, runs)
    keys_host = run_keys(runs)
    hp = where.place(hp_host)
    ekeys = where.whole(eval_keys(settings["lesion_seed"], settings["eval_n"]))
    ep_len = int(settings["episode_length"])

    t_start = time.time()
    if resume:
        if ckpt.latest_step(out) is None:
            raise ckpt.CheckpointError(
                f"--resume: {out} has no checkpoint: the run stopped before its first chunk "
                "finished, so nothing was saved; start it again without --resume (same --out)")
        state, meta = _restore(out, prog, keys_host, hp_host, where)
        first_chunk = meta["chunk"] + 1
        if writer:
            truncate_csv(out / "metrics.csv", meta["metric_rows"], METRIC_FIELDS)
            truncate_csv(out / "eval.csv", meta["eval_rows"], EVAL_FIELDS)
        episode_counts = meta["episode_counts"]
        metric_rows, eval_rows = meta["metric_rows"], meta["eval_rows"]
        wall_before = meta["wall_s"]
        last_stats = meta.get("last_eval")
        diverged = {int(r): d for r, d in meta.get("diverged", {}).items()}
    else:
        state = progs.init(where.place(keys_host), hp)
        first_chunk = 0
        if writer:
            for name, header in (("metrics.csv", METRIC_FIELDS), ("eval.csv", EVAL_FIELDS)):
                (out / name).write_text(",".join(header) + CSV_NEWLINE, newline="")
        episode_counts = [0] * B
        metric_rows = eval_rows = 0
        wall_before = 0.0
        last_stats = None
        diverged = {}
    if diverged:  # frozen runs stay frozen
        hp_host = build_hparams(settings, env, runs, [r in diverged for r in range(B)])
        hp = where.place(hp_host)

    if tracker is not None and writer:
        tracker.start(record, resume_env_steps=min(first_chunk * bud.chunk_iters,
                                                   bud.total_iters) * n_env if resume else None)
    bar = None
    if progress and writer:
        from tqdm import tqdm

        bar = tqdm(total=bud.env_steps, initial=min(first_chunk * bud.chunk_iters * n_env,
                                                    bud.env_steps),
                   unit="step", desc=f"train x{B}", dynamic_ncols=True)
    eval_every = settings["eval_every"]
    final_stats = last_stats if first_chunk >= bud.n_chunks else None
    if first_chunk > 0:  # resumed: the checkpoint a SIGTERM's grace period would keep
        stop["saved_env_steps"] = min(first_chunk * bud.chunk_iters, bud.total_iters) * n_env
    chunks_done = 0
    interrupted = None
    for c in range(first_chunk, bud.n_chunks):
        if max_chunks is not None and chunks_done >= max_chunks:
            break
        t0 = time.time()
        start_iter = c * bud.chunk_iters
        iters = bud.iters_of(c)
        chunk = progs.chunk_of(iters)
        state, chunk_out = chunk(state, hp, where.whole(np.int32(start_iter)) if where.sharded
                                 else jnp.int32(start_iter))
        chunk_out = to_host(chunk_out, B)
        dt = time.time() - t0
        found = divergences(chunk_out, runs, start_iter, n_env, diverged)
        if found and (fail_on_diverge or B == 1):
            check_finite(chunk_out, runs, start_iter, n_env)
        if found:  # frozen by the program from that iteration; recorded, the rest go on
            for r in sorted(found):
                diverged[r] = found[r]
                if writer:
                    print(f"lapjax: warning: {divergence_text(runs[r], found[r])}: that run "
                          "is frozen there and counted as censored (success 0); the other "
                          "runs go on (--fail-on-diverge stops instead)", file=sys.stderr)
            hp_host = build_hparams(settings, env, runs, [r in diverged for r in range(B)])
            hp = where.place(hp_host)
        rows = episode_rows(chunk_out, runs, start_iter, n_env, episode_counts)
        if writer:
            with open(out / "metrics.csv", "a", newline="") as fh:
                csv.writer(fh, lineterminator=CSV_NEWLINE).writerows(
                    [[fmt(v) for v in row] for row in rows])
        metric_rows += len(rows)
        env_steps = (start_iter + iters) * n_env
        is_last = c == bud.n_chunks - 1
        erows = []
        if is_last or (env_steps // eval_every) > ((start_iter * n_env) // eval_every):
            ev = to_host(progs.evaluate(policy_params(state, settings), hp, ekeys, ep_len), B)
            erows, last_stats = _eval_rows(ev, runs, env_steps, is_last)
            if writer:
                with open(out / "eval.csv", "a", newline="") as fh:
                    csv.writer(fh, lineterminator=CSV_NEWLINE).writerows(
                        [[fmt(v) for v in row] for row in erows])
            eval_rows += len(erows)
            if is_last:
                final_stats = last_stats
        wall = wall_before + (time.time() - t_start)
        meta = {"chunk": c, "metric_rows": metric_rows, "eval_rows": eval_rows,
                "episode_counts": episode_counts, "wall_s": wall, "last_eval": last_stats,
                "diverged": {str(r): d for r, d in sorted(diverged.items())}}
        if where.sharded:
            meta["padded_runs"] = where.padded
        ckpt.save(out, c, state, meta)
        stop["saved_env_steps"] = env_steps  # what a SIGTERM's grace period keeps
        if tracker is not None and writer:
            tracker.log_chunk(env_steps, rows, erows, chunk_out)
        chunks_done += 1
        done = np.asarray(chunk_out.done)
        n_ep = max(int(done.sum()), 1)
        success = float(np.asarray(chunk_out.success)[done].sum()) / n_ep
        mean_eval = (None if last_stats is None else
                     float(np.mean([s["success_rate"] for s in last_stats])))
        if bar is not None:
            bar.update(iters * n_env)
            post = {"success": f"{success:.2f}",
                    "reward": f"{float(np.asarray(chunk_out.ep_return)[done].sum()) / n_ep:.1f}",
                    "steps/s": f"{iters * n_env * B / dt:.0f}"}
            if mean_eval is not None:
                post["eval"] = f"{mean_eval:.2f}"
            bar.set_postfix(post)
        if on_chunk is not None:
            on_chunk({"env_steps": iters * n_env * B, "success": success, "eval": mean_eval})
        if agree(stop["stop"]) and not is_last:
            interrupted = (f"interrupted ({stop.get('signal') or 'stop'}): stopped after chunk "
                           f"{c + 1} of {bud.n_chunks} "
                           f"(env step {env_steps} of {bud.env_steps}), checkpoint saved; "
                           f"continue with: lapjax train --resume --out {out}")
            break
    if bar is not None:
        bar.close()
    if interrupted:
        raise Interrupted(interrupted, 143 if stop.get("signal") == "SIGTERM" else 130)
    if final_stats is None:  # stopped early (max_chunks): no summary yet
        return {}
    wall = wall_before + (time.time() - t_start)
    counters = to_host((state.env_steps, state.updates), B)
    summary = _summary(runs, final_stats, counters, wall, diverged)
    if writer:
        (out / "summary.json").write_text(jsonout.dumps(summary, indent=1))
        if plot:
            from lapjax.report.curves import plot_run

            plot_run(out)
    return summary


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
