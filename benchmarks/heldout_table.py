"""The validation (or test) table and figure of ``lapjax bench sample-efficiency`` result directories.

One benchmark invocation runs every method with its own seed count, evaluation interval
and budget (``--seeds-of``, ``--eval-every-of``, ``--budget-of``: a peer may run 5 seeds
where its CPU cost forces it) into one directory; this script writes its ``results.json``
and ``curves.csv`` as the table of docs/benchmarks.md (several directories side by side):

    python benchmarks/heldout_table.py docs/results/heldout --png docs/img/heldout_methods.png

(``docs/results/heldout`` holds the committed results of ``bash benchmarks/heldout.sh``.)

The table: per method, seeds, env steps, updates and run seconds to 90 % and 95 % (median
over seeds, censored seeds kept as "n.r."; how many reached; the seconds of a lapjax
method are its vmapped seeds' together, a brax peer's one seed's), compile seconds, and the
median success over seeds at 20k, 30k, 50k, 100k and 1M env steps (the evaluation nearest to
each, within 5 %; "–" where the method has none there); last, the paper's values read
off its figures. The figure: success vs env steps (log scale), median over seeds with a
min..max band. Below the table: the probability of improvement at every checkpoint of each
method against the best method of another library and against the paper's learner
(success; stratified-bootstrap 95 % CI, or "k of n above all m" where one side's seeds all
beat the other's, and the exact rank test's p; ``--every-pair``: every pair).
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

AT = (20_000, 30_000, 50_000, 100_000, 1_000_000)  # 25k lies between evaluations


def _k(x) -> str:
    """Env steps as the benchmark's table writes them ("n.r." when not reached); from 1M
    on in M, to three digits."""
    from lapjax.bench.sample_efficiency import _fmt_steps

    return f"{x / 1e6:.3g}M" if x is not None and x >= 1e6 else _fmt_steps(x)


def _s(x) -> str:
    return "n.r." if x is None else f"{x:,.0f}"


def load(dirs: list[Path], ledger: Path | None = None) -> tuple[list[dict], dict]:
    """Every directory's rows and curves.  A test-split row must be a finished run of the
    ledger (``ledger``, default docs/results/test_ledger.csv: the same settings hash), else
    SystemExit; it carries ``test_runs``, how often its settings met the test split, and
    ``test_runs_named``, how often its method name did."""
    from lapjax.bench import splits

    rows, curves = [], {}
    for d in dirs:
        rep = json.loads((d / "results.json").read_text())
        for m in rep["methods"]:
            # a row's own protocol where the benchmark wrote one (--seeds-of and the like)
            row = {"protocol": rep["protocol"], **m}
            if row["protocol"].get("split") == "test":
                lines = splits.read(ledger or splits.LEDGER) or []
                h = row.get("settings_hash")
                if not splits.finished(lines, h):
                    raise SystemExit(f"{d}: the test-split row {row['method']!r} (settings "
                                     f"hash {h}) is not a finished run of the ledger "
                                     f"{ledger or splits.LEDGER}; refusing to print it")
                row["test_runs"] = splits.times_run(lines, h)
                row["test_runs_named"] = splits.times_run(lines, method=row["method"])
            rows.append(row)
        with open(d / "curves.csv") as fh:
            for r in csv.DictReader(fh):
                curves.setdefault(r["method"], {}).setdefault(int(r["seed"]), []).append(
                    (float(r["env_steps"]), float(r["success_rate"])))
    return rows, curves


def success_at(cur: dict, x: float) -> float | None:
    """The median over seeds of :func:`per_seed_at`."""
    from lapjax.report.stats import median

    vals = per_seed_at(cur, x)
    return None if vals is None else median(vals)


def per_seed_at(cur: dict, x: float) -> list[float] | None:
    """Each seed's success at the evaluation nearest to ``x`` (within 5 %), else None."""
    vals = []
    for pts in cur.values():
        near = min(pts, key=lambda p: abs(p[0] - x))
        if abs(near[0] - x) > 0.05 * x:
            return None
        vals.append(near[1])
    return vals


def family(method: str) -> str:
    """The library a method comes from: "sb3", "brax" or "lapjax"."""
    from lapjax.bench.sample_efficiency import PEER_VARIANTS, SB3_VARIANTS

    return "sb3" if method in SB3_VARIANTS else "brax" if method in PEER_VARIANTS else "lapjax"


PAPER_METHOD = "paper-d2"  # lapjax's run of the paper's learner (descriptor two)


def needed_pairs(curves: dict, x: float) -> list[tuple[str, str]]:
    """The pairs a reader needs at checkpoint ``x``: each method against the best method
    (highest median success at ``x``) of another family, and against the paper's learner
    where it ran; each pair once."""
    med = {m: success_at(c, x) for m, c in curves.items()}
    med = {m: v for m, v in med.items() if v is not None}
    out: list[tuple[str, str]] = []
    for a in med:
        others = [m for m in med if family(m) != family(a)]
        rivals = [max(others, key=lambda m: med[m])] if others else []
        if PAPER_METHOD in med and a != PAPER_METHOD:
            rivals.append(PAPER_METHOD)
        for b in rivals:
            if (a, b) not in out and (b, a) not in out:
                out.append((a, b))
    return out


def improvements(curves: dict, at=AT, *, every_pair: bool = False) -> list[dict]:
    """Probability of improvement (success, Agarwal et al. 2021) at every checkpoint for
    :func:`needed_pairs` (``every_pair``: all of them), with its stratified-bootstrap 95 %
    CI and the exact rank test (:func:`lapjax.report.stats.compare`)."""
    from lapjax.report.stats import compare

    names, out = list(curves), []
    for x in at:
        pairs = ([(a, b) for i, a in enumerate(names) for b in names[i + 1:]] if every_pair
                 else needed_pairs(curves, x))
        for a, b in pairs:
            va, vb = per_seed_at(curves[a], x), per_seed_at(curves[b], x)
            if va is None or vb is None:
                continue
            out.append({"env_steps": x, "a": a, "b": b, "seeds": (len(va), len(vb)),
                        **compare(va, vb)})
    return out


def improvement_table(rows: list[dict]) -> str:
    from lapjax.report.stats import p_cell

    out = ["| env steps | P(A > B): A vs B | seeds | P [95 % CI] | exact rank-test p | "
           "separated |", "|---|---|---|---|---|---|"]
    for r in rows:
        rp = "–" if r["rank_p"] != r["rank_p"] else f"{r['rank_p']:.2g}"
        cell = p_cell(r, (f"`{r['a']}`", f"`{r['b']}`"))
        out.append(f"| {_k(r['env_steps'])} | `{r['a']}` vs `{r['b']}` | {r['seeds'][0]} / "
                   f"{r['seeds'][1]} | {cell} | {rp} | "
                   f"{'yes' if r['separated'] else 'no'} |")
    return "\n".join(out)


def _timed(row: dict) -> str:
    """What a method's run seconds are the time of: the lapjax methods train their seeds
    vmapped in one program (the time of all of them together), the peers one seed after
    another (the time of one)."""
    from lapjax.bench.sample_efficiency import PEER_METHODS

    return "per seed" if row["method"] in PEER_METHODS else f"{row['seeds']} seeds together"


def _med(row: dict, key: str):
    """A reach statistic's median over seeds (None: not reached; absent in older files)."""
    return row.get(key, {}).get("median")


def table(rows: list[dict], curves: dict) -> str:
    head = ("| method | seeds | env steps to 90 %: median [95 % CI] (reached) | to 95 % "
            "(reached) | updates to 90 % / 95 % | run s to 90 % / 95 % | compile s | "
            + " | ".join(f"success at {_k(x)}" for x in AT) + " | ÷ IK at the end |")
    out = [head, "|" + "---|" * (8 + len(AT))]
    for r in rows:
        e90, e95 = r["env_steps_to_90"], r["env_steps_to_95"]
        ci = e90.get("median_ci") or [None, None]
        succ = [success_at(curves[r["method"]], x) for x in AT]
        # how often these settings met the test split (the goal: once)
        runs = f"; test runs: {r['test_runs']}" if "test_runs" in r else ""
        if r.get("test_runs_named", r.get("test_runs")) != r.get("test_runs"):
            runs += f", {r['test_runs_named']} under this name"
        out.append(
            f"| `{r['method']}` | {r['seeds']} (from {r['protocol'].get('seed_offset', 0)}"
            f"{runs}) | "
            f"{_k(e90['median'])} [{_k(ci[0])}, {_k(ci[1])}] ({e90['reached']}/{e90['seeds']}) | "
            f"{_k(e95['median'])} ({e95['reached']}/{e95['seeds']}) | "
            f"{_s(_med(r, 'updates_to_90'))} / {_s(_med(r, 'updates_to_95'))} | "
            f"{_s(_med(r, 'wall_s_to_90'))} / {_s(_med(r, 'wall_s_to_95'))} ({_timed(r)}) | "
            f"{r['compile_s']:.0f} | "
            + " | ".join("–" if v is None else f"{100 * v:.1f} %" for v in succ)
            + f" | {r['final_median_ratio_to_min']['median']:.2f} |")
    out.append(paper_row())
    return "\n".join(out)


def paper_row() -> str:
    """The paper's reported values (descriptor two; mean over its 10 training sessions)
    as a table row: no success rate, so only its convergence bound in env steps."""
    from lapjax.bench.sample_efficiency import PAPER_REPORTED

    p = PAPER_REPORTED["descriptor two (paper20)"]
    cells = [f"converges after ~{p['episodes_to_converge']} episodes, ≤ "
             f"{_k(p['max_env_steps_to_converge'])} env steps (no success rate reported)"]
    cells += ["–"] * (5 + len(AT))
    return (f"| paper, descriptor two (read off Figs. 14-17; ~"
            f"{p['steps_to_target_converged']:.0f} steps to target in training) | 10 sessions | "
            + " | ".join(cells) + " |")


def plot(curves: dict, png: Path, title: str = "validation seeds, lesion seed 1") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(8, 5))
    pairs = plt.get_cmap("tab20").colors  # 10 hues, each dark then light
    colors = pairs[0::2] + pairs[1::2]  # the dark ones first: 20 methods, no two alike
    for i, (method, cur) in enumerate(curves.items()):
        pts = list(cur.values())
        n = min(len(p) for p in pts)
        x = np.array([p[0] for p in pts[0][:n]])
        y = np.array([[q[1] for q in p[:n]] for p in pts])
        keep = x > 0
        line, = ax.plot(x[keep], np.median(y, 0)[keep], marker="o", ms=3,
                        color=colors[i % len(colors)],
                        ls="--" if method.endswith("-paper") else "-",
                        label=f"{method} ({len(pts)} seeds)")
        ax.fill_between(x[keep], y.min(0)[keep], y.max(0)[keep], color=line.get_color(),
                        alpha=0.15)
    ax.axhline(0.95, color="k", lw=0.8, ls="--")
    ax.set_xscale("log")
    ax.set_xlabel("env steps (summed over parallel envs, warm-up included)")
    ax.set_ylabel("evaluation success (deterministic policy)")
    ax.set_title(f"{title}: median over seeds, band = min..max")
    ax.legend(fontsize=8)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=120)
    plt.close(fig)


def split_history(rows: list[dict]) -> tuple[list[dict], list[dict]]:
    """(current rows, rows of superseded presets: lapjax.bench.sample_efficiency.HISTORY)."""
    from lapjax.bench.sample_efficiency import HISTORY

    return ([r for r in rows if r["method"] not in HISTORY],
            [r for r in rows if r["method"] in HISTORY])


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dirs", nargs="+", type=Path)
    p.add_argument("--png", type=Path, default=None)
    p.add_argument("--ledger", type=Path, default=None,
                   help="the test split's ledger (default docs/results/test_ledger.csv)")
    p.add_argument("--every-pair", action="store_true",
                   help="compare every pair of methods, not only the needed ones")
    a = p.parse_args(argv)
    rows, curves = load(a.dirs, a.ledger)
    current, history = split_history(rows)
    print(table(current, curves))
    print()
    if history:
        print("Superseded presets (history: kept for their results, docs/results/presets.md):")
        print()
        print(table(history, curves).rsplit("\n", 1)[0])  # without the paper's row
        print()
    names = {r["method"] for r in current}  # the pairs of the current methods only
    print(improvement_table(improvements({m: c for m, c in curves.items() if m in names},
                                         every_pair=a.every_pair)))
    if a.png:
        test = any(r["protocol"].get("split") == "test" for r in rows)
        plot(curves, a.png, "test seeds 1000-1009, lesion seed 2" if test else
             "validation seeds, lesion seed 1")
        print(f"-> {a.png}")


if __name__ == "__main__":
    main()
