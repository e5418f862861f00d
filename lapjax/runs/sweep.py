"""Sweeps: many trainings from one TOML file, over every device and every host, resumable.

A sweep file names a ``preset``, the number of ``seeds``, fixed overrides ``[set]``, a
``[grid]`` of numeric hyperparameters (one vmapped axis: every grid point x every seed is
a *run* of one compiled program), a ``[zip]`` of numeric keys that vary together (one more
vmapped axis) and ``[static]`` lists of static choices (their Cartesian product is the set
of *groups*, one compiled program each).  A bad key is refused with
:class:`lapjax.errors.InputError` naming it, and every group's resolved setting is
validated before anything is compiled.  :func:`run_sweep` writes ``DIR/sweep.json``,
``DIR/groups/gNNN/`` (each a run directory), ``DIR/results.csv`` and ``DIR/metrics.csv``;
rerunning it into the same DIR resumes.  Runs are laid over every device of every process
(:func:`lapjax.runs.devices.run_mesh`).

The file's rules with an example, the files written, and how a resumed sweep ends exactly
as an uninterrupted one: docs/CONTRACTS.md, "Sweeps"; a tutorial: docs/sweeps.md.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from lapjax import jsonout
from lapjax.train import presets
from lapjax.train import settings as table
from lapjax.train.splits import check_sealed
from lapjax.errors import InputError

SWEEP_FORMAT = 1
TOP_KEYS = ("preset", "seeds", "set", "grid", "zip", "static")

# results.csv: these identify a row, then every setting key (sorted), then RESULT_FIELDS
ID_FIELDS = ["group", "run", "seed"]
RESULT_FIELDS = ["env_steps", "updates", "success_rate", "median_steps_to_target",
                 "median_ratio_to_min", "total_reward", "final", "diverged_at", "diverged_loss"]


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep: ``seeds`` resolved (top level, else ``[set]``, else the preset),
    ``fixed`` the ``[set]`` overrides without ``seeds``, grid values as floats."""

    preset: str
    seeds: int
    fixed: dict = field(default_factory=dict)
    grid: dict = field(default_factory=dict)  # key -> list of numbers (one vmapped axis)
    static: dict = field(default_factory=dict)  # key -> list of static choices (groups)
    zip: dict = field(default_factory=dict)  # key -> list of numbers, all varying together

    @property
    def axes(self) -> dict:
        """Every vmapped key with its values: ``[grid]`` then ``[zip]`` (the zipped keys
        are one axis of the product, :func:`lapjax.train.presets.grid_points`)."""
        return {**self.grid, **self.zip}

    def to_json(self) -> dict:
        out = {"preset": self.preset, "seeds": self.seeds, "set": self.fixed,
               "grid": self.grid, "static": self.static}
        if self.zip:
            out["zip"] = self.zip
        return _jsonable(out)


def _jsonable(x):
    return json.loads(json.dumps(x, sort_keys=True))


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def spec_from_dict(d: dict) -> SweepSpec:
    """A :class:`SweepSpec` from a dict with the TOML file's schema (``preset``,
    ``seeds``, ``set``, ``grid``, ``static``); raises InputError naming the bad key."""
    if not isinstance(d, dict):
        raise InputError(f"sweep: got {type(d).__name__}, allowed a table of {', '.join(TOP_KEYS)}")
    for k in d:
        if k not in TOP_KEYS:
            raise InputError(f"{k}: got an unknown key in a sweep file, allowed preset, seeds, "
                             "[set], [grid], [zip], [static]")
    if "preset" not in d:
        raise InputError(f"preset: got no value, allowed {', '.join(sorted(presets.PRESETS))} "
                         "(the key is required)")
    name = d["preset"]
    if not isinstance(name, str) or name not in presets.PRESETS:
        raise InputError(f"preset: got {name!r}, allowed {', '.join(sorted(presets.PRESETS))}")
    tables = {}
    for t in ("set", "grid", "zip", "static"):
        v = d.get(t, {})
        if not isinstance(v, dict):
            raise InputError(f"{t}: got {v!r}, allowed a table ([{t}] with key = value lines)")
        tables[t] = dict(v)
    for a, b in itertools.combinations(("set", "grid", "zip", "static"), 2):
        both = sorted(set(tables[a]) & set(tables[b]))
        if both:
            raise InputError(f"{both[0]}: got it in both [{a}] and [{b}], allowed one table")
    fixed = tables["set"]
    if "seeds" in d and "seeds" in fixed:
        raise InputError("seeds: got it at the top level and in [set], allowed one of them")
    seeds = d.get("seeds", fixed.pop("seeds", None))
    fixed.pop("seeds", None)
    if seeds is not None and (not isinstance(seeds, int) or isinstance(seeds, bool) or seeds < 1):
        raise InputError(f"seeds: got {seeds!r}, allowed an integer >= 1")
    base = presets.apply_overrides(presets.preset(name), fixed, flag="[set]")
    if seeds is None:
        seeds = base["seeds"]
    known = table.STATIC | table.NUMERIC

    grid, zipped = {}, {}
    for t, out in (("grid", grid), ("zip", zipped)):
        for k, v in tables[t].items():
            if k in table.STATIC:
                raise InputError(f"[{t}] {k}: got a static key, allowed numeric hyperparameters "
                                 "or env.<field> (one vmapped axis); static choices go in [static]")
            if k not in known and not k.startswith("env."):
                raise InputError(f"[{t}] {k}: got an unknown key, allowed "
                                 f"{', '.join(sorted(table.NUMERIC))} or env.<EnvParams field>")
            if not isinstance(v, list) or not v or not all(_is_number(x) for x in v):
                raise InputError(f"[{t}] {k}: got {v!r}, allowed a non-empty list of numbers")
            out[k] = [float(x) for x in v]
    first = len(next(iter(zipped.values()), []))
    for k, v in zipped.items():
        if len(v) != first:
            raise InputError(f"[zip] {k}: got {len(v)} values, allowed as many as every [zip] "
                             f"key ({first}): the [zip] keys vary together, value i of each "
                             "making point i")
    static = {}
    for k, v in tables["static"].items():
        if k in table.NUMERIC or k.startswith("env."):
            raise InputError(f"[static] {k}: got a numeric hyperparameter, allowed static keys; "
                             "numeric values go in [grid] (one vmapped axis, one compile)")
        if k == "seeds":
            raise InputError("[static] seeds: got it in [static], allowed the top-level seeds")
        if k not in known:
            raise InputError(f"[static] {k}: got an unknown key, allowed "
                             f"{', '.join(sorted(table.STATIC - {'seeds'}))}")
        if not isinstance(v, list) or not v:
            raise InputError(f"[static] {k}: got {v!r}, allowed a non-empty list of choices")
        if any(x == y for x, y in itertools.combinations(v, 2)):
            raise InputError(f"[static] {k}: got {v!r}, allowed distinct choices (a repeated "
                             "choice would train the same group twice)")
        static[k] = list(v)
    spec = SweepSpec(preset=name, seeds=int(seeds), fixed=fixed, grid=grid, static=static,
                     zip=zipped)
    groups(spec)  # every group (and every grid value) validated now, before any compile
    return spec


def load(path) -> SweepSpec:
    """Read and validate a sweep file (TOML); raises InputError naming the key."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"FILE: got {str(path)!r}, allowed a TOML file (it is a directory)")
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"FILE: got {str(path)!r}, allowed an existing TOML file (no such "
                         "file)") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"FILE: got {str(path)!r}, allowed a readable UTF-8 TOML file "
                         f"({e})") from None
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"FILE: got {str(path)!r}, allowed a TOML file (not valid TOML: "
                         f"{e})") from None
    return spec_from_dict(data)


def group_choices(spec: SweepSpec) -> list[dict]:
    """The ``[static]`` choice of every group, in product order (``[{}]``: one group)."""
    return presets.grid_points(spec.static)


def groups(spec: SweepSpec) -> list[dict]:
    """Every group's resolved, validated setting (preset, ``[set]``, seeds, its
    ``[static]`` choice); group ``i`` is ``DIR/groups/g{i:03d}``.  The ``[grid]`` is
    shared by all groups (``spec.axes``)."""
    base = presets.apply_overrides(presets.preset(spec.preset), spec.fixed, flag="[set]")
    base = presets.apply_overrides(base, {"seeds": spec.seeds}, flag="seeds")
    out = []
    for choice in group_choices(spec):
        s = presets.apply_overrides(base, choice, flag="[static]")
        table.check_agent_keys(spec.axes, table.value(s, "agent"), "[grid]")
        table.validate({**s, **spec.axes})  # every grid value against this group
        check_sealed(table.value(s, "seed_offset"), table.value(s, "seeds"),
                     table.value(s, "lesion_seed"), "[set] seed_offset/lesion_seed")
        out.append(s)
    return out


def group_name(i: int) -> str:
    return f"g{i:03d}"


def n_runs(spec: SweepSpec) -> int:
    """Runs per group: grid points x seeds."""
    return len(presets.grid_points(spec.axes, list(spec.zip))) * spec.seeds


# =========================================================================== results files

def cell(v) -> str:
    """A setting value as a results.csv cell: tuples ``128x128``, booleans ``true`` /
    ``false``, floats their shortest round-trip repr."""
    from lapjax.runs.rundir import fmt

    if isinstance(v, (list, tuple)):
        return "x".join(str(x) for x in v)
    if isinstance(v, bool):
        return "true" if v else "false"
    return fmt(v)


def setting_keys(spec: SweepSpec) -> list[str]:
    """The setting columns of results.csv: every key of a group's setting and of the
    grid, sorted."""
    keys = set(spec.axes)
    for s in groups(spec):
        keys |= set(s)
    return sorted(keys)


def results_header(spec: SweepSpec) -> list[str]:
    return ID_FIELDS + setting_keys(spec) + RESULT_FIELDS


def _group_results(spec: SweepSpec, settings: dict, name: str, gdir: Path,
                   keys: list[str]) -> list[list[str]]:
    """results.csv rows of a finished group, from its run.json and eval.csv."""
    from lapjax.train.program import updates_at

    runs = json.loads((gdir / "run.json").read_text())["runs"]
    done = json.loads((gdir / "summary.json").read_text())["runs"]
    # diverged_at: env step where the run diverged (empty: never; lapjax.runs.driver)
    div = [(cell(d["diverged_at"]) if d.get("diverged_at") is not None else "",
            d.get("diverged_loss") or "") for d in done]
    rows = []
    with open(gdir / "eval.csv", newline="") as fh:
        for ev in csv.DictReader(fh):
            run = runs[int(ev["run"])]
            vals = {**settings, **{k: run[k] for k in spec.axes}}
            env_steps = int(ev["env_steps"])
            rows.append([name, ev["run"], ev["seed"]] + [cell(vals[k]) for k in keys] + [
                ev["env_steps"], str(updates_at(settings, env_steps)), ev["success_rate"],
                ev["median_steps_to_target"], ev["median_ratio_to_min"],
                ev["mean_total_reward"], ev["final"], *div[int(ev["run"])]])
    return rows


def _group_metrics(name: str, gdir: Path) -> list[str]:
    with open(gdir / "metrics.csv", newline="") as fh:
        lines = fh.read().splitlines(keepends=True)
    return [f"{name},{line}" for line in lines[1:]]


def _write_header(path: Path, header: list[str]) -> None:
    from lapjax.runs.rundir import CSV_NEWLINE

    path.write_text(",".join(header) + CSV_NEWLINE, newline="")


def _append_group(out: Path, spec: SweepSpec, settings: dict, i: int, keys: list[str]) -> None:
    from lapjax.runs.rundir import CSV_NEWLINE

    name = group_name(i)
    gdir = out / "groups" / name
    with open(out / "results.csv", "a", newline="") as fh:
        csv.writer(fh, lineterminator=CSV_NEWLINE).writerows(
            _group_results(spec, settings, name, gdir, keys))
    with open(out / "metrics.csv", "a", newline="") as fh:
        fh.write("".join(_group_metrics(name, gdir)))


# =========================================================================== running

def _group_done(gdir: Path) -> bool:
    return (gdir / "summary.json").is_file()


def _group_started(gdir: Path) -> bool:
    d = gdir / "checkpoints"
    return d.is_dir() and any(p.name.isdigit() for p in d.iterdir())


def _decide(gdir: Path) -> int:
    """0 fresh, 1 resume, 2 done -- decided by process 0 and sent to every process."""
    import jax

    state = 2 if _group_done(gdir) else 1 if _group_started(gdir) else 0
    if jax.process_count() > 1:
        import numpy as np
        from jax.experimental import multihost_utils

        state = int(np.asarray(multihost_utils.broadcast_one_to_all(np.int32(state))))
    return state


def _check_record(out: Path, record: dict) -> None:
    p = out / "sweep.json"
    if not p.is_file():
        return
    try:
        saved = json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise InputError(f"--out: got {str(out)!r}, allowed a sweep directory with a readable "
                         f"sweep.json ({p} is corrupt: {e}; use a new --out)") from None
    if saved != record:
        a, b = saved.get("spec", {}), record["spec"]
        diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k)) or ["format"]
        raise InputError(f"--out: got {str(out)!r}, allowed a new directory or one holding "
                         f"this sweep (it holds another sweep, differs in: {', '.join(diff)}; "
                         "rerun the same sweep file to resume it, or use a new --out)")


def _sweep_record(spec: SweepSpec, settings: list, choices: list) -> dict:
    """The content of sweep.json: the spec and every group's static choice and setting."""
    return _jsonable({"format": SWEEP_FORMAT, "spec": spec.to_json(), "groups": [
        {"name": group_name(i), "static": c, "settings": s}
        for i, (c, s) in enumerate(zip(choices, settings))]})


def _start_files(out: Path, spec: SweepSpec, record: dict, settings: list, done: list,
                 keys: list[str]) -> None:
    """Write sweep.json and results.csv / metrics.csv, refilled from the finished groups."""
    tmp = out / "sweep.json.tmp"  # atomic: other processes may be reading it
    tmp.write_text(jsonout.dumps(record, indent=1, sort_keys=True))
    tmp.replace(out / "sweep.json")
    _write_header(out / "results.csv", results_header(spec))
    _write_header(out / "metrics.csv", ["group"] + _metric_fields())
    for i, s in enumerate(settings):  # rebuilt from the finished groups, in order
        if done[i]:
            _append_group(out, spec, s, i, keys)


def _train_group(spec: SweepSpec, settings: dict, name: str, gdir: Path, out: Path,
                 how: int, left: int | None, *, writer: bool, log, mesh, on_chunk, bar,
                 fail_on_diverge: bool):
    """Train one group (``how`` 1: resume it) with run_training; returns its summary
    (falsy: stopped after ``left`` chunks).  An interruption closes ``bar`` and is
    re-raised with how to continue the sweep."""
    from lapjax.runs import driver, tracking

    tracker = tracking.make(log, gdir, root=out, prefix=name) if writer else None
    try:
        return driver.run_training(settings, spec.axes, gdir, resume=how == 1, zipped=list(spec.zip),
                                   progress=False, max_chunks=left, mesh=mesh,
                                   on_chunk=on_chunk, tracker=tracker,
                                   fail_on_diverge=fail_on_diverge)
    except driver.Interrupted as e:
        bar.close()
        raise driver.Interrupted(
            f"interrupted in group {name} after its last checkpoint; rerun the "
            f"same lapjax sweep command (--out {out}) to continue: finished "
            "groups are skipped", e.exit_code) from None


def _run_groups(spec: SweepSpec, out: Path, record: dict, settings: list, choices: list,
                writer: bool, *, progress: bool, mesh, max_chunks: int | None, log,
                fail_on_diverge: bool) -> dict:
    """Train the unfinished groups in order, process 0 writing the files; returns
    run_sweep's summary."""
    from lapjax.runs.progress import Progress
    from lapjax.train.program import budget

    keys = setting_keys(spec)
    R = n_runs(spec)
    steps = [budget(s).env_steps * R for s in settings]
    done = [_group_done(out / "groups" / group_name(i)) for i in range(len(settings))]
    if writer:
        _start_files(out, spec, record, settings, done, keys)

    bar = Progress(sum(steps), sum(x for x, d in zip(steps, done) if d),
                   f"sweep {sum(done)}/{len(settings)} groups", progress and writer)
    chunks = [0]

    def on_chunk(info):
        chunks[0] += 1
        bar.chunk(info)

    per = []
    finished = True
    for i, s in enumerate(settings):
        name = group_name(i)
        gdir = out / "groups" / name
        how = _decide(gdir)
        entry = {"name": name, "static": choices[i], "skipped": how == 2}
        if how != 2:
            left = None if max_chunks is None else max_chunks - chunks[0]
            if left is not None and left <= 0:
                finished = False
                break
            summary = _train_group(spec, s, name, gdir, out, how, left, writer=writer,
                                   log=log, mesh=mesh, on_chunk=on_chunk, bar=bar,
                                   fail_on_diverge=fail_on_diverge)
            if not summary:
                finished = False
                break
            if writer:
                _append_group(out, spec, s, i, keys)
            bar.describe(f"sweep {i + 1}/{len(settings)} groups")
        else:
            with open(gdir / "summary.json") as fh:
                summary = json.load(fh)
        rate = summary["mean"].get("success_rate")  # null in the file: undefined
        entry["success_rate"] = math.nan if rate is None else rate
        per.append(entry)
    bar.close()
    return {"n_groups": len(settings), "n_runs": R, "done": finished, "groups": per,
            "results": str(out / "results.csv")}


def run_sweep(spec: SweepSpec, out_dir, *, progress: bool = True, mesh=None,
              max_chunks: int | None = None, log=None, fail_on_diverge: bool = False) -> dict:
    """Train every group of ``spec`` into ``out_dir`` (resuming whatever is there) and
    write results.csv / metrics.csv; returns a summary: ``n_groups``, ``n_runs`` (per
    group), ``done`` (all groups finished), and per group its ``name``, ``static`` choice,
    whether it was ``skipped`` (finished earlier) and its mean final ``success_rate``.

    Every process of a multi-process run (:func:`lapjax.runs.devices.distributed_init`) calls
    this with the same arguments; process 0 writes the sweep's files.  ``mesh`` (default
    every device) is passed to :func:`lapjax.runs.driver.run_training`; ``max_chunks`` stops
    after that many chunks in this call, over all groups (tests: a killed sweep).
    ``log``: ``--log`` backend names (:mod:`lapjax.runs.tracking`): every run of every group
    trained in this call is tracked, TensorBoard under ``DIR/tb/gNNN/``, one W&B run per
    lapjax run grouped by sweep and group.
    A run that diverges is frozen and recorded (``diverged_at``, ``diverged_loss`` in
    results.csv), the others go on; ``fail_on_diverge`` stops the sweep instead
    (:func:`lapjax.runs.driver.run_training`).
    """
    import jax

    from lapjax.runs import runlock, tracking

    log = tracking.check(log)  # a missing package: refused before anything runs
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out: got {str(out)!r}, allowed a directory (it is a file)")
    settings = groups(spec)
    choices = group_choices(spec)
    record = _sweep_record(spec, settings, choices)
    writer = jax.process_index() == 0
    lock = None
    if writer:
        out.mkdir(parents=True, exist_ok=True)
        lock = runlock.acquire(out)
    try:
        _check_record(out, record)
        return _run_groups(spec, out, record, settings, choices, writer, progress=progress,
                           mesh=mesh, max_chunks=max_chunks, log=log,
                           fail_on_diverge=fail_on_diverge)
    finally:
        if lock is not None:
            lock.release()


def _metric_fields() -> list[str]:
    from lapjax.runs.rundir import METRIC_FIELDS

    return list(METRIC_FIELDS)


def evaluate_on_default(sweep_dir) -> dict:
    """``{(group, run): success rate}``: every finished group's final checkpoint evaluated
    on the default task (``settings.CRITERION_KEYS`` at their defaults: 5 mm / 5 mm,
    hold 1, 0.05 rad per step, 600 steps), on each group's own evaluation lesion set, so
    settings that trained on other success criteria are compared on one test."""
    import jax
    import jax.numpy as jnp

    from lapjax.runs.rundir import load_run
    from lapjax.train.evaluation import eval_keys, summarize_eval
    from lapjax.train.program import policy_params

    out = {}
    for gdir in sorted((Path(sweep_dir) / "groups").iterdir()):
        if not (gdir / "summary.json").is_file():
            continue  # unfinished: reported from its own evaluations
        settings, runs, env, prog, hp, state = load_run(gdir)
        fields = {k[4:]: table.value({}, k) for k in table.CRITERION_KEYS if k.startswith("env.")}
        env_p = hp.env.replace(**{f: jnp.full_like(getattr(hp.env, f), v)
                                  for f, v in fields.items()})
        keys = eval_keys(settings["lesion_seed"], settings["eval_n"])
        ev = prog.evaluate(policy_params(state, settings), hp.replace(env=env_p), keys,
                           int(table.value({}, "episode_length")))
        ev = jax.device_get(ev)
        for r in range(len(runs)):
            one = jax.tree.map(lambda x: x[r], ev)
            out[(gdir.name, str(r))] = summarize_eval(one)["success_rate"]
    return out
