"""The agents' first measurement (docs/results/agents.md) from finished sweep directories.

    python benchmarks/agents_table.py runs/agents_td3_sac runs/agents_crossq

One row per group: the agent and its update-to-data ratio, evaluation success at 10k /
20k / 30k env steps (median over seeds, min-max, seeds at >= 95 %), gradient updates,
the program's wall seconds (all seeds together, compile and evaluations included) and
updates per second of that wall time.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path
from statistics import median

AT = (10_000, 20_000, 30_000)


def rows_of(sweep_dir: Path) -> list[dict]:
    out = []
    for g in sorted((sweep_dir / "groups").iterdir()):
        if not (g / "run.json").exists():
            continue  # not started
        settings = json.loads((g / "run.json").read_text())["settings"]
        done = (g / "summary.json").exists()  # an unfinished group: its evaluations so far
        with open(g / "eval.csv", newline="") as fh:
            ev = list(csv.DictReader(fh))
        steps = sorted({int(r["env_steps"]) for r in ev})
        cells = []
        for x in AT:
            before = [s for s in steps if s <= x + 100]  # the evaluation at (or just before) x
            if not before or (not done and x > steps[-1] + 100):
                cells.append(None)
                continue
            v = [float(r["success_rate"]) for r in ev if int(r["env_steps"]) == before[-1]]
            cells.append((median(v), min(v), max(v), sum(s >= 0.95 for s in v), len(v)))
        row = {"agent": settings.get("agent", "ddpg"),
               "utd": settings["updates_per_iter"] / settings["num_envs"], "cells": cells,
               "updates": None, "wall_s": None, "updates_per_s": None}
        if done:
            summary = json.loads((g / "summary.json").read_text())
            row["updates"] = sum(r["updates"] for r in summary["runs"])
            row["wall_s"] = summary["runs"][0]["wall_s"]
            row["updates_per_s"] = row["updates"] / row["wall_s"]
        out.append(row)
    return out


def table(rows: list[dict]) -> str:
    head = ("| agent | update-to-data | " + " | ".join(f"success at {x // 1000}k: median "
                                                      "[min, max] (seeds ≥ 95 %)" for x in AT)
            + " | updates (all seeds) | wall s | updates/s |")
    lines = [head, "|---|---:|" + "---|" * len(AT) + "---:|---:|---:|"]
    for r in rows:
        cells = " | ".join("not reached (unfinished)" if c is None else
                           f"{100 * c[0]:.1f} % [{100 * c[1]:.1f}, {100 * c[2]:.1f}] "
                           f"({c[3]}/{c[4]})" for c in r["cells"])
        tail = ("– | – | – (unfinished)" if r["updates"] is None else
                f"{r['updates']:,} | {r['wall_s']:.0f} | {r['updates_per_s']:.0f}")
        lines.append(f"| {r['agent']} | {r['utd']:g} | {cells} | {tail} |")
    return "\n".join(lines)


if __name__ == "__main__":
    print(table([r for d in sys.argv[1:] for r in rows_of(Path(d))]))
