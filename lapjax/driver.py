"""The host driver: runs a setting's program chunk by chunk and writes its run directory.

:func:`run_training` is everything around the pure program (:mod:`lapjax.program`) that
touches the outside world: the run-directory lock, Ctrl-C handling at chunk boundaries,
device placement, the progress bar, ``metrics.csv`` / ``eval.csv`` / ``summary.json``
(:mod:`lapjax.rundir`), orbax checkpoints after every chunk and the resume that continues
from the last one.  Nothing here is traced.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from lapjax.errors import InputError
from lapjax.evaluation import EvalOut, eval_keys, summarize_eval
from lapjax.program import (
    ChunkOut,
    budget,
    build_hparams,
    chunk_program,
    policy_params,
    program_for,
    run_keys,
    run_table,
)
from lapjax.rundir import (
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


def check_finite(out: ChunkOut, runs: list[dict], start_iter: int, num_envs: int) -> None:
    import numpy as np

    loss = np.stack([np.asarray(out.critic_loss), np.asarray(out.actor_loss)], -1)
    bad = ~np.isfinite(loss).all(-1)  # (runs, iters)
    if bad.any():
        r, it = np.argwhere(bad)[0]
        run = runs[r]
        which = "critic" if not np.isfinite(loss[r, it, 0]) else "actor"
        grid = {k: v for k, v in run.items() if k not in ("run", "grid", "seed")}
        raise NonFiniteLoss(
            f"non-finite {which} loss at env step {(start_iter + it + 1) * num_envs} "
            f"(iteration {start_iter + it}) of seed {run['seed']} (run {run['run']}"
            f"{', ' + str(grid) if grid else ''}); training stopped, the last good "
            "checkpoint is kept")



def _eval_rows(ev: EvalOut, runs, env_steps: int, final: bool) -> tuple[list[list], list[dict]]:
    rows, stats = [], []
    for r, run in enumerate(runs):
        s = summarize_eval(jax.tree.map(lambda x: x[r], ev))
        stats.append(s)
        rows.append([run["run"], run["seed"], env_steps] +
                    [s[k] for k in EVAL_FIELDS[3:-1]] + [int(final)])
    return rows, stats


class Interrupted(KeyboardInterrupt):
    """Ctrl-C stopped training at a chunk boundary, after that chunk's checkpoint; the
    message says how to resume."""


class _DeferredSigint:
    """While training: the first Ctrl-C (SIGINT) asks to stop at the next chunk boundary
    (``flag["stop"]``); it also restores the default action, so a second Ctrl-C aborts
    at once (the previous checkpoint stays intact).  A no-op off the main thread."""

    def __enter__(self) -> dict:
        import signal
        import threading

        self.flag = {"stop": False}
        self.old = None
        if threading.current_thread() is threading.main_thread():
            self.old = signal.signal(signal.SIGINT, self._on_sigint)
        return self.flag

    def _on_sigint(self, signum, frame) -> None:
        import signal
        import sys

        self.flag["stop"] = True
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        print("\nlapjax: Ctrl-C: stopping after the current chunk and its checkpoint "
              "(Ctrl-C again aborts at once)", file=sys.stderr, flush=True)

    def __exit__(self, *exc) -> None:
        import signal

        if self.old is not None:
            signal.signal(signal.SIGINT, self.old)


def run_training(settings: dict, grid: dict | None, out_dir, *, resume: bool = False,
                 progress: bool = True, max_chunks: int | None = None,
                 plot: bool = True) -> dict:
    """Train every run (grid point x seed) as one vmapped program; write DIR's files.

    One writer per run directory: the whole call holds ``DIR/.lock``
    (:mod:`lapjax.runlock`); a second writer is refused with InputError naming the pid.
    Ctrl-C stops at the next chunk boundary after its checkpoint and raises
    :class:`Interrupted` (a ``KeyboardInterrupt``) saying how to resume.

    The budget is exact (:func:`budget`): ``total_steps`` env steps rounded up to whole
    steps of all ``num_envs`` envs (said on stderr when it rounds), the last chunk
    shorter when the chunk does not divide it.  ``metrics.csv`` / ``eval.csv`` end every
    line in ``"\n"`` and a resume rewrites them byte for byte.

    ``max_chunks`` stops after that many chunks in this call (tests use it to simulate a
    killed process; ``resume=True`` continues).  Returns the summary dict.
    """
    from pathlib import Path

    from lapjax import runlock

    out = Path(out_dir)
    if resume:
        read_run_record(out)  # not a run directory: refused before anything is created
    lock = runlock.acquire(out)
    try:
        with _DeferredSigint() as flag:
            return _train_locked(settings, grid, out, resume=resume, progress=progress,
                                 max_chunks=max_chunks, plot=plot, stop=flag)
    finally:
        lock.release()


def _train_locked(settings: dict, grid: dict | None, out, *, resume: bool, progress: bool,
                  max_chunks: int | None, plot: bool, stop: dict) -> dict:
    """:func:`run_training` with DIR locked."""
    import csv
    import json
    import sys
    import time
    from pathlib import Path

    import numpy as np

    from lapjax import checkpoint as ckpt
    from lapjax.presets import grid_points

    out = Path(out)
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
            raise InputError(f"--out: {out} already holds a run; use --resume or a new directory")
        ckpt.write_run_json(out, record)

    env, cfg, prog = program_for(settings)
    bud = budget(settings)
    n_env = cfg.num_envs
    if bud.env_steps != settings["total_steps"]:
        print(f"lapjax: total_steps {settings['total_steps']} is not a multiple of num_envs "
              f"{n_env}: training {bud.env_steps} env steps ({bud.total_iters} steps of all "
              f"{n_env} envs)", file=sys.stderr)
    hp = build_hparams(settings, env, runs)
    keys = run_keys(runs)
    ekeys = eval_keys(settings["lesion_seed"], settings["eval_n"])
    ep_len = int(settings["episode_length"])

    t_start = time.time()
    if resume:
        if ckpt.latest_step(out) is None:
            raise ckpt.CheckpointError(
                f"--resume: {out} has no checkpoint: the run stopped before its first chunk "
                "finished, so nothing was saved; start it again without --resume (same --out)")
        like = jax.eval_shape(prog.init, keys, hp)
        state, meta, step = ckpt.restore(out, like)
        state = jax.tree.map(jnp.asarray, state)
        first_chunk = meta["chunk"] + 1
        truncate_csv(out / "metrics.csv", meta["metric_rows"], METRIC_FIELDS)
        truncate_csv(out / "eval.csv", meta["eval_rows"], EVAL_FIELDS)
        episode_counts = meta["episode_counts"]
        metric_rows, eval_rows = meta["metric_rows"], meta["eval_rows"]
        wall_before = meta["wall_s"]
        last_stats = meta.get("last_eval")
    else:
        state = prog.init(keys, hp)
        first_chunk = 0
        for name, header in (("metrics.csv", METRIC_FIELDS), ("eval.csv", EVAL_FIELDS)):
            (out / name).write_text(",".join(header) + CSV_NEWLINE, newline="")
        episode_counts = [0] * len(runs)
        metric_rows = eval_rows = 0
        wall_before = 0.0
        last_stats = None

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=bud.env_steps, initial=min(first_chunk * bud.chunk_iters * n_env,
                                                    bud.env_steps),
                   unit="step", desc=f"train x{len(runs)}", dynamic_ncols=True)
    eval_every = settings["eval_every"]
    final_stats = last_stats if first_chunk >= bud.n_chunks else None
    chunks_done = 0
    interrupted = None
    for c in range(first_chunk, bud.n_chunks):
        if max_chunks is not None and chunks_done >= max_chunks:
            break
        t0 = time.time()
        start_iter = c * bud.chunk_iters
        iters = bud.iters_of(c)
        chunk = prog.chunk if iters == cfg.chunk_iters else chunk_program(settings, iters)
        state, chunk_out = chunk(state, hp, jnp.int32(start_iter))
        chunk_out = jax.device_get(chunk_out)
        dt = time.time() - t0
        check_finite(chunk_out, runs, start_iter, n_env)
        rows = episode_rows(chunk_out, runs, start_iter, n_env, episode_counts)
        with open(out / "metrics.csv", "a", newline="") as fh:
            csv.writer(fh, lineterminator=CSV_NEWLINE).writerows([[fmt(v) for v in row] for row in rows])
        metric_rows += len(rows)
        env_steps = (start_iter + iters) * n_env
        is_last = c == bud.n_chunks - 1
        if is_last or (env_steps // eval_every) > ((start_iter * n_env) // eval_every):
            ev = jax.device_get(prog.evaluate(policy_params(state, settings), hp, ekeys, ep_len))
            erows, last_stats = _eval_rows(ev, runs, env_steps, is_last)
            with open(out / "eval.csv", "a", newline="") as fh:
                csv.writer(fh, lineterminator=CSV_NEWLINE).writerows([[fmt(v) for v in row] for row in erows])
            eval_rows += len(erows)
            if is_last:
                final_stats = last_stats
        wall = wall_before + (time.time() - t_start)
        meta = {"chunk": c, "metric_rows": metric_rows, "eval_rows": eval_rows,
                "episode_counts": episode_counts, "wall_s": wall, "last_eval": last_stats}
        ckpt.save(out, c, state, meta)
        chunks_done += 1
        if bar is not None:
            done = np.asarray(chunk_out.done)
            n_ep = max(int(done.sum()), 1)
            bar.update(iters * n_env)
            post = {"success": f"{float(np.asarray(chunk_out.success)[done].sum()) / n_ep:.2f}",
                    "reward": f"{float(np.asarray(chunk_out.ep_return)[done].sum()) / n_ep:.1f}",
                    "steps/s": f"{iters * n_env * len(runs) / dt:.0f}"}
            if last_stats is not None:
                post["eval"] = f"{np.mean([s['success_rate'] for s in last_stats]):.2f}"
            bar.set_postfix(post)
        if stop["stop"] and not is_last:
            interrupted = (f"interrupted: stopped after chunk {c + 1} of {bud.n_chunks} "
                           f"(env step {env_steps} of {bud.env_steps}), checkpoint saved; "
                           f"continue with: lapjax train --resume --out {out}")
            break
    if bar is not None:
        bar.close()
    if interrupted:
        raise Interrupted(interrupted)
    if final_stats is None:  # stopped early (max_chunks): no summary yet
        return {}
    wall = wall_before + (time.time() - t_start)
    summary = _write_summary(out, runs, final_stats, state, wall)
    if plot:
        from lapjax.curves import plot_run

        plot_run(out)
    return summary


def _write_summary(out, runs, stats, state, wall: float) -> dict:
    import json

    import numpy as np

    per = []
    env_steps = np.asarray(state.env_steps)
    updates = np.asarray(state.updates)
    for r, run in enumerate(runs):
        per.append({**run, **stats[r], "env_steps": int(env_steps[r]), "updates": int(updates[r]),
                    "wall_s": wall})
    keys = [k for k in per[0] if k not in ("run", "grid", "seed") and
            isinstance(per[0][k], (int, float))]
    mean = {k: float(np.nanmean([p[k] for p in per])) if not all(
        isinstance(p[k], float) and math.isnan(p[k]) for p in per) else math.nan for k in keys}
    from lapjax.commands.info import device_record

    summary = {"mean": mean, "runs": per, "n_runs": len(per), "device": device_record(),
               "note": "wall_s is the wall time of the whole vmapped program (all runs together)"}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary

