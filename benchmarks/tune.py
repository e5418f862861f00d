"""The tuning protocol of every benchmark method (lapjax.bench.tuning): plan, run, score.

    python benchmarks/tune.py plan                  # sweeps/tune/<agent>/cN.toml, the plan table
    python benchmarks/tune.py run td3 [--configs 0,1] [--out runs/tune]
    python benchmarks/tune.py score [--out docs/results/tuning/curves] [--write]

``plan`` writes the sweep files of lapjax's agents and ``docs/results/tuning/plan.csv``
(every method's configurations).  ``run`` trains a method's configurations on the
development split (seeds 0-1, lesion seed 0): a lapjax agent's as ``lapjax sweep`` of its
files, a peer's through ``lapjax.bench.sample_efficiency.run_peer``; a finished
configuration is skipped, so a rerun resumes (on another machine too: each finished
configuration's curves go to the committed record
``docs/results/tuning/curves/<method>/cN/curves.json``; ``out`` holds the run
directories).  ``score`` scores every finished configuration by the protocol's rule and
prints the table; with ``--write`` it writes ``docs/results/tuning/scores.csv`` and
``scores.md`` and, for each method whose every configuration has
finished, its winner into ``lapjax/bench/tuned.json`` (the benchmark's ``-tuned`` methods).
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
from pathlib import Path

from lapjax.bench import tuning

ROOT = Path(__file__).parents[1]
SWEEPS = ROOT / "sweeps" / "tune"
RESULTS = ROOT / "docs" / "results" / "tuning"
RECORD = RESULTS / "curves"  # <method>/cN/curves.json of every finished configuration


def plan() -> None:
    """Write every lapjax agent's sweep files and the plan of every method."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    with open(RESULTS / "plan.csv", "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["method", "config", "settings"])
        for m in tuning.SPACES:
            for i, cfg in enumerate(tuning.draw(m)):
                w.writerow([m, i, json.dumps(cfg, sort_keys=True)])
                if m in tuning.LAPJAX_AGENTS:
                    (SWEEPS / m).mkdir(parents=True, exist_ok=True)
                    (SWEEPS / m / f"c{i}.toml").write_text(tuning.sweep_text(m, i, cfg))
    print(f"-> {SWEEPS}/<agent>/cN.toml, {RESULTS / 'plan.csv'}")


def _config_dir(out: Path, method: str, i: int) -> Path:
    return out / method / f"c{i}"


def _check_settings(path: Path, cfg: dict) -> dict:
    """A finished configuration's result, refused unless it ran today's draw of it."""
    res = json.loads(path.read_text())
    if res.get("settings") != cfg:
        raise SystemExit(f"{path}: ran {res.get('settings')}, but the protocol's configuration "
                         f"is now {cfg}; move the old results away")
    return res


def run(method: str, configs: list[int], out: Path, record: Path = RECORD) -> None:
    """Train ``method``'s configurations ``configs`` (run directories under ``out``), each
    skipped where ``record`` already holds its curves."""
    from lapjax import jsonout
    from lapjax.bench import sample_efficiency as se

    budget, every = tuning.BUDGET[tuning.kind(method)]
    cfgs = tuning.draw(method)
    for i in configs:
        d, rec = _config_dir(out, method, i), _config_dir(record, method, i) / "curves.json"
        if rec.exists():
            _check_settings(rec, cfgs[i])
            print(f"{method} c{i}: finished earlier ({rec})", file=sys.stderr)
            continue
        d.mkdir(parents=True, exist_ok=True)
        if method in tuning.LAPJAX_AGENTS:
            sweep = SWEEPS / method / f"c{i}.toml"
            subprocess.run([sys.executable, "-m", "lapjax.cli", "sweep", str(sweep),
                            "--out", str(d / "sweep")], check=True)
            curves: dict = {}
            with open(d / "sweep" / "results.csv") as fh:
                for r in csv.DictReader(fh):
                    curves.setdefault(int(r["seed"]), []).append(
                        (float(r["env_steps"]), float(r["success_rate"])))
            res = {"method": method, "config": i, "settings": cfgs[i], "curves": curves}
        else:
            base = tuning.PEER_BASE[method]
            r = se.run_peer(base, seeds=tuning.TUNE_SEEDS, eval_every=every, eval_n=1000,
                            lesion_seed=tuning.TUNE_LESION_SEED, total_steps=budget,
                            smoke=False, seed_offset=0,
                            log=lambda m: print(m, file=sys.stderr),
                            overrides=tuning.overrides(method, cfgs[i]))
            curves = {s: [(p["env_steps"], p["success_rate"]) for p in c]
                      for s, c in r["curves"].items()}
            res = {"method": method, "config": i, "settings": cfgs[i], "curves": curves,
                   "peer_settings": r["settings"], "wall_s": {
                       s: c[-1]["wall_s"] for s, c in r["curves"].items()}}
        rec.parent.mkdir(parents=True, exist_ok=True)
        rec.write_text(jsonout.dumps(res, indent=1) + "\n")
        print(f"{method} c{i}: {tuning.score(curves, budget)['score']:.3f}", file=sys.stderr)


def score(out: Path, write: bool) -> None:
    rows, winners = [], {}
    for m in tuning.SPACES:
        budget, _ = tuning.BUDGET[tuning.kind(m)]
        cfgs = tuning.draw(m)
        scored = []
        for i, cfg in enumerate(cfgs):
            f = _config_dir(out, m, i) / "curves.json"
            if not f.exists():
                continue
            res = _check_settings(f, cfg)
            curves = {int(s): [tuple(p) for p in c] for s, c in res["curves"].items()}
            sc = tuning.score(curves, budget)
            scored.append((i, sc))
            rows.append({"method": m, "config": i, **{k: v for k, v in cfg.items()},
                         "score": round(sc["score"], 4), "final": round(sc["final"], 4),
                         "per_seed": " ".join(f"{x:.4f}" for x in sc["per_seed"])})
        if len(scored) == len(cfgs):
            best = scored[tuning.winner([s for _, s in scored])][0]
            winners[m] = {"config": cfgs[best], "index": best,
                          "score": scored[best][1]["score"]}
    for r in rows:
        mark = " *" if r["method"] in winners and winners[r["method"]]["index"] == r["config"] else ""
        print(f"{r['method']:<12} c{r['config']}  score {r['score']:.3f}  final "
              f"{r['final']:.3f}{mark}")
    if write:
        RESULTS.mkdir(parents=True, exist_ok=True)
        keys = sorted({k for r in rows for k in r} - {"method", "config", "score", "final",
                                                         "per_seed"})
        with open(RESULTS / "scores.csv", "w", newline="") as fh:
            w = csv.DictWriter(fh, ["method", "config", *keys, "score", "final", "per_seed"],
                               lineterminator="\n")
            w.writeheader()
            w.writerows(rows)
        (RESULTS / "scores.md").write_text(markdown(rows, winners))
        old = json.loads(tuning.WINNERS.read_text()) if tuning.WINNERS.exists() else {}
        tuning.WINNERS.write_text(json.dumps({**old, **winners}, indent=1, sort_keys=True)
                                  + "\n")
        print(f"-> {RESULTS / 'scores.csv'}, {RESULTS / 'scores.md'}, {tuning.WINNERS}")


def markdown(rows: list[dict], winners: dict) -> str:
    """scores.md: a table per method of its finished configurations (settings, the score
    per seed and their mean, the final success), the winner in bold; the rows of
    scores.csv."""
    out = ["# Tuning scores (written by `python benchmarks/tune.py score --write`)", "",
           "Score: per seed the mean success at 25 / 50 / 75 / 100 % of the budget; the mean "
           "over seeds 0-1 (development, lesion seed 0). Final: the last evaluation, mean "
           "over seeds. **Bold**: the method's winner (only once all its configurations "
           "have finished)."]
    for m in dict.fromkeys(r["method"] for r in rows):
        mine = [r for r in rows if r["method"] == m]
        keys = [k for k in mine[0] if k not in ("method", "config", "score", "final", "per_seed")]
        out += ["", f"## `{m}` ({len(mine)} of {tuning.N_CONFIGS} finished)", "",
                "| config | " + " | ".join(keys) + " | score per seed | score | final |",
                "|---" * (len(keys) + 4) + "|"]
        for r in mine:
            win = m in winners and winners[m]["index"] == r["config"]
            b = "**" if win else ""
            out.append(f"| {b}c{r['config']}{b} | " + " | ".join(f"{r[k]:g}" for k in keys)
                       + f" | {r['per_seed']} | {b}{r['score']:.3f}{b} | {r['final']:.3f} |")
    return "\n".join(out) + "\n"


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    sub.add_parser("plan")
    r = sub.add_parser("run")
    r.add_argument("method", choices=list(tuning.SPACES))
    r.add_argument("--configs", default=None, help="comma-separated indices (default all)")
    r.add_argument("--out", type=Path, default=Path("runs/tune"))
    s = sub.add_parser("score")
    s.add_argument("--out", type=Path, default=RECORD)
    s.add_argument("--write", action="store_true")
    a = p.parse_args(argv)
    if a.cmd == "plan":
        plan()
    elif a.cmd == "run":
        idx = (list(range(tuning.N_CONFIGS)) if a.configs is None
               else [int(x) for x in a.configs.split(",")])
        run(a.method, idx, a.out)
    else:
        score(a.out, a.write)


if __name__ == "__main__":
    main()
