"""Learning-curve plots of a training run (paper Figs. 14-17 style).

``plot_run(DIR)`` reads ``DIR/metrics.csv`` and ``DIR/eval.csv`` and writes
``DIR/curves.png``: total reward per episode and steps to target per episode (each
seed smoothed by a moving average over ``window`` episodes, then the mean over seeds
with a min-max band, one colour per grid point), and the evaluation success rate
against env steps.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np


def _read_csv(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _smooth(x: np.ndarray, window: int) -> np.ndarray:
    if window <= 1 or len(x) < 2:
        return x
    w = min(window, len(x))
    c = np.cumsum(np.insert(x, 0, 0.0))
    out = np.empty_like(x, dtype=float)
    for i in range(len(x)):
        lo = max(0, i - w + 1)
        out[i] = (c[i + 1] - c[lo]) / (i + 1 - lo)
    return out


def band(series: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean, min, max over seeds at each episode index (up to the shortest series)."""
    n = min(len(s) for s in series)
    a = np.stack([s[:n] for s in series])
    return a.mean(0), a.min(0), a.max(0)


def plot_run(run_dir, out: str | Path | None = None, window: int | None = None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    rows = _read_csv(run_dir / "metrics.csv")
    evals = _read_csv(run_dir / "eval.csv")
    rec = json.loads((run_dir / "run.json").read_text()) if (run_dir / "run.json").exists() else {}
    runs = rec.get("runs", [])
    grid_of = {int(r["run"]): int(r.get("grid", 0)) for r in runs}
    per_run: dict[int, dict[str, list]] = {}
    for row in rows:
        d = per_run.setdefault(int(row["run"]), {"r": [], "s": []})
        d["r"].append(float(row["total_reward"]))
        d["s"].append(float(row["steps_to_target"]))
    n_ep = max((len(d["r"]) for d in per_run.values()), default=0)
    window = window or max(1, n_ep // 50)

    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    groups = sorted({grid_of.get(r, 0) for r in per_run})
    for g in groups:
        members = [r for r in per_run if grid_of.get(r, 0) == g]
        label = ", ".join(f"{k}={v}" for k, v in runs[members[0]].items()
                          if k not in ("run", "grid", "seed")) if runs else ""
        label = label or f"{len(members)} seed(s)"
        for ax, key in ((axes[0], "r"), (axes[1], "s")):
            series = [_smooth(np.asarray(per_run[r][key]), window) for r in members]
            if not series or min(len(s) for s in series) == 0:
                continue
            m, lo, hi = band(series)
            x = np.arange(1, len(m) + 1)
            (line,) = ax.plot(x, m, label=label)
            ax.fill_between(x, lo, hi, alpha=0.25, color=line.get_color())
        ev = [e for e in evals if grid_of.get(int(e["run"]), 0) == g]
        if ev:
            steps = sorted({int(e["env_steps"]) for e in ev})
            vals = [[float(e["success_rate"]) for e in ev if int(e["env_steps"]) == s] for s in steps]
            m = np.array([np.mean(v) for v in vals])
            (line,) = axes[2].plot(steps, m, marker="o", label=label)
            axes[2].fill_between(steps, [min(v) for v in vals], [max(v) for v in vals],
                                 alpha=0.25, color=line.get_color())
    axes[0].set(xlabel="episode", ylabel="total reward per episode",
                title=f"total reward (mean, min-max over seeds; window {window})")
    axes[1].set(xlabel="episode", ylabel="steps to target",
                title="steps to target (step limit when not reached)")
    axes[2].set(xlabel="env steps per seed", ylabel="success rate", ylim=(-0.02, 1.02),
                title="evaluation success (deterministic policy)")
    # env steps from 0, ticks as 400k / 1.2M (a lone evaluation point gave overlapping
    # offset ticks)
    axes[2].set_xlim(left=0, right=max([int(e["env_steps"]) for e in evals] or [1]) * 1.05)
    axes[2].xaxis.set_major_formatter(
        lambda v, _: f"{v / 1e6:g}M" if v >= 1e6 else f"{v / 1e3:g}k" if v else "0")
    for ax in axes:
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    out = Path(out) if out is not None else run_dir / "curves.png"
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
