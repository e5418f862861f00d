"""The run-directory format: what ``lapjax train`` writes under ``--out DIR`` and reads back.

    DIR/run.json       settings, grid, run table and ``format`` (:data:`RUN_FORMAT`)
    DIR/metrics.csv    one row per finished training episode (:data:`METRIC_FIELDS`)
    DIR/eval.csv       one row per run per evaluation point (:data:`EVAL_FIELDS`)
    DIR/summary.json   final evaluation, counters, wall time and device of every run
    DIR/curves.png     learning curves (:mod:`lapjax.report.curves`)
    DIR/checkpoints/   orbax steps of the whole training state (:mod:`lapjax.runs.checkpoint`)
    DIR/.lock          one writer at a time (:mod:`lapjax.runs.runlock`)

Both CSVs end every line in ``"\n"`` (:data:`CSV_NEWLINE`), floats as ``repr`` (shortest
round-trip), so a resumed run rewrites them byte for byte.  :func:`load_run` and
:func:`load_run_policy` rebuild the program and restore the latest checkpoint of a
trained directory.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from lapjax.errors import InputError
from lapjax.train.program import build_hparams, policy_params, program_for, run_keys

# run.json "format": 2 added TrainState.noise and the schedule / OU hyperparameters
# 3 added the her_ratio hyperparameter and the layer_norm / replay "her" settings
RUN_FORMAT = 3


def read_run_record(run_dir) -> dict:
    """run.json of a run directory, refusing one whose checkpoints have another layout."""
    from lapjax.runs import checkpoint as ckpt

    rec = ckpt.read_run_json(run_dir)
    if rec.get("format") != RUN_FORMAT:
        raise ckpt.CheckpointError(
            f"{run_dir} was written by another lapjax version (run format {rec.get('format')}, "
            f"this one reads {RUN_FORMAT}); train it again")
    return rec


METRIC_FIELDS = ["run", "seed", "env_steps", "episode", "total_reward", "steps_to_target",
                 "success"]
EVAL_FIELDS = ["run", "seed", "env_steps", "n", "success_rate", "median_steps_to_target",
               "p90_steps_to_target", "median_min_steps", "median_ratio_to_min",
               "p90_ratio_to_min", "mean_total_reward", "final"]
CSV_NEWLINE = "\n"  # metrics.csv / eval.csv: one line ending everywhere, byte-stable on resume


def fmt(v) -> str:
    """A CSV cell: floats as their shortest round-trip repr (``nan``, ``inf``), else str."""
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else repr(v))
    return str(v)


def write_atomic(path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename: a reader (or a
    process killed mid-write) sees the old file or the new one, never half of one."""
    from pathlib import Path

    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def truncate_csv(path, n_rows: int, header: list[str]) -> None:
    """Keep the header and the first ``n_rows`` rows of a CSV (rows a killed process
    wrote after its last checkpoint go); raises if fewer rows are there."""
    from pathlib import Path

    path = Path(path)
    # newline="": keep the bytes as written (every line ends in "\n", CSV_NEWLINE)
    lines = []
    if path.exists():
        with open(path, newline="") as fh:
            lines = fh.read().splitlines(keepends=True)
    keep = [",".join(header) + "\n"] + lines[1:1 + n_rows]
    if len(keep) - 1 < n_rows:
        raise ValueError(f"{path} has fewer rows ({len(keep) - 1}) than its checkpoint "
                         f"records ({n_rows}); the run directory is inconsistent")
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w", newline="") as fh:
        fh.write("".join(keep))
    tmp.replace(path)


def load_run(run_dir, step: int | None = None):
    """(settings, runs, env, program, state) of a trained run directory."""
    from lapjax.runs import checkpoint as ckpt

    rec = read_run_record(run_dir)
    settings = dict(rec["settings"])
    settings["hidden"] = tuple(settings["hidden"])
    runs = rec["runs"]
    env, cfg, prog = program_for(settings)
    # a checkpoint of a sharded run holds its runs padded to the device count that wrote it
    meta = ckpt.read_meta(run_dir, step)
    diverged = meta.get("diverged", {})  # runs frozen by lapjax.runs.driver
    hp = build_hparams(settings, env, runs, [str(r) in diverged for r in range(len(runs))])
    like = jax.eval_shape(prog.init, run_keys(runs), hp)
    saved = meta.get("padded_runs", len(runs))
    if saved != len(runs):
        like = jax.tree.map(lambda s: jax.ShapeDtypeStruct((saved,) + s.shape[1:], s.dtype), like)
    state, _, _ = ckpt.restore(run_dir, like, step, sharding=ckpt.host_target(meta))
    state = jax.tree.map(lambda x: jnp.asarray(x[:len(runs)]), state)
    return settings, runs, env, prog, hp, state


def load_run_policy(run_dir, run: int = 0):
    """``(env, policy)`` of a trained run: ``policy(obs) -> action`` in [-1, 1]^3,
    deterministic (BN eval mode, no noise), jittable; ``run`` picks the vmapped run."""
    settings, runs, env, prog, hp, state = load_run(run_dir)
    if not 0 <= run < len(runs):
        raise InputError(f"run: got {run}, allowed 0..{len(runs) - 1}")
    actor = jax.tree.map(lambda x: x[run], policy_params(state, settings))
    agent = prog.trainer.agent

    def policy(obs):
        obs = jnp.asarray(obs, jnp.float32)
        if obs.ndim == 1:
            return agent.policy(actor, obs[None])[0]
        return agent.policy(actor, obs)

    # the evaluation horizon, also where training truncated earlier (train_episode_length)
    return env.with_episode_length(int(settings["episode_length"])), policy
