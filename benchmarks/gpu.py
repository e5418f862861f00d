"""The prepared GPU benchmark behind ``benchmarks/gpu.sh`` (see that file for usage).

Runs, one after another, each as a ``lapjax`` command in its own process with a time
slice of its own (the slices add up to 9.5 minutes; a step that runs past its slice is
sent Ctrl-C -- training stops at its next chunk boundary -- and killed 30 s later, and
is recorded as ``"timeout"``; the benchmarks skip, and list, the cases that would not fit):

1. ``info``: ``lapjax info --json``;
2. ``env``: ``lapjax bench env`` (1 .. 1M envs on an accelerator);
3. ``learner_paper``, ``learner_fast``, ``learner_efficient``: ``lapjax bench learner``
   at each preset's size and update ratio for 1 .. 1024 vmapped seeds (the efficient size
   for every agent: DDPG/TD3, SAC, CrossQ), with the
   throughput as runs of 100k env steps per hour (how many agents x 100k env steps the
   GPU trains per hour at that seed count);
4. ``paper_protocol``: ``lapjax train --preset paper`` (10 seeds, evaluation every 120k
   env steps on 1000 lesions) for the full budget of 1.2M env steps per seed, or as far as
   its slice allows at the rate ``learner_paper`` measured (the smallest seed count >= 10:
   a lower bound on the per-seed rate of 10 seeds).  The budget trained, its fraction of
   1.2M and the rate used are recorded; the result is the run's ``summary.json`` and
   ``eval.csv``;
5. ``fast_to_95``: ``lapjax bench sample-efficiency --methods fast`` (4 vmapped seeds,
   evaluation every 50k env steps): wall seconds (compile apart) and env steps to 95 %;
6. ``sweep``: ``lapjax bench sweep`` (1 .. 128 runs on 1, 2, 4 devices where present).

Writes ``OUT/gpu.json`` (every section: status, wall time, command, result) and
``OUT/table.md`` (the table, also printed).  ``--small`` runs every step on the CPU at
tiny sizes with XLA's optimisations off (the test suite runs it so the script cannot
rot; its numbers mean nothing; its steps share one JAX compilation cache, and the paper
protocol uses the learner benchmark's tiny setting so that its programs come from it).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from lapjax import jsonout

PAPER_FULL_STEPS = 2000 * 600  # the paper's budget per seed (an upper bound: episodes end early)

# time slices (s) of the full run; they sum to 570 s so the whole script stays under 10 min
SLICES = {"info": 30, "env": 50, "learner_paper": 95, "learner_fast": 70,
          "learner_efficient": 120, "paper_protocol": 70, "fast_to_95": 90, "sweep": 45}
assert sum(SLICES.values()) == 570
SMALL_SLICES = {k: 300 for k in SLICES}  # the CPU smoke run: generous, it is not timed
GRACE_S = 30  # after Ctrl-C, before a kill
AGENTS = "ddpg,sac,crossq"  # learner_efficient: every agent's step at the efficient size


def _commands(small: bool, out: Path, sl: dict) -> dict:
    """The argv (after ``lapjax``) of every step but the paper protocol."""
    # the learner and sweep benchmarks stop starting cases 10 s before their slice ends
    lim = lambda name: ["--time-limit", str(max(sl[name] - 10, 1))]  # noqa: E731
    if small:
        return {
            "info": ["info", "--json"],
            "env": ["bench", "env", "--sizes", "4", "--steps", "3", "--loop-envs", "2",
                    "--numpy-max", "4", "--repeats", "1", "--json", "-"],
            "learner_paper": ["bench", "learner", "--networks", "paper", "--small", "--seeds", "1",
                              "--iters", "2", "--json"] + lim("learner_paper"),
            "learner_fast": ["bench", "learner", "--networks", "fast", "--small", "--seeds", "1",
                             "--iters", "2", "--json"] + lim("learner_fast"),
            "learner_efficient": ["bench", "learner", "--networks", "efficient", "--small",
                                  "--agents", AGENTS, "--seeds", "1", "--iters", "2", "--json"]
            + lim("learner_efficient"),
            # 2048 steps in 2 chunks of 1024 (16 steps of 64 envs): one chunk program
            "fast_to_95": ["bench", "sample-efficiency", "--methods", "fast", "--smoke", "--seeds",
                           "1", "--eval-every", "1024", "--budget-of", "fast=2048", "--eval-n", "8",
                           "--out",
                           str(out / "fast_to_95"), "--no-plot", "--json"],
            "sweep": ["bench", "sweep", "--small", "--iters", "2", "--repeats", "1", "--json"]
            + lim("sweep"),
        }
    return {
        "info": ["info", "--json"],
        "env": ["bench", "env", "--json", "-"],
        "learner_paper": ["bench", "learner", "--networks", "paper", "--json"] + lim("learner_paper"),
        "learner_fast": ["bench", "learner", "--networks", "fast", "--json"] + lim("learner_fast"),
        "learner_efficient": ["bench", "learner", "--networks", "efficient", "--agents", AGENTS,
                              "--json"]
        + lim("learner_efficient"),
        "fast_to_95": ["bench", "sample-efficiency", "--methods", "fast", "--seeds", "4",
                       "--eval-every", "200000", "--out", str(out / "fast_to_95"), "--no-plot",
                       "--json"],
        "sweep": ["bench", "sweep", "--json"] + lim("sweep"),
    }


def run_step(name: str, argv: list[str], limit: float, env: dict, log_dir: Path) -> dict:
    """Run ``lapjax ARGV`` with a time limit; stdout kept, stderr to ``LOG_DIR/NAME.log``."""
    cmd = [sys.executable, "-m", "lapjax.cli", *argv]
    print(f"[{name}] lapjax {' '.join(argv)}  (slice {limit:.0f} s)", file=sys.stderr, flush=True)
    t0 = time.time()
    with open(log_dir / f"{name}.log", "w") as err:
        p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True, env=env)
        status = "ok"
        try:
            stdout, _ = p.communicate(timeout=limit)
        except subprocess.TimeoutExpired:
            status = "timeout"
            p.send_signal(signal.SIGINT)
            try:
                stdout, _ = p.communicate(timeout=GRACE_S)
            except subprocess.TimeoutExpired:
                p.kill()
                stdout, _ = p.communicate()
    wall = time.time() - t0
    if status == "ok" and p.returncode != 0:
        status = "error"
    rec = {"status": status, "returncode": p.returncode, "wall_s": wall,
           "command": "lapjax " + " ".join(argv), "log": str(log_dir / f"{name}.log")}
    try:
        rec["result"] = json.loads(stdout) if stdout.strip().startswith(("{", "[")) else None
    except json.JSONDecodeError:
        rec["result"] = None
    if rec["result"] is None and stdout.strip():
        rec["stdout"] = stdout.strip()[-2000:]
    print(f"[{name}] {status} in {wall:.0f} s", file=sys.stderr, flush=True)
    return rec


def paper_budget(learner: dict | None, slice_s: float, chunk_steps: int, cap: int,
                 seeds: int = 10) -> dict:
    """The env steps per seed the paper protocol trains in its slice.

    Per-seed rate: the paper-network row of ``learner`` with the smallest seed count
    >= ``seeds`` (more seeds in one program never run faster per seed), else the largest
    measured.  Usable time: the slice less that row's first chunk (compile) twice (the
    chunk and the evaluation programs), times 0.6 for evaluations, files and the shorter
    last chunk.  Rounded down to whole chunks, at least one chunk, at most ``cap``."""
    rows = [r for r in ((learner or {}).get("cases") or [])
            if r.get("network") == "paper" and "env_steps_per_s" in r]
    if not rows:
        return {"total_steps": chunk_steps, "rate_source": None,
                "note": "no learner rate measured: one chunk"}
    above = [r for r in rows if r["seeds"] >= seeds]
    r = min(above, key=lambda x: x["seeds"]) if above else max(rows, key=lambda x: x["seeds"])
    per_seed = r["env_steps_per_s"] / r["seeds"]
    usable = max(slice_s - 2 * r["first_chunk_s"], 0.0) * 0.6
    steps = int(per_seed * usable) // chunk_steps * chunk_steps
    steps = min(max(steps, chunk_steps), cap)
    return {"total_steps": steps, "rate_source": {"seeds": r["seeds"],
                                                  "env_steps_per_s_per_seed": per_seed},
            "usable_s": usable}


def run_paper(out: Path, small: bool, slice_s: float, learner: dict | None, env: dict,
              log_dir: Path) -> dict:
    run_dir = out / "paper_protocol"
    if small:
        # learner_paper's --small setting at its 1 seed and 2-step chunk, so this run's
        # init and chunk programs come from the compilation cache --small shares
        from lapjax.bench.learner import SMALL

        extra = ["--seeds", "1", "--set", "warmup_steps=0", "--set", "chunk_steps=2",
                 "--set", "eval_n=8", "--set", "eval_every=4"]
        for k, v in SMALL["paper"].items():
            extra += ["--set", f"{k}={v!r}".replace(" ", "")]
        chunk, cap = 2, 4
    else:
        extra, chunk, cap = [], 12_000, PAPER_FULL_STEPS
    bud = paper_budget(learner, slice_s, chunk, cap)
    argv = ["train", "--preset", "paper", *extra, "--set", f"total_steps={bud['total_steps']}",
            "--no-progress", "--out", str(run_dir)]
    rec = run_step("paper_protocol", argv, slice_s, env, log_dir)
    rec["budget"] = {**bud, "full_budget_steps": PAPER_FULL_STEPS,
                     "fraction_of_full": bud["total_steps"] / PAPER_FULL_STEPS}
    summ = run_dir / "summary.json"
    rec["result"] = json.loads(summ.read_text()) if summ.exists() else None
    if (run_dir / "eval.csv").exists():
        with open(run_dir / "eval.csv") as fh:
            rec["eval"] = list(csv.DictReader(fh))
    return rec


def _f(x, spec=",.0f", none="-"):
    if x is None or (isinstance(x, float) and (math.isnan(x) or math.isinf(x))):
        return none
    return format(x, spec)


def table(rep: dict) -> str:
    """The Markdown table of a report (what goes into docs/gpu.md)."""
    s = rep["sections"]
    info = (s["info"].get("result") or {})
    devs = info.get("devices") or [{}]
    lines = [f"Device: {devs[0].get('kind', '?')} x {info.get('device_count', '?')} "
             f"({info.get('backend', '?')}), jax {info.get('versions', {}).get('jax', '?')}, "
             f"matmul precision {info.get('matmul_precision', '?')}; "
             f"{'--small (CPU smoke run, numbers meaningless)' if rep['small'] else 'full run'}",
             "", "| step | case | env steps/s | updates/s | other |", "|---|---|---:|---:|---|"]
    for name, sec in s.items():
        if sec.get("status") != "ok":
            lines.append(f"| {name} | {sec.get('status')} after {_f(sec.get('wall_s'))} s | | | "
                         f"see {sec.get('log', '-')} |")
        res = sec.get("result") or {}
        if name == "env":
            rate = {(r["impl"], r["n_envs"]): r["steps_per_s"] for r in res.get("rows", [])}
            for n in sorted({n for _, n in rate}):
                lines.append(f"| env | {n} envs | {_f(rate.get(('jax', n)))} | | numpy-vec "
                             f"{_f(rate.get(('numpy-vec', n)))}, python loop "
                             f"{_f(rate.get(('python-loop', n)))} steps/s |")
        elif name.startswith("learner"):
            for r in res.get("cases", []):
                lines.append(f"| learner | {r['network']} {r.get('agent', 'ddpg')} "
                             f"{tuple(r['hidden'])}, {r['seeds']} seeds | "
                             f"{_f(r.get('env_steps_per_s'))} | {_f(r.get('updates_per_s'))} | "
                             + (r["error"] if "error" in r else
                                f"{_f(r.get('runs_of_100k_per_hour'), ',.1f')} runs of 100k env steps "
                                f"per hour; first chunk (compile) {_f(r.get('first_chunk_s'), '.1f')} s")
                             + " |")
            for c in res.get("skipped_for_time", []):
                lines.append(f"| learner | {c['network']}, {c['seeds']} seeds | | | skipped (time) |")
        elif name == "paper_protocol":
            b = sec.get("budget", {})
            m = res.get("mean", {})
            lines.append(f"| paper protocol | {res.get('n_runs', '-')} seeds x "
                         f"{_f(b.get('total_steps'))} env steps ({_f(100 * b.get('fraction_of_full', 0), '.1f')} "
                         f"% of 1.2M) | {_f(m.get('env_steps', 0) * res.get('n_runs', 0) / m['wall_s']) if m.get('wall_s') else '-'} "
                         f"| {_f(m.get('updates', 0) * res.get('n_runs', 0) / m['wall_s']) if m.get('wall_s') else '-'} | "
                         f"success {_f(m.get('success_rate'), '.3f')}, median steps to target "
                         f"{_f(m.get('median_steps_to_target'), '.0f')}, wall {_f(m.get('wall_s'))} s "
                         "(compile included) |")
        elif name == "fast_to_95":
            for r in res.get("methods", []):
                w, st = r["wall_s_to_95"], r["env_steps_to_95"]
                lines.append(f"| fast to 95 % | {w['seeds']} seeds | | | wall to 95 % (median) "
                             f"{_f(w.get('median'), '.0f', 'not reached')} s, env steps "
                             f"{_f(st.get('median'), ',.0f', 'not reached')}, reached {st['reached']}/"
                             f"{st['seeds']}, final success {_f(r['final_success_rate']['median'], '.3f')}, "
                             f"compile {_f(r['compile_s'], '.1f')} s |")
        elif name == "sweep":
            note = (f" ({res['forced_cpu_devices']} forced CPU devices share {res['cpu_cores']} cores)"
                    if res.get("forced_cpu_devices") else "")
            for r in res.get("rows", []):
                lines.append(f"| sweep | {r['runs']} runs on {r['devices']} device(s){note} | "
                             f"{_f(r['env_steps_per_s'])} | {_f(r['updates_per_s'])} | "
                             f"compile {_f(r['compile_s'], '.1f')} s, padded to {r['padded_runs']} |")
            for c in res.get("skipped_for_time", []):
                lines.append(f"| sweep | {c['runs']} runs on {c['devices']} device(s) | | | skipped (time) |")
    lines.append("")
    lines.append(f"Total wall {rep['wall_s']:.0f} s.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="benchmarks/gpu.sh", description=__doc__.splitlines()[0])
    ap.add_argument("--small", action="store_true",
                    help="every step on the CPU at tiny sizes (the test suite)")
    ap.add_argument("--out", default=None, help="output directory (default runs/gpu-bench)")
    args = ap.parse_args(argv)
    out = Path(args.out or ("runs/gpu-bench-small" if args.small else "runs/gpu-bench"))
    out.mkdir(parents=True, exist_ok=True)
    log_dir = out / "logs"
    log_dir.mkdir(exist_ok=True)
    env = {**os.environ, "MPLBACKEND": "Agg"}
    sl = SLICES
    if args.small:
        # the CPU, and XLA's optimisation passes off: this run checks the script, not speed
        # and one compilation cache for all steps (identical tiny programs compile once)
        env.update(JAX_PLATFORMS="cpu", JAX_DISABLE_MOST_OPTIMIZATIONS="1",
                   JAX_COMPILATION_CACHE_DIR=str(out / "jax-cache"),
                   JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
        sl = SMALL_SLICES
    cmds = _commands(args.small, out, sl)
    t0 = time.time()
    sections = {}
    for name in ("info", "env", "learner_paper", "learner_fast", "learner_efficient"):
        sections[name] = run_step(name, cmds[name], sl[name], env, log_dir)
    sections["paper_protocol"] = run_paper(out, args.small, sl["paper_protocol"],
                                           sections["learner_paper"].get("result"), env, log_dir)
    for name in ("fast_to_95", "sweep"):
        sections[name] = run_step(name, cmds[name], sl[name], env, log_dir)
    rep = {"benchmark": "gpu", "small": bool(args.small), "slices_s": sl,
           "wall_s": time.time() - t0, "sections": sections}
    (out / "gpu.json").write_text(jsonout.dumps(rep, indent=1))
    tab = table(rep)
    (out / "table.md").write_text(tab + "\n")
    print(tab)
    print(f"-> {out / 'gpu.json'}, {out / 'table.md'}")
    return 0 if all(s.get("status") == "ok" for s in sections.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
