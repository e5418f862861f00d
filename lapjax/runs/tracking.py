"""Experiment tracking: TensorBoard event files and Weights & Biases runs (``--log``).

``lapjax train ... --log tensorboard`` (or ``--log wandb``; repeat the flag for both) and
the same flag of ``lapjax sweep`` log every run of the program (grid point x seed) as a
series of its own.  Everything is written on the host, once per chunk, after the chunk's
checkpoint, from what :func:`lapjax.runs.driver.run_training` already gathers (the
``metrics.csv`` / ``eval.csv`` rows and the chunk's per-iteration losses): nothing is
added to the jitted loop.  The x axis is the run's env steps (as in the CSVs).  Both
packages are the optional ``track`` extra (``pip install 'lapjax[track]'``); a missing one
is an :class:`~lapjax.errors.InputError` naming it (exit code 2).

Interface (what the driver calls, process 0 only): :class:`Tracker` ``start(record, *,
resume_env_steps)``, ``log_chunk(env_steps, metric_rows, eval_rows, chunk_out)``,
``close(ok)``; :func:`make` builds one from the ``--log`` names.  The series, where they
are written, W&B's mode and how a resume continues them: docs/CONTRACTS.md, "Tracking".
"""

from __future__ import annotations

import abc
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

from lapjax.errors import InputError

BACKENDS = ("tensorboard", "wandb")
EXTRA = "pip install 'lapjax[track]'"
_PACKAGES = {"tensorboard": "tensorboardX", "wandb": "wandb"}

WINDOWS = 20  # training / loss points per run per chunk, at most

TRAIN_TAGS = ("train/episode_return", "train/success", "train/steps_to_target")
LOSS_TAGS = ("loss/critic", "loss/actor", "q/mean")
# eval.csv column -> tag
EVAL_TAGS = {
    "success_rate": "eval/success_rate",
    "median_steps_to_target": "eval/median_steps_to_target",
    "p90_steps_to_target": "eval/p90_steps_to_target",
    "median_min_steps": "eval/median_min_steps",
    "median_ratio_to_min": "eval/median_ratio_to_min",
    "p90_ratio_to_min": "eval/p90_ratio_to_min",
    "mean_total_reward": "eval/mean_total_reward",
}
TAGS = TRAIN_TAGS + LOSS_TAGS + tuple(EVAL_TAGS.values())
RECORD_FILE = "tracking.json"  # in the run directory: W&B run ids (kept for resumes)


class Tracker:
    """What :func:`lapjax.runs.driver.run_training` calls (on process 0): :meth:`start` once
    before the first chunk, :meth:`log_chunk` after every chunk's checkpoint,
    :meth:`close` at the end (also after an error or Ctrl-C, ``ok=False``)."""

    def start(self, record: dict, *, resume_env_steps: int | None = None) -> None:
        """``record``: the run.json record (``settings``, ``grid``, ``runs``);
        ``resume_env_steps``: the env steps of the checkpoint a resume continues from
        (``None`` on a fresh start)."""

    def log_chunk(self, env_steps: int, metric_rows: list, eval_rows: list, chunk_out) -> None:
        """One chunk: ``env_steps`` at its end (per run), its metrics.csv rows, the eval.csv
        rows of its evaluation (``[]`` when it had none), its host ``ChunkOut``."""

    def close(self, ok: bool = True) -> None:
        """Flush and close (safe to call without :meth:`start`)."""


def check(kinds) -> list[str]:
    """The ``--log`` names, deduplicated in order; InputError on an unknown name or a
    backend whose package is missing (one line naming the extra)."""
    import importlib

    out = []
    for kind in kinds or []:
        if kind not in BACKENDS:
            raise InputError(f"--log: got {kind!r}, allowed {', '.join(BACKENDS)}")
        pkg = _PACKAGES[kind]
        try:
            importlib.import_module(pkg)
        except ImportError:
            raise InputError(f"--log {kind}: needs {pkg}: {EXTRA}") from None
        if kind not in out:
            out.append(kind)
    return out


def make(kinds, run_dir, *, root=None, prefix: str | None = None) -> Tracker | None:
    """The tracker of the ``--log`` names ``kinds`` for one run directory (``None`` when
    there are none).  ``lapjax train --out DIR``: ``make(kinds, DIR)``; a sweep's group
    ``gNNN``: ``make(kinds, SWEEP/groups/gNNN, root=SWEEP, prefix="gNNN")``."""
    kinds = check(kinds)
    if not kinds:
        return None
    run_dir = Path(run_dir)
    root = run_dir if root is None else Path(root)
    where = _Where(run_dir=run_dir, root=root, prefix=prefix)
    made = [TensorBoardTracker(where) if k == "tensorboard" else WandbTracker(where)
            for k in kinds]
    return made[0] if len(made) == 1 else MultiTracker(made)


class _Where:
    def __init__(self, run_dir: Path, root: Path, prefix: str | None):
        self.run_dir, self.root, self.prefix = run_dir, root, prefix

    @property
    def tb_dir(self) -> Path:
        d = self.root / "tb"
        return d / self.prefix if self.prefix else d

    @property
    def group(self) -> str:
        return f"{self.root.name}/{self.prefix}" if self.prefix else self.run_dir.name


class MultiTracker(Tracker):
    """Several trackers as one (``--log tensorboard --log wandb``)."""

    def __init__(self, trackers: list[Tracker]):
        self.trackers = list(trackers)

    def start(self, record, *, resume_env_steps=None):
        for t in self.trackers:
            t.start(record, resume_env_steps=resume_env_steps)

    def log_chunk(self, env_steps, metric_rows, eval_rows, chunk_out):
        for t in self.trackers:
            t.log_chunk(env_steps, metric_rows, eval_rows, chunk_out)

    def close(self, ok=True):
        errors = []
        for t in self.trackers:
            try:
                t.close(ok)
            except Exception as e:  # close every backend, then report the first failure
                errors.append(e)
        if errors:
            raise errors[0]


# =========================================================================== points

def run_label(run: dict) -> str:
    """A run's series name: ``run000_seed0``, ``run001_actor_lr=0.001_seed0``."""
    return "_".join([f"run{run['run']:03d}"] + [f"{k}={_cell(v)}" for k, v in _grid(run)] +
                    [f"seed{run['seed']}"])


def _grid(run: dict) -> list[tuple[str, Any]]:
    return [(k, v) for k, v in run.items() if k not in ("run", "grid", "seed")]


def _cell(v) -> str:
    from lapjax.runs.rundir import fmt

    if isinstance(v, (list, tuple)):
        return "x".join(str(x) for x in v)
    return fmt(v)


def hparams(settings: dict, run: dict) -> dict:
    """The flat settings of one run (its grid values in place): numbers, booleans and
    strings (tuples ``16x16``, ``None`` ``none``), plus ``run`` and ``seed``."""
    out = {}
    for k, v in sorted({**settings, **dict(_grid(run))}.items()):
        if v is None:
            v = "none"
        elif isinstance(v, (list, tuple)):
            v = "x".join(str(x) for x in v)
        elif isinstance(v, dict):
            v = json.dumps(v, sort_keys=True)
        elif not isinstance(v, (bool, int, float, str)):
            v = str(v)
        out[k] = v
    out["run"], out["seed"] = int(run["run"]), int(run["seed"])
    return out


def chunk_points(settings: dict, n_runs: int, env_steps: int, metric_rows, eval_rows,
                 chunk_out, after: int | None = None) -> list[list[tuple[int, dict]]]:
    """Per run, the chunk's points ``[(env_step, {tag: value}), ...]`` in step order (the
    series of the module docstring); points at or before ``after`` are left out."""
    import numpy as np

    from lapjax.runs.rundir import EVAL_FIELDS

    n_env = int(settings["num_envs"])
    critic = np.asarray(chunk_out.critic_loss, np.float64).reshape(n_runs, -1)
    iters = critic.shape[1]
    start_iter = env_steps // n_env - iters
    edges = np.unique(np.round(np.linspace(0, iters, min(WINDOWS, iters) + 1)).astype(np.int64))
    ends = start_iter + edges[1:]  # iteration count at each window's end (last = the chunk's)
    points: list[dict[int, dict]] = [{} for _ in range(n_runs)]

    # training episodes: mean per window (metrics.csv: run, seed, env_steps, episode,
    # total_reward, steps_to_target, success)
    sums: list[dict[int, list]] = [{} for _ in range(n_runs)]
    for row in metric_rows:
        r, es = int(row[0]), int(row[2])
        w = int(np.searchsorted(ends, es // n_env))  # first window ending at or after it
        acc = sums[r].setdefault(int(ends[min(w, len(ends) - 1)]) * n_env, [0, 0.0, 0.0, 0.0])
        acc[0] += 1
        acc[1] += float(row[4])
        acc[2] += float(row[6])
        acc[3] += float(row[5])
    for r in range(n_runs):
        for step, (n, ret, succ, steps) in sums[r].items():
            points[r].setdefault(step, {}).update(
                {TRAIN_TAGS[0]: ret / n, TRAIN_TAGS[1]: succ / n, TRAIN_TAGS[2]: steps / n})

    # losses: mean over the window's iterations that updated (the program's schedule)
    i = start_iter + np.arange(iters)  # 0-based global iteration index
    learn = ((i + 1) % int(settings.get("update_every", 1)) == 0) & \
        ((i + 1) * n_env >= int(settings.get("warmup_steps", 0)))
    losses = [critic, np.asarray(chunk_out.actor_loss, np.float64).reshape(n_runs, -1),
              np.asarray(chunk_out.q, np.float64).reshape(n_runs, -1)]
    lo = edges[:-1]
    for w, (a, b) in enumerate(zip(lo, edges[1:])):
        mask = learn[a:b]
        if not mask.any():
            continue
        step = int(ends[w]) * n_env
        for r in range(n_runs):
            vals = {tag: x[r, a:b][mask] for tag, x in zip(LOSS_TAGS, losses)}
            vals = {tag: v[np.isfinite(v)] for tag, v in vals.items()}  # a diverged run: NaN
            points[r].setdefault(step, {}).update(
                {tag: float(v.mean()) for tag, v in vals.items() if v.size})

    # evaluations (eval.csv rows)
    col = {k: EVAL_FIELDS.index(k) for k in EVAL_TAGS}
    for row in eval_rows:
        r, step = int(row[0]), int(row[2])
        points[r].setdefault(step, {}).update(
            {tag: float(row[col[k]]) for k, tag in EVAL_TAGS.items()})

    return [sorted((s, p) for s, p in pts.items() if after is None or s > after)
            for pts in points]


class _PerRun(Tracker, abc.ABC):
    """A backend that writes each run's points on its own (TensorBoard, W&B)."""

    def __init__(self, where: _Where):
        self.where = where
        self.settings: dict | None = None
        self.runs: list[dict] = []
        self.after: int | None = None

    def start(self, record, *, resume_env_steps=None):
        self.settings = dict(record["settings"])
        self.runs = list(record["runs"])
        self.after = resume_env_steps
        self._open(resume_env_steps)

    def log_chunk(self, env_steps, metric_rows, eval_rows, chunk_out):
        if self.settings is None:
            raise RuntimeError("Tracker.log_chunk before start")
        per_run = chunk_points(self.settings, len(self.runs), env_steps, metric_rows,
                               eval_rows, chunk_out, self.after)
        for r, pts in enumerate(per_run):
            for step, scalars in pts:
                self._write(r, step, scalars)
        self._flush()

    @abc.abstractmethod
    def _open(self, resume_env_steps):
        """Open one series per run (``resume_env_steps``: where a resume continues)."""

    @abc.abstractmethod
    def _write(self, r: int, step: int, scalars: dict) -> None:
        """Log run ``r``'s ``scalars`` at env step ``step``."""

    def _flush(self) -> None:
        pass


# =========================================================================== TensorBoard

class TensorBoardTracker(_PerRun):
    """tensorboardX event files, one directory per run (``DIR/tb/<run>``)."""

    def __init__(self, where: _Where):
        super().__init__(where)
        self.writers: list = []

    def _open(self, resume_env_steps):
        import logging

        from tensorboardX import SummaryWriter
        from tensorboardX.summary import hparams as hparams_summary

        # an undefined statistic (no lesion reached: NaN median) is logged as NaN, which
        # TensorBoard draws as a gap; tensorboardX would warn on stderr for every one
        logging.getLogger("tensorboardX.x2num").setLevel(logging.ERROR)

        for run in self.runs:
            logdir = self.where.tb_dir / run_label(run)
            old = logdir.is_dir() and any(p.name.startswith("events.") for p in logdir.iterdir())
            # a resume discards what a killed process logged past its checkpoint; a fresh
            # start into old event files (a retrained DIR) discards them all
            purge = None if not old else 0 if resume_env_steps is None else \
                int(resume_env_steps) + 1
            first = not old or resume_env_steps is None
            # tensorboardX names a file by the second it opened: the suffix keeps a resume
            # within the same second from overwriting, and files in the order written
            w = SummaryWriter(logdir=str(logdir), purge_step=purge, flush_secs=30,
                              filename_suffix=f".{time.time_ns()}")
            if first:  # hparams once per run directory (again after a purge of all)
                exp, ssi, sei = hparams_summary(hparams(self.settings, run),
                                                {EVAL_TAGS["success_rate"]: math.nan,
                                                 EVAL_TAGS["median_ratio_to_min"]: math.nan})
                fw = w._get_file_writer()
                for s in (exp, ssi, sei):
                    fw.add_summary(s)
            self.writers.append(w)

    def _write(self, r, step, scalars):
        w = self.writers[r]
        for tag, v in scalars.items():
            w.add_scalar(tag, v, global_step=step)

    def _flush(self):
        for w in self.writers:
            w.flush()

    def close(self, ok=True):
        for w in self.writers:
            w.close()
        self.writers = []


# =========================================================================== W&B

_NOTED: set = set()


def wandb_mode() -> str | None:
    """``None`` (W&B decides: ``WANDB_MODE`` is set, or credentials are configured), else
    ``"offline"``: with no API key lapjax logs offline instead of prompting for one."""
    if os.environ.get("WANDB_MODE"):
        return None
    if os.environ.get("WANDB_API_KEY") or os.environ.get("WANDB_IDENTITY_TOKEN_FILE"):
        return None
    return None if _netrc_has_wandb() else "offline"


def _netrc_has_wandb() -> bool:
    import netrc
    from urllib.parse import urlparse

    host = urlparse(os.environ.get("WANDB_BASE_URL", "https://api.wandb.ai")).hostname
    path = os.environ.get("NETRC") or os.path.join(os.path.expanduser("~"), ".netrc")
    try:
        return netrc.netrc(path).authenticators(host or "api.wandb.ai") is not None
    except (OSError, netrc.NetrcParseError):
        return False


class WandbTracker(_PerRun):
    """One W&B run per lapjax run (``reinit="create_new"``: all open at once)."""

    def __init__(self, where: _Where):
        super().__init__(where)
        self.wb_runs: list = []

    def _ids(self, resume: bool) -> list[str]:
        import secrets

        path = self.where.run_dir / RECORD_FILE
        saved = {}
        if path.is_file():
            try:
                saved = json.loads(path.read_text())
            except json.JSONDecodeError:
                saved = {}
        ids = saved.get("wandb", {}).get("ids", [])
        if resume and len(ids) == len(self.runs):
            return ids
        ids = [secrets.token_hex(6) for _ in self.runs]
        saved["wandb"] = {"ids": ids}
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(saved, indent=1))
        tmp.replace(path)
        return ids

    def _open(self, resume_env_steps):
        import wandb

        resume = resume_env_steps is not None
        ids = self._ids(resume)
        mode = wandb_mode()
        wdir = Path(os.environ.get("WANDB_DIR") or self.where.root)
        wdir.mkdir(parents=True, exist_ok=True)
        project = os.environ.get("WANDB_PROJECT") or "lapjax"
        settings = wandb.Settings(console="off", silent=True, disable_git=True,
                                  save_code=False, x_disable_stats=True, x_disable_meta=True)
        grid_keys = [k for k, _ in _grid(self.runs[0])] if self.runs else []
        for run, rid in zip(self.runs, ids):
            label = "_".join(f"{k}={_cell(run[k])}" for k in grid_keys) or "seeds"
            config = {**hparams(self.settings, run), "lapjax_run_dir": str(self.where.run_dir)}
            if self.where.prefix:
                config["lapjax_group"] = self.where.prefix
            self.wb_runs.append(wandb.init(
                project=project, dir=str(wdir), id=rid, resume="allow", mode=mode,
                name=f"{self.where.group}/{run_label(run)}", group=self.where.group,
                job_type=label, config=config, reinit="create_new", settings=settings))
        key = (str(wdir), mode)
        if key not in _NOTED:
            _NOTED.add(key)
            how = (f"offline under {wdir / 'wandb'} (no API key configured; upload later with "
                   f"wandb sync {wdir / 'wandb'}/offline-run-*)" if mode == "offline" else
                   f"mode {os.environ.get('WANDB_MODE') or 'online'}")
            print(f"lapjax: W&B: project {project}, group {self.where.group}: "
                  f"{len(self.runs)} run(s), {how}", file=sys.stderr)

    def _write(self, r, step, scalars):
        self.wb_runs[r].log(scalars, step=int(step))

    def close(self, ok=True):
        for run in self.wb_runs:
            run.finish(exit_code=0 if ok else 1)
        self.wb_runs = []


# =========================================================================== reading back

def _events(logdir):
    """``(run, Event)`` of every event file under ``logdir``, in file and write order
    (``run`` the file's directory relative to ``logdir``, ``"."`` for its own).  Reads
    the TFRecord framing (length, length CRC, payload, payload CRC) with tensorboardX's
    protobufs: no TensorBoard or TensorFlow needed."""
    import struct

    from tensorboardX.proto.event_pb2 import Event

    root = Path(logdir)
    for f in sorted(root.rglob("events.out.tfevents.*")):
        run = str(f.parent.relative_to(root)) if f.parent != root else "."
        data = f.read_bytes()
        pos = 0
        while pos + 12 <= len(data):
            (n,) = struct.unpack("<Q", data[pos:pos + 8])
            ev = Event()
            ev.ParseFromString(data[pos + 12:pos + 12 + n])
            pos += 12 + n + 4
            yield run, ev


def read_scalars(logdir) -> dict[str, dict[str, list[tuple[int, float]]]]:
    """Every scalar of a TensorBoard log directory, ``{run: {tag: [(step, value), ...]}}``
    in file and write order, with TensorBoard's purge rule applied (a ``SessionLog.START``
    at step ``s`` discards the run's earlier events at steps ``>= s``)."""
    from tensorboardX.proto.event_pb2 import SessionLog

    out: dict[str, dict[str, list[tuple[int, float]]]] = {}
    for run, ev in _events(logdir):
        tags = out.setdefault(run, {})
        if ev.HasField("session_log") and ev.session_log.status == SessionLog.START:
            for k in tags:
                tags[k] = [(s, v) for s, v in tags[k] if s < ev.step]
        for v in ev.summary.value:
            if v.HasField("simple_value"):
                val = v.simple_value
            elif v.HasField("tensor") and v.tensor.float_val:
                val = v.tensor.float_val[0]
            else:
                continue
            tags.setdefault(v.tag, []).append((int(ev.step), float(val)))
    return out


def read_hparams(logdir) -> dict[str, dict]:
    """``{run: {name: value}}`` of the hparams session-start summaries under ``logdir``."""
    from tensorboardX.proto.plugin_hparams_pb2 import HParamsPluginData

    out: dict[str, dict] = {}
    for run, ev in _events(logdir):
        for v in ev.summary.value:
            if v.tag != "_hparams_/session_start_info":
                continue
            pd = HParamsPluginData()
            pd.ParseFromString(v.metadata.plugin_data.content)
            hp = {}
            for k, val in pd.session_start_info.hparams.items():
                kind = val.WhichOneof("kind")
                hp[k] = getattr(val, kind) if kind else None
            out[run] = hp
    return out
