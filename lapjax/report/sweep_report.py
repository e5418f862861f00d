"""``lapjax sweep report DIR``: which setting of a sweep is better, and with what confidence.

    lapjax sweep report runs/shaping                  # table on stdout, DIR/report/*.png, summary.csv
    lapjax sweep report runs/shaping --json           # the same numbers as one JSON object
    lapjax sweep report runs/shaping --target 0.9 --no-plot

    from lapjax.report.sweep_report import report
    res = report("runs/shaping")                      # dict; inf = censored / not reached

Input is ``DIR/results.csv`` written by ``lapjax sweep``.  Per setting (every setting
column except ``seed_offset``; its runs are its seeds), following Agarwal et al. (2021):
final success and env steps to target as IQMs with stratified-bootstrap 95 % CIs
(:mod:`lapjax.report.stats`; a seed that never reaches the target is censored, ``+inf``,
never dropped), a ranking, and the probability of improvement of every pair.  What is
computed, how, and every output file: docs/SWEEP_REPORT.md.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

import numpy as np

from lapjax import jsonout
from lapjax.report import stats
from lapjax.errors import InputError

RESULTS = "results.csv"
REPORT_DIR = "report"
ID_COLUMNS = ("group", "run", "seed")
METRIC_COLUMNS = ("env_steps", "updates", "success_rate", "median_steps_to_target",
                  "median_ratio_to_min", "total_reward", "final")
NOT_SETTING = {"seed_offset"}  # a setting's seeds may come from several offsets
# optional (a sweep written before they existed lacks them): the env step where a run
# diverged and which loss, empty for a healthy run (lapjax.runs.driver)
DIVERGED_COLUMNS = ("diverged_at", "diverged_loss")
FIGURES = ("success_vs_env_steps.png", "final_success.png", "performance_profile.png")
SUMMARY_FIELDS = ["rank", "setting", "group", "seeds", "final_success_iqm",
                  "final_success_ci_low", "final_success_ci_high", "steps_to_target_iqm",
                  "steps_to_target_ci_low", "steps_to_target_ci_high", "reached",
                  "ratio_to_min_median", "ratio_to_min_seeds", "diverged"]


# ---------------------------------------------------------------------------- reading

def _number(text: str, column: str, line: int, *, nan_ok: bool) -> float:
    try:
        x = float(text)
    except (TypeError, ValueError):
        x = None
    if x is None or (math.isnan(x) and not nan_ok) or math.isinf(x):
        allowed = "a number or nan" if nan_ok else "a finite number"
        raise InputError(f"{RESULTS} line {line}, {column}: got {text!r}, allowed {allowed}")
    return x


def load_results(sweep_dir) -> tuple[list[str], dict[str, list[str]], list[dict]]:
    """Read ``DIR/results.csv`` into runs.

    Returns ``(setting_keys, setting_values, runs)``: the setting columns (the CSV's
    columns that are neither ids nor metrics, minus ``seed_offset`` and any column that
    changes within a run), and one dict per run with ``group``, ``run``, ``seed``,
    ``setting`` (tuple of the setting columns' text) and NumPy arrays sorted by env steps.
    Bad input raises :class:`InputError` naming the file, line and column.
    """
    d = Path(sweep_dir)
    if not d.is_dir():
        what = "a file" if d.exists() else "no such directory"
        raise InputError(f"DIR: got {str(d)!r} ({what}), allowed a directory written by lapjax sweep")
    path = d / RESULTS
    if not path.is_file():
        raise InputError(f"DIR: got {str(d)!r} (no {RESULTS}), allowed a directory written by "
                         "lapjax sweep (a sweep writes results.csv after its first finished group)")
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except (UnicodeDecodeError, csv.Error) as e:
        raise InputError(f"{RESULTS}: got an unreadable file ({e}), allowed a CSV written by lapjax sweep")
    if not rows or not any(c.strip() for c in rows[0]):
        raise InputError(f"{RESULTS}: got an empty file, allowed a header and one row per run and evaluation")
    header = [c.strip() for c in rows[0]]
    missing = [c for c in ID_COLUMNS + METRIC_COLUMNS if c not in header]
    if missing:
        raise InputError(f"{RESULTS}: got no column(s) {', '.join(missing)}, allowed the columns "
                         f"{', '.join(ID_COLUMNS)}, the settings, {', '.join(METRIC_COLUMNS)}")
    if len(set(header)) != len(header):
        dup = sorted({c for c in header if header.count(c) > 1})
        raise InputError(f"{RESULTS}: got column(s) {', '.join(dup)} twice, allowed each column once")
    body = [(i + 2, r) for i, r in enumerate(rows[1:]) if any(c.strip() for c in r)]
    if not body:
        raise InputError(f"{RESULTS}: got a header and no rows, allowed one row per run and "
                         "evaluation: no evaluation yet (the sweep is running, or stopped "
                         "before its first evaluation)")
    col = {c: i for i, c in enumerate(header)}
    candidates = [c for c in header if c not in ID_COLUMNS and c not in METRIC_COLUMNS
                  and c not in NOT_SETTING and c not in DIVERGED_COLUMNS]

    by_run: dict[tuple[str, str], dict] = {}
    for line, r in body:
        if len(r) != len(header):
            raise InputError(f"{RESULTS} line {line}: got {len(r)} fields, allowed {len(header)} (one per column)")
        key = (r[col["group"]].strip(), r[col["run"]].strip())
        seed = r[col["seed"]].strip()
        _number(seed, "seed", line, nan_ok=False)
        run = by_run.setdefault(key, {"group": key[0], "run": key[1], "seed": seed, "rows": [],
                                      "values": {c: set() for c in candidates}, "line": line,
                                      "diverged": None})
        if "diverged_at" in col and r[col["diverged_at"]].strip():
            at = _number(r[col["diverged_at"]], "diverged_at", line, nan_ok=False)
            loss = r[col["diverged_loss"]].strip() if "diverged_loss" in col else ""
            run["diverged"] = {"env_step": at, "loss": loss or "?"}
        if run["seed"] != seed:
            raise InputError(f"{RESULTS} line {line}, seed: got {seed!r} for run {key[1]} of group "
                             f"{key[0]} (line {run['line']} says {run['seed']!r}), allowed one seed per run")
        for c in candidates:
            run["values"][c].add(r[col[c]].strip())
        m = {c: _number(r[col[c]], c, line,
                        nan_ok=c in ("median_steps_to_target", "median_ratio_to_min", "total_reward"))
             for c in METRIC_COLUMNS}
        if not 0.0 <= m["success_rate"] <= 1.0:
            raise InputError(f"{RESULTS} line {line}, success_rate: got {m['success_rate']}, allowed 0 .. 1")
        if m["env_steps"] < 0:
            raise InputError(f"{RESULTS} line {line}, env_steps: got {m['env_steps']}, allowed >= 0")
        if m["final"] not in (0.0, 1.0):
            raise InputError(f"{RESULTS} line {line}, final: got {m['final']}, allowed 0 or 1")
        run["rows"].append(m)

    # a column that changes within a run is a per-evaluation quantity, not a setting
    keys = [c for c in candidates if all(len(run["values"][c]) == 1 for run in by_run.values())]
    runs = []
    for run in by_run.values():
        rows_ = sorted(run["rows"], key=lambda m: m["env_steps"])
        arr = {c: np.array([m[c] for m in rows_], np.float64) for c in METRIC_COLUMNS}
        xs = arr["env_steps"]
        if run["diverged"] is not None:  # censored: success 0 from the step it diverged at
            arr["success_rate"] = np.where(xs >= run["diverged"]["env_step"], 0.0,
                                           arr["success_rate"])
        if np.any(np.diff(xs) == 0):
            raise InputError(f"{RESULTS}: got two rows at the same env_steps for run {run['run']} of "
                             f"group {run['group']}, allowed one row per run and evaluation")
        last = np.flatnonzero(arr["final"] == 1.0)
        if last.size and (last.size > 1 or last[0] != xs.size - 1):
            raise InputError(f"{RESULTS}: got final = 1 before the last evaluation of run {run['run']} "
                             f"of group {run['group']}, allowed final = 1 on its last evaluation")
        runs.append({"group": run["group"], "run": run["run"], "seed": run["seed"],
                     "setting": tuple(next(iter(run["values"][c])) for c in keys),
                     "complete": bool(last.size), "diverged": run["diverged"], **arr})
    values = {c: sorted({r["setting"][i] for r in runs}, key=_natural) for i, c in enumerate(keys)}
    return keys, values, runs


def _value(text: str):
    """CSV text as a number where it is one (``"3"`` -> 3, ``"1e-3"`` -> 0.001), else the text."""
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def _natural(text: str):
    """Sort numbers numerically, then text."""
    try:
        return (0, float(text), "")
    except ValueError:
        return (1, 0.0, text)


# --------------------------------------------------------------------------- statistics

def _setting_stats(runs: list[dict], target: float, n_resamples: int, level: float,
                   seed: int) -> dict:
    final = np.array([r["success_rate"][-1] for r in runs])
    reach = np.array([stats.first_reach(r["env_steps"], r["success_rate"], target) for r in runs])
    ratio = np.array([r["median_ratio_to_min"][-1] for r in runs])
    ok = np.isfinite(ratio)
    ci = dict(n_resamples=n_resamples, level=level, seed=seed)
    return {
        "seeds": len(runs),
        "seed_values": [_value(r["seed"]) for r in runs],
        "final_env_steps": [float(r["env_steps"][-1]) for r in runs],
        "final_success": {"per_seed": final.tolist(), "iqm": stats.iqm(final),
                          "ci": list(stats.scipy_bootstrap_ci(final, **ci))},
        "steps_to_target": {"per_seed": reach.tolist(), "iqm": stats.iqm(reach),
                            "ci": list(stats.scipy_bootstrap_ci(reach, **ci)),
                            "reached": int(np.isfinite(reach).sum())},
        "ratio_to_min": {"median": float(np.median(ratio[ok])) if ok.any() else math.nan,
                         "seeds": int(ok.sum())},
        "diverged": [{"seed": _value(r["seed"]), "run": _value(r["run"]), **r["diverged"]}
                     for r in runs if r["diverged"] is not None],
    }


def _rank_key(s: dict):
    succ = s["final_success"]["iqm"]
    steps = s["steps_to_target"]["iqm"]
    return (-succ if math.isfinite(succ) else math.inf, steps if not math.isnan(steps) else math.inf,
            s["order"])


def report(sweep_dir, target: float = 0.95, *, plot: bool = True, n_resamples: int = 9999,
           level: float = 0.95, seed: int = 0, final_success: dict | None = None) -> dict:
    """Summarise the sweep in ``sweep_dir`` (see the module docstring) and write
    ``DIR/report/summary.csv`` (and, with ``plot``, the three figures).

    Returns a dict: ``target``, ``settings`` (in rank order, each with ``rank``,
    ``label``, ``setting`` (the columns that differ between settings), ``group``,
    ``runs``, ``seeds``, ``final_success``, ``steps_to_target``, ``ratio_to_min``),
    ``fixed`` (setting columns equal in every run), ``files``.  Censored values are
    ``math.inf``; use :func:`lapjax.jsonout.dumps` to write JSON.
    """
    if not isinstance(target, (int, float)) or not 0.0 < float(target) <= 1.0:
        raise InputError(f"--target: got {target!r}, allowed 0 < target <= 1 (a success rate)")
    if int(n_resamples) < 1:
        raise InputError(f"n_resamples: got {n_resamples!r}, allowed >= 1")
    if not 0.0 < float(level) < 1.0:
        raise InputError(f"level: got {level!r}, allowed 0 < level < 1")
    keys, values, runs = load_results(sweep_dir)
    if final_success is not None:  # re-evaluated on one criterion (lapjax.runs.sweep.evaluate_on_default)
        for r in runs:
            if (r["group"], r["run"]) in final_success and r["complete"]:
                r["own_final"] = float(r["success_rate"][-1])
                r["success_rate"] = r["success_rate"].copy()
                r["success_rate"][-1] = final_success[(r["group"], r["run"])]
    varying = [c for c in keys if len(values[c]) > 1]
    fixed = {c: _value(values[c][0]) for c in keys if len(values[c]) == 1}
    groups: dict[tuple, list[dict]] = {}
    for r in runs:
        groups.setdefault(r["setting"], []).append(r)
    settings = []
    for order, (setting, members) in enumerate(groups.items()):
        members.sort(key=lambda r: _natural(r["seed"]))
        seeds = [r["seed"] for r in members]
        dup = sorted({s for s in seeds if seeds.count(s) > 1})
        if dup:
            raise InputError(f"{RESULTS}: got seed {dup[0]} twice in one setting, allowed each seed "
                             "once per setting")
        named = dict(zip(keys, setting))
        label = ", ".join(f"{c}={named[c]}" for c in varying) or "(one setting)"
        shown = {c: _value(named[c]) for c in varying}
        grps = sorted({r["group"] for r in members}, key=_natural)
        s = {"label": label, "setting": shown, "group": ",".join(grps),
             "criterion": _criterion(named),
             "runs": [_value(r["run"]) for r in members], "order": order,
             "incomplete_runs": [r["run"] for r in members if not r["complete"]],
             **_setting_stats(members, float(target), int(n_resamples), float(level), int(seed))}
        s["_curves"] = members
        settings.append(s)
    settings.sort(key=_rank_key)
    for i, s in enumerate(settings):
        s["rank"] = i + 1
    poi = _improvements(settings, int(n_resamples), float(level), int(seed))

    out = Path(sweep_dir) / REPORT_DIR
    if out.exists() and not out.is_dir():
        raise InputError(f"DIR/{REPORT_DIR}: got {str(out)!r} (a file), allowed a directory the report can write")
    try:
        out.mkdir(exist_ok=True)
        files = [str(_write_summary(out / "summary.csv", settings)),
                 str(_write_poi(out / "improvement.csv", poi))]
        if final_success is not None:
            files.append(str(_write_default(out / "default_criterion.csv", runs, final_success)))
        if plot:
            files += [str(p) for p in _plot(out, settings, float(target), level)]
    except OSError as e:
        raise InputError(f"DIR/{REPORT_DIR}: got {e.strerror or e} writing {str(out)!r}, allowed a writable directory")
    for s in settings:
        del s["_curves"], s["order"]
        if s["incomplete_runs"]:
            print(f"warning: setting {s['label']}: run(s) {', '.join(s['incomplete_runs'])} have no final "
                  "evaluation (an unfinished group?); their last evaluation is used", file=sys.stderr)
    return {"sweep_dir": str(sweep_dir), "target": float(target), "level": float(level),
            "n_resamples": int(n_resamples), "bootstrap_seed": int(seed),
            "settings": settings, "varying": varying, "fixed": fixed,
            "probability_of_improvement": poi, "runs": len(runs), "files": files,
            "criterion": "own" if final_success is None else "default",
            "criteria_differ": len({s["criterion"]["label"] for s in settings}) > 1}


def _criterion(named: dict) -> dict:
    """A setting's success test: tolerances, hold steps, joint step and horizon (its own
    columns, else the defaults), with a label and whether it is the default task."""
    from lapjax.train import settings as table

    keys = table.CRITERION_KEYS
    v = {k: float(named[k]) if k in named else float(table.value({}, k)) for k in keys}
    d = {k: float(table.value({}, k)) for k in keys}
    label = (f"{1e3 * v['env.tol_fixed_point']:g}/{1e3 * v['env.tol_tip']:g} mm, hold "
             f"{v['env.hold_steps']:g}, {v['env.max_step']:g} rad/step, "
             f"{v['episode_length']:g} steps")
    return {**{k.removeprefix("env."): x for k, x in v.items()}, "label": label,
            "default": v == d}


def _improvements(settings: list[dict], n_resamples: int, level: float, seed: int) -> list[dict]:
    """Every pair (a ranked above b): the probability of improvement of a over b
    (:func:`lapjax.report.stats.probability_of_improvement`, with its stratified-bootstrap
    CI) in final success (higher is better) and in env steps to the target (fewer is
    better; a censored seed is worse than any that reached it, two censored seeds tie)."""
    out = []
    ci = dict(n_resamples=n_resamples, level=level, seed=seed)
    for i, a in enumerate(settings):
        for b in settings[i + 1:]:
            row = {"a": a["label"], "b": b["label"]}
            for key, sign in (("final_success", 1.0), ("steps_to_target", -1.0)):
                x = sign * np.asarray(a[key]["per_seed"], np.float64)
                y = sign * np.asarray(b[key]["per_seed"], np.float64)
                row[key] = {"p": stats.probability_of_improvement(x, y),
                            "ci": list(stats.probability_of_improvement_ci(x, y, **ci)),
                            **_separation(x, y)}
            out.append(row)
    return out


def _separation(x: np.ndarray, y: np.ndarray) -> dict:
    """``separation`` (:func:`lapjax.report.stats.separation`, else None) and
    ``separation_p``: the exact two-sided rank test's p of a complete separation
    (:func:`lapjax.report.stats.rank_test_p`, 2 / C(n + m, n); nan with fewer than two
    seeds on a side), else None."""
    sep, _ = stats.separation(x, y)
    if sep is None:
        return {"separation": None, "separation_p": None}
    return {"separation": sep, "separation_p": stats.rank_test_p(x, y)}


def _write_default(path: Path, runs: list[dict], final_success: dict) -> Path:
    """DIR/report/default_criterion.csv (``--criterion default``): one row per run, its
    final evaluation on its own criterion and re-evaluated on the default task."""
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["group", "run", "seed", "own_success_rate", "default_success_rate"])
        for r in sorted(runs, key=lambda r: (_natural(r["group"]), _natural(r["run"]))):
            key = (r["group"], r["run"])
            if key in final_success and r["complete"]:
                w.writerow([r["group"], r["run"], r["seed"], repr(float(r["own_final"])),
                            repr(float(final_success[key]))])
    return path


def _write_poi(path: Path, poi: list[dict]) -> Path:
    """DIR/report/improvement.csv: one row per pair of settings."""
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["a", "b", "final_success_p", "final_success_ci_low", "final_success_ci_high",
                    "steps_to_target_p", "steps_to_target_ci_low", "steps_to_target_ci_high",
                    "final_success_separation", "steps_to_target_separation"])
        for r in poi:
            fs, st = r["final_success"], r["steps_to_target"]
            w.writerow([r["a"], r["b"]] + [repr(float(v)) for v in
                                          (fs["p"], *fs["ci"], st["p"], *st["ci"])]
                       + [fs.get("separation") or "", st.get("separation") or ""])
    return path


# ------------------------------------------------------------------------------ output

def _write_summary(path: Path, settings: list[dict]) -> Path:
    varying = list(settings[0]["setting"]) if settings else []
    # a setting column named like a summary column (e.g. "seeds") is written as setting.<name>
    name = {c: f"setting.{c}" if c in SUMMARY_FIELDS else c for c in varying}
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=SUMMARY_FIELDS[:2] + [name[c] for c in varying]
                           + SUMMARY_FIELDS[2:])
        w.writeheader()
        for s in settings:
            fs, st = s["final_success"], s["steps_to_target"]
            w.writerow({"rank": s["rank"], "setting": s["label"],
                        **{name[c]: v for c, v in s["setting"].items()}, "group": s["group"],
                        "seeds": s["seeds"], "final_success_iqm": fs["iqm"],
                        "final_success_ci_low": fs["ci"][0], "final_success_ci_high": fs["ci"][1],
                        "steps_to_target_iqm": st["iqm"], "steps_to_target_ci_low": st["ci"][0],
                        "steps_to_target_ci_high": st["ci"][1], "reached": st["reached"],
                        "ratio_to_min_median": s["ratio_to_min"]["median"],
                        "ratio_to_min_seeds": s["ratio_to_min"]["seeds"],
                        "diverged": len(s["diverged"])})
    return path


def _fmt_pct(x: float) -> str:
    return "-" if math.isnan(x) else f"{100 * x:.1f}"


def _fmt_steps(x: float) -> str:
    if math.isnan(x):
        return "-"
    if math.isinf(x):
        return "inf"
    return f"{x / 1e3:.1f}k" if x < 1e6 else f"{x / 1e6:.2f}M"


def format_table(res: dict) -> str:
    """The report as a plain-text table (one line per setting, rank order)."""
    pct = round(100 * res["level"])
    show = res.get("criteria_differ") or any(not s["criterion"]["default"] for s in res["settings"])
    rows = [("rank", "setting", "seeds", f"final success % IQM [{pct}% CI]",
             f"env steps to {100 * res['target']:g}% IQM [{pct}% CI]", "reached", "ratio to IK min")
            + (("success criterion",) if show else ())]
    for s in res["settings"]:
        fs, st, ra = s["final_success"], s["steps_to_target"], s["ratio_to_min"]
        crit = ((s["criterion"]["label"] if res.get("criterion") != "default"
                 else "default task (re-evaluated)"),) if show else ()
        rows.append((str(s["rank"]), s["label"], str(s["seeds"]),
                     f"{_fmt_pct(fs['iqm'])} [{_fmt_pct(fs['ci'][0])}, {_fmt_pct(fs['ci'][1])}]",
                     ("not reached" if math.isinf(st["iqm"]) else _fmt_steps(st["iqm"]))
                     + f" [{_fmt_steps(st['ci'][0])}, {_fmt_steps(st['ci'][1])}]",
                     f"{st['reached']}/{s['seeds']}",
                     "-" if math.isnan(ra["median"]) else f"{ra['median']:.2f} ({ra['seeds']})")
                    + crit)
    width = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) if i == 1 else c.rjust(w) for i, (c, w) in enumerate(zip(r, width))).rstrip()
             for r in rows]
    head = [f"{res['runs']} runs, {len(res['settings'])} setting(s); IQM over seeds, stratified-bootstrap "
            f"{pct}% CIs ({res['n_resamples']} resamples); a seed that never reached the target counts as inf"]
    if res.get("criterion") == "default":
        head.append("final success re-evaluated from the final checkpoints on the default task "
                    "(5/5 mm, hold 1, 0.05 rad/step, 600 steps); env steps to target stay on each "
                    "setting's own criterion")
    elif res.get("criteria_differ"):
        head.append("warning: the settings are evaluated on different success criteria (column "
                    "'success criterion'): their success rates are different tests; "
                    "--criterion default re-evaluates every run on the default task")
    if res["fixed"]:
        head.append(f"{len(res['fixed'])} setting columns are equal in every run (JSON: 'fixed'); "
                    f"settings differ in: {', '.join(res['varying']) or 'nothing'}")
    tail = [f"diverged: {s['label']}, seed {d['seed']} (run {d['run']}, group {s['group']}) at "
            f"env step {d['env_step']:.0f} ({d['loss']}): counted as success 0 from there"
            for s in res["settings"] for d in s.get("diverged", [])]
    return "\n".join(head + lines + tail + _format_poi(res))


def _format_poi(res: dict, most: int = 8) -> list[str]:
    """Lines of the pairwise probabilities of improvement (up to ``most`` settings)."""
    poi = res.get("probability_of_improvement") or []
    if not poi or len(res["settings"]) > most:
        return [f"probability of improvement: {len(poi)} pairs in the JSON and "
                "report/improvement.csv"] if poi else []
    pct = round(100 * res["level"])
    lines = [f"probability of improvement P(a better than b) [{pct}% CI]; separated when the "
             "CI excludes 0.5:"]
    for r in poi:
        parts = []
        for key, name in (("final_success", "final success"), ("steps_to_target", "env steps")):
            p, (lo, hi) = r[key]["p"], r[key]["ci"]
            sep = "" if (math.isnan(lo) or lo <= 0.5 <= hi) else " *"
            if r[key].get("separation"):  # complete: the interval [1, 1] / [0, 0] says nothing
                parts.append(f"{name} {p:.2f}: {r[key]['separation']} "
                             f"(exact p {r[key]['separation_p']:.2g}){sep}")
            else:
                parts.append(f"{name} {p:.2f} [{lo:.2f}, {hi:.2f}]{sep}")
        lines.append(f"  {r['a']}  vs  {r['b']}:  " + ";  ".join(parts))
    return lines


def _plot(out: Path, settings: list[dict], target: float, level: float) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def palette(n: int) -> list:
        """n distinguishable colours: tab10 / tab20, a sampled colormap beyond 20."""
        if n <= 10:
            return [plt.cm.tab10(i) for i in range(n)]
        if n <= 20:
            return [plt.cm.tab20(i) for i in range(n)]
        return [plt.cm.turbo(x) for x in np.linspace(0.03, 0.97, n)]

    ranked = sorted(settings, key=lambda s: s["rank"])
    colour = dict(zip((s["label"] for s in ranked), palette(len(ranked))))
    style = {s["label"]: ("-", "--", ":", "-.")[(i // 10) % 4] for i, s in enumerate(ranked)}
    small = 7 if len(settings) > 8 else 9
    paths = []

    # success vs env steps: one panel per group, IQM line and min-max band per setting
    groups = sorted({s["group"] for s in settings}, key=_natural)
    ncol = min(len(groups), 3)
    nrow = math.ceil(len(groups) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.2 * ncol, 3.8 * nrow), squeeze=False)
    for ax, g in zip(axes.flat, groups):
        members = [s for s in settings if s["group"] == g]
        # the columns that name the group (equal within it) title the panel; the rest label lines
        common = [c for c in members[0]["setting"]
                  if len({s["setting"][c] for s in members}) == 1] if len(groups) > 1 else []
        for s, col in zip(members, palette(len(members))):
            line = ", ".join(f"{c}={v}" for c, v in s["setting"].items() if c not in common)
            curves = s["_curves"]
            xs = np.unique(np.concatenate([c["env_steps"] for c in curves]))
            ys = np.full((len(curves), xs.size), np.nan)
            for i, c in enumerate(curves):
                ys[i, np.searchsorted(xs, c["env_steps"])] = c["success_rate"]
            have = ~np.isnan(ys)
            m = np.array([stats.iqm(ys[have[:, j], j]) for j in range(xs.size)])
            lo = np.array([ys[have[:, j], j].min() for j in range(xs.size)])
            hi = np.array([ys[have[:, j], j].max() for j in range(xs.size)])
            ax.plot(xs, 100 * m, marker="o", ms=3, color=col, label=line or s["label"])
            ax.fill_between(xs, 100 * lo, 100 * hi, color=col, alpha=0.2)
        ax.axhline(100 * target, color="grey", ls=":", lw=1)
        ax.set(xlabel="env steps", ylabel="eval success %", ylim=(-2, 102),
               title=", ".join(f"{c}={members[0]['setting'][c]}" for c in common) or
               (f"group {g}" if len(groups) > 1 else ""))
        ax.legend(fontsize=small)
    for ax in list(axes.flat)[len(groups):]:
        ax.set_visible(False)
    fig.suptitle("Evaluation success vs env steps (IQM over seeds; band: min-max over seeds)")
    fig.tight_layout()
    paths.append(out / FIGURES[0])
    fig.savefig(paths[-1], dpi=110, bbox_inches="tight")
    plt.close(fig)

    # final success with CI bars, rank order top to bottom
    fig, ax = plt.subplots(figsize=(9.0, 1.2 + 0.3 * len(ranked)))
    y = np.arange(len(ranked))[::-1]
    for yi, s in zip(y, ranked):
        fs = s["final_success"]
        lo, hi = fs["ci"]
        ax.plot(100 * np.array(fs["per_seed"]), np.full(len(fs["per_seed"]), yi), "x",
                color="grey", ms=4, alpha=0.7)
        if math.isfinite(lo):
            ax.errorbar(100 * fs["iqm"], yi, xerr=[[100 * (fs["iqm"] - lo)], [100 * (hi - fs["iqm"])]],
                        fmt="o", capsize=3, color=colour[s["label"]])
        else:
            ax.plot(100 * fs["iqm"], yi, "o", color=colour[s["label"]])
    ax.set_yticks(y, [s["label"] for s in ranked], fontsize=small)
    ax.axvline(100 * target, color="grey", ls=":", lw=1)
    ax.set(xlabel=f"final eval success %\n(dot: IQM; bar: {round(100 * level)}% stratified-bootstrap CI; "
                  "x: seeds)", xlim=(-2, 102))
    fig.tight_layout()
    paths.append(out / FIGURES[1])
    fig.savefig(paths[-1], dpi=110, bbox_inches="tight")
    plt.close(fig)

    # performance profile
    taus = np.linspace(0.0, 1.0, 201)
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for s in ranked:
        ax.step(taus, stats.performance_profile(s["final_success"]["per_seed"], taus), where="post",
                color=colour[s["label"]], ls=style[s["label"]], label=s["label"])
    ax.set(xlabel="tau (final eval success rate)", ylabel="fraction of runs with success > tau",
           ylim=(-0.02, 1.02), title="Performance profile (final eval success)")
    ax.legend(fontsize=small, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    paths.append(out / FIGURES[2])
    fig.savefig(paths[-1], dpi=110, bbox_inches="tight")
    plt.close(fig)
    return paths


# --------------------------------------------------------------------------------- CLI

def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", metavar="DIR", help="sweep directory written by lapjax sweep (holds results.csv)")
    p.add_argument("--target", type=float, default=0.95,
                   help="success rate whose first reaching is timed (default 0.95)")
    p.add_argument("--json", action="store_true", help="print one JSON object (inf/censored -> null)")
    p.add_argument("--no-plot", action="store_true", help="write summary.csv only, no figures")
    p.add_argument("--criterion", choices=("own", "default"), default="own",
                   help="own: each setting's evaluations as trained (default); default: "
                        "re-evaluate every run's final checkpoint on the default task")


def run(args, final_success: dict | None = None) -> int:
    """``lapjax sweep report``; ``final_success`` (``--criterion default``, computed by the
    caller: :func:`lapjax.runs.sweep.evaluate_on_default`) replaces the final evaluations."""
    res = report(args.dir, target=args.target, plot=not args.no_plot, final_success=final_success)
    if args.json:
        print(jsonout.dumps(res, indent=1))
    else:
        print(format_table(res))
        print("wrote " + ", ".join(res["files"]), file=sys.stderr)
    return 0
