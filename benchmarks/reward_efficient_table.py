"""The reward study with the sample-efficient learner (issue 45): its table and pairwise P.

Reads the sweeps of ``sweeps/reward_efficient_her.toml``, ``sweeps/reward_efficient_dense.toml``
and ``sweeps/reward_efficient_potential_gamma.toml`` (their ``results.csv``; a cell is a
reward x relabelling, and for ``potential`` its shaping discount) and the ``log`` + HER cell,
which is the ``efficient`` preset's validation rows (``docs/results/heldout/curves.csv``,
seeds 100-104: the same settings, seeds and lesions), and prints per reward x relabelling:
the median success over seeds at 10k / 20k / 30k / 50k env steps (the evaluation nearest
to each, within 5 %), env steps to 95 % (median over seeds with its bootstrap CI, censored
seeds kept, and how many reached it), the median path ÷ IK at the end, then the
probability of improvement in final success of every pair (lapjax.report.stats.compare)::

    python benchmarks/reward_efficient_table.py docs/results/reward_efficient/her \
        docs/results/reward_efficient/dense docs/results/reward_efficient/potential_gamma \
        [--heldout docs/results/heldout] [--json]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path

AT = (10_000, 20_000, 30_000, 50_000)
SEEDS = range(100, 105)
HER = {0.0: "none", 0.8: "HER 0.8"}


def cell_key(r: dict) -> tuple:
    """(reward, her_ratio, shaping discount): the discount for ``potential`` only (None
    elsewhere, and where the results have no such column)."""
    g = r.get("env.shaping_gamma") if r["reward"] == "potential" else None
    return (r["reward"], float(r["her_ratio"]), None if g in (None, "") else float(g))


def label(key: tuple) -> str:
    return f"`{key[0]}`" + ("" if key[2] is None else f" γΦ {key[2]:g}")


def load_sweep(d: Path) -> dict:
    """{(reward, her_ratio, shaping discount): {seed: [(env_steps, success, ratio to IK)]}}
    of a sweep."""
    out: dict = {}
    with open(d / "results.csv") as fh:
        for r in csv.DictReader(fh):
            key = cell_key(r)
            out.setdefault(key, {}).setdefault(int(r["seed"]), []).append(
                (float(r["env_steps"]), float(r["success_rate"]),
                 float(r["median_ratio_to_min"] or "nan")))
    return out


def load_heldout(d: Path, method: str = "efficient") -> dict:
    """The ``log`` + HER cell: the validation rows of ``method`` on seeds 100-104."""
    cur: dict = {}
    with open(d / "curves.csv") as fh:
        for r in csv.DictReader(fh):
            if r["method"] == method and int(r["seed"]) in SEEDS:
                cur.setdefault(int(r["seed"]), []).append(
                    (float(r["env_steps"]), float(r["success_rate"]),
                     float(r["median_ratio_to_min"] or "nan")))
    return {("log", 0.8, None): cur} if cur else {}


def at(pts: list, x: float) -> float | None:
    near = min(pts, key=lambda p: abs(p[0] - x))
    return near[1] if abs(near[0] - x) <= 0.05 * x else None


def summary(cells: dict) -> dict:
    """Per cell: success at AT, env steps to 95 %, final ratio to IK, per seed and over seeds."""
    from lapjax.report import stats

    out = {}
    for key, seeds in cells.items():
        pts = {s: sorted(p) for s, p in seeds.items()}
        row = {"seeds": sorted(pts)}
        for x in AT:
            vals = [at(p, x) for p in pts.values()]
            row[f"success_{x}"] = (None if any(v is None for v in vals)
                                   else {"per_seed": vals, "median": stats.median(vals)})
        reach = [stats.first_reach([q[0] for q in p], [q[1] for q in p], 0.95)
                 for p in pts.values()]
        row["to_95"] = stats.summarize_reach(reach)
        ratios = [p[-1][2] for p in pts.values()]
        fin = [r for r in ratios if math.isfinite(r)]
        row["ratio"] = stats.median(fin) if fin else math.nan
        row["final"] = [p[-1][1] for p in pts.values()]
        out[key] = row
    return out


def pairs(table: dict) -> list[dict]:
    from lapjax.report.stats import compare

    keys = sorted(table, key=lambda k: (k[0], k[1], k[2] or 0.0))
    out = []
    for i, a in enumerate(keys):
        for b in keys[i + 1:]:
            out.append({"a": a, "b": b, **compare(table[a]["final"], table[b]["final"])})
    return out


def _k(x) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    return "n.r." if math.isinf(x) else f"{x / 1000:.0f}k"


def markdown(table: dict, prs: list[dict]) -> str:
    from lapjax.report.stats import p_cell

    lines = ["| reward | relabelling | seeds | " + " | ".join(f"success at {_k(x)}" for x in AT)
             + " | env steps to 95 %: median [95 % CI] (reached) | path ÷ IK |",
             "|---|---|---|" + "---|" * len(AT) + "---|---|"]
    order = sorted(table, key=lambda k: -(table[k]["success_50000"] or {"median": -1})["median"])
    for k in order:
        r = table[k]
        cells = ["–" if r[f"success_{x}"] is None else f"{100 * r[f'success_{x}']['median']:.1f} %"
                 for x in AT]
        t = r["to_95"]
        lo, hi = t["median_ci"]
        lines.append(f"| {label(k)} | {HER[k[1]]} | {len(r['seeds'])} | " + " | ".join(cells)
                     + f" | {_k(t['median'])} [{_k(lo)}, {_k(hi)}] ({t['reached']}/{t['seeds']})"
                     f" | {r['ratio']:.2f} |")
    lines += ["", "| A vs B (final success) | P(A > B) [95 % CI] | exact rank-test p | separated |",
              "|---|---|---|---|"]
    for p in prs:
        a, b = (f"{label(p[k])} {HER[p[k][1]]}" for k in ("a", "b"))
        cell = p_cell(p, (a, b))
        rp = "–" if p["rank_p"] != p["rank_p"] else f"{p['rank_p']:.2g}"
        lines.append(f"| {a} vs {b} | {cell} | {rp} | {'yes' if p['separated'] else 'no'} |")
    return "\n".join(lines)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("sweeps", nargs="+", type=Path)
    p.add_argument("--heldout", type=Path, default=Path("docs/results/heldout"))
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    cells: dict = {}
    for d in a.sweeps:
        cells.update(load_sweep(d))
    cells.update(load_heldout(a.heldout))
    table = summary(cells)
    prs = pairs(table)
    if a.json:
        from lapjax import jsonout

        print(jsonout.dumps({"cells": {"|".join(map(str, k)): v for k, v in table.items()},
                             "pairs": [{**q, "a": list(q["a"]), "b": list(q["b"])} for q in prs]},
                            indent=1))
    else:
        print(markdown(table, prs))


if __name__ == "__main__":
    main()
