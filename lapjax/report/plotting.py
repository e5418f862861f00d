"""Figures of a plan (the paper's Figs. 8, 11, 12 in two panels), and small helpers for
learning curves over seeds (used by the notebook studies).  Host-side only."""

from __future__ import annotations

import math

import numpy as np


def plot_plan(params, res, path: str, n_azimuth: int = 720) -> None:
    """Draw a :class:`lapjax.model.planner.Plan`: top view (x–y) and side view (x–z) to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from lapjax.model.planner import candidate_curve, crank_ok

    a_p, b_p, c_p = float(params.a_p), float(params.b_p), float(res.c_p)
    lesion = np.asarray(res.lesion, float)
    inc = np.asarray(res.incision, float)
    base = np.asarray(res.base, float)
    x_c, y_c, a_c, b_c = (float(v) for v in np.asarray(res.ellipse))
    lm = float(res.l_max)
    theta, pts, in_range = (np.asarray(v) for v in candidate_curve(params, res.lesion, n_azimuth))
    ground = np.linalg.norm(pts[:, :2] - base[:2], axis=1)
    adm = in_range & np.asarray(crank_ok(params.a2, params.a3, params.a4, ground))
    t = np.linspace(0, 2 * np.pi, 400)

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(13, 6))
    # --- top view
    ax.plot(a_p * np.cos(t), b_p * np.sin(t), "k-", lw=1.5, label="abdomen footprint")
    ax.plot(pts[:, 0], pts[:, 1], "-", color="tab:blue", lw=1, label="candidate curve (projection)")
    ax.plot(x_c + a_c * np.cos(t), y_c + b_c * np.sin(t), "--", color="tab:orange", lw=1, label="fitted ellipse (m1–m4)")
    m = np.asarray(res.fit_points)
    ax.plot(m[:4, 0], m[:4, 1], "o", color="tab:orange", ms=5)
    if bool(res.verify_ok):
        ax.plot(m[4:, 0], m[4:, 1], "s", mfc="none", color="tab:orange", ms=7, label="m5, m6 (verification)")
    ra, rb = a_c + lm, b_c + lm
    gx, gy = x_c + ra * np.cos(t), y_c + rb * np.sin(t)
    keep = gx > float(params.x_min)
    ax.fill(np.where(keep, gx, float(params.x_min)), gy, color="tab:green", alpha=0.12, label="allowable base range")
    ax.axvline(float(params.x_min), color="tab:green", lw=0.8, ls=":")
    ax.plot(base[0] + lm * np.cos(t), base[1] + lm * np.sin(t), ":", color="tab:purple", lw=1, label="reach l_max from base")
    ax.plot(pts[adm, 0], pts[adm, 1], ".", color="tab:red", ms=3, label="admissible arc")
    ax.plot(*base[:2], "^", color="tab:purple", ms=10, label="base P_b")
    ax.plot(*lesion[:2], "*", color="k", ms=12, label="lesion P_l")
    ax.plot(*inc[:2], "o", color="tab:red", ms=9, mec="k", label="incision P_i")
    ax.annotate("", xy=lesion[:2], xytext=inc[:2], arrowprops=dict(arrowstyle="->", color="tab:red"))
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ok = "feasible" if bool(res.feasible) else f"infeasible (reason {int(res.reason)})"
    ax.set_title(f"top view — β = {math.degrees(float(res.beta)):.1f}°, depth {float(res.depth) * 1000:.0f} mm, {ok}")
    ax.legend(fontsize=7, loc="lower left")
    # --- side view through the lesion (plane y = y_l)
    s = max(1e-9, 1 - (lesion[1] / b_p) ** 2)
    ax_x = a_p * math.sqrt(s)
    tt = np.linspace(0, np.pi, 200)
    bx.plot(ax_x * np.cos(tt), c_p * math.sqrt(s) * np.sin(tt), "k-", lw=1.5, label="abdominal wall (y = y_l)")
    bx.axhline(float(params.h), color="gray", lw=0.8, ls="--", label="thickness h")
    k = math.tan(float(params.alpha))
    r = np.linspace(0, 0.25, 2)
    for sgn in (-1, 1):
        bx.plot(lesion[0] + sgn * r, lesion[2] + k * r, ":", color="tab:blue", lw=1)
    bx.plot([], [], ":", color="tab:blue", label=f"cone, α = {math.degrees(float(params.alpha)):.0f}°")
    bx.plot(pts[:, 0], pts[:, 2], "-", color="tab:blue", lw=1, alpha=0.6, label="candidate curve")
    bx.axhline(float(params.z5), color="tab:orange", lw=0.8, ls=":", label="z5 plane")
    bx.plot([inc[0], lesion[0]], [inc[2], lesion[2]], "-", color="tab:red", lw=2, label="laparoscope axis")
    bx.plot(lesion[0], lesion[2], "*", color="k", ms=12)
    bx.plot(inc[0], inc[2], "o", color="tab:red", ms=9, mec="k")
    bx.set_aspect("equal")
    bx.set_xlabel("x (m)")
    bx.set_ylabel("z (m)")
    bx.set_title(f"side view — c_p = {c_p:.3f} m")
    bx.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------- learning curves over seeds


def read_table(path) -> list[dict]:
    """Rows of a CSV file written by lapjax (metrics.csv, results.csv, curves.csv, ...),
    numbers as floats where a column holds numbers (``nan``/``inf`` included)."""
    import csv

    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))

    def num(v):
        try:
            return float(v)
        except (TypeError, ValueError):
            return v

    return [{k: num(v) for k, v in r.items()} for r in rows]


def moving_average(x, window: int) -> np.ndarray:
    """Trailing mean over the last ``window`` values (fewer at the start)."""
    x = np.asarray(x, np.float64)
    if window <= 1 or x.size < 2:
        return x
    c = np.cumsum(np.insert(x, 0, 0.0))
    i = np.arange(1, x.size + 1)
    lo = np.maximum(0, i - window)
    return (c[i] - c[lo]) / (i - lo)


def seed_band(ax, x, per_seed, *, center: str = "mean", label: str | None = None,
              color=None, alpha: float = 0.2, **line_kw):
    """Plot the ``center`` ("mean", "median" or "iqm") over seeds of ``per_seed`` (a list
    of equal-x series, truncated to the shortest) with a band from the minimum to the
    maximum seed; returns the line."""
    from lapjax.report.stats import iqm_along

    n = min(len(s) for s in per_seed)
    y = np.stack([np.asarray(s[:n], np.float64) for s in per_seed])
    x = np.asarray(x[:n])
    mid = {"mean": lambda a: a.mean(0), "median": lambda a: np.median(a, 0),
           "iqm": lambda a: iqm_along(a, axis=0)}[center](y)
    (line,) = ax.plot(x, mid, label=label, color=color, **line_kw)
    if n == 1:  # one point: the band is an error bar
        ax.errorbar(x, mid, yerr=[mid - y.min(0), y.max(0) - mid], color=line.get_color(),
                    capsize=4)
    else:
        ax.fill_between(x, y.min(0), y.max(0), color=line.get_color(), alpha=alpha, lw=0)
    return line


def episode_bins(rows: list[dict], width: int, keys=("total_reward", "steps_to_target", "success"),
                 by=("group", "run")) -> list[dict]:
    """Per-episode rows of ``metrics.csv`` (:func:`read_table`) averaged over bins of
    ``width`` consecutive training episodes of each run, so a study's per-episode curves can
    be committed small.  One row per (``by``…, bin): the bin's first and last episode, its
    episode count, the env steps at its last episode, and the mean of each of ``keys``.
    A run's last bin holds the episodes left over (fewer than ``width``)."""
    if width < 1:
        raise ValueError(f"width: got {width}, allowed >= 1")
    runs: dict[tuple, list[dict]] = {}
    for r in rows:
        runs.setdefault(tuple(r.get(k, "") for k in by), []).append(r)
    out = []
    for ident, eps in sorted(runs.items(), key=lambda kv: tuple(str(v) for v in kv[0])):
        eps = sorted(eps, key=lambda r: r["episode"])
        for start in range(0, len(eps), width):
            b = eps[start:start + width]
            out.append({**dict(zip(by, ident)), "first_episode": int(b[0]["episode"]),
                        "last_episode": int(b[-1]["episode"]), "episodes": len(b),
                        "env_steps": int(b[-1]["env_steps"]),
                        **{k: float(np.mean([float(r[k]) for r in b])) for k in keys}})
    return out
