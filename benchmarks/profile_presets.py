"""Where a preset's training time goes, by ablation of one compiled chunk at a time.

For a preset (``--preset fast|efficient``) this builds the run's own chunk program and
times, after a warm-up call, ``--iters`` iterations of:

* ``full``: the preset as it trains (env step of every env, replay insert, updates);
* ``no-updates``: the same chunk before warm-up ends (env steps + replay insert only);
* ``1-step`` (``n_step`` > 1 presets): one-step returns, the difference is the n-step
  recompute through the env;
* ``ring`` (``replay = her`` presets): the ring buffer without relabelling, so the
  difference is hindsight sampling;

and the deterministic evaluation of ``eval_n`` lesions (an untrained actor: every failing
lesion runs the whole horizon, the worst case).  Compile times are reported apart.
The seconds of a whole run then follow from its schedule: updates x (full - no-updates)
per update, env steps x no-updates per step, evaluations x one evaluation.

    python benchmarks/profile_presets.py --preset efficient --iters 100
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from lapjax.train import presets, settings
from lapjax.train.evaluation import eval_keys
from lapjax.train.program import (budget, build_hparams, chunk_program, policy_params, program_for,
                            run_keys, updates_at)


def _time(f, *args, reps=3):
    t = []
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*args))
        t.append(time.perf_counter() - t0)
    return float(np.median(t))


def chunk_cost(s: dict, iters: int, start_iter: int) -> dict:
    env, _, prog = program_for(s)
    runs = [{"seed": 0, "run": 0}]
    hp = build_hparams(s, env, runs)
    state = prog.init(run_keys(runs), hp)
    chunk = chunk_program(s, iters)
    t0 = time.perf_counter()
    c = chunk.lower(state, hp, jnp.int32(start_iter)).compile()
    compile_s = time.perf_counter() - t0
    # the chunk donates its state: feed each call the state of the one before
    box = {"st": state}

    def call():
        box["st"], out = c(box["st"], hp, jnp.int32(start_iter))
        return out

    call()
    return {"compile_s": compile_s, "chunk_s": _time(call), "state": box["st"], "prog": prog,
            "hp": hp}


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--preset", default="efficient")
    p.add_argument("--iters", type=int, default=100)
    p.add_argument("--set", nargs="*", default=[], help="key=value overrides")
    a = p.parse_args(argv)
    base = presets.apply_overrides(presets.preset(a.preset), presets.parse_sets(a.set)) \
        if a.set else presets.preset(a.preset)
    base["seeds"] = 1
    settings.validate(base)
    n = base["num_envs"]
    after_warmup = -(-base["warmup_steps"] // n) + 1
    res = {"preset": a.preset, "iters": a.iters, "num_envs": n,
           "updates_per_iter": base["updates_per_iter"], "device": str(jax.devices()[0])}
    cases = {"full": (base, after_warmup),
             "no-updates": ({**base, "warmup_steps": settings.INT_MAX // 2}, 0)}
    if base.get("n_step", 1) > 1:
        cases["1-step"] = ({**base, "n_step": 1}, after_warmup)
    if base["replay"] == "her":
        cases["ring"] = ({**base, "replay": "ring", "n_step": 1, "her_ratio": 0.0},
                         after_warmup)
    kept = None
    for name, (s, start) in cases.items():
        r = chunk_cost(s, a.iters, start)
        res[name] = {"compile_s": round(r["compile_s"], 2), "chunk_s": round(r["chunk_s"], 4),
                     "per_iter_ms": round(1e3 * r["chunk_s"] / a.iters, 3)}
        if name == "full":
            kept = r
        print(name, res[name], flush=True)
    # evaluation of eval_n lesions, the preset's horizon, from the warmed-up state
    prog, hp = kept["prog"], kept["hp"]
    ek = eval_keys(base["lesion_seed"], base["eval_n"])
    ep = int(base["episode_length"])
    t0 = time.perf_counter()
    ev = prog.evaluate.lower(policy_params(kept["state"], base), hp, ek, ep).compile()
    res["eval"] = {"compile_s": round(time.perf_counter() - t0, 2),
                   "eval_s": round(_time(ev, policy_params(kept["state"], base), hp, ek), 3),
                   "eval_n": base["eval_n"]}
    print("eval", res["eval"], flush=True)
    # a whole run's seconds from its schedule
    bud = budget(base)
    iters = bud.total_iters
    upd = updates_at(base, iters * n)
    per_upd = (res["full"]["per_iter_ms"] - res["no-updates"]["per_iter_ms"]) / base["updates_per_iter"]
    parts = {"env steps + insert": iters * res["no-updates"]["per_iter_ms"] / 1e3,
             "gradient updates": upd * per_upd / 1e3}
    if "1-step" in res:
        d = (res["full"]["per_iter_ms"] - res["1-step"]["per_iter_ms"]) / base["updates_per_iter"]
        parts["n-step recompute (in updates)"] = upd * d / 1e3
    if "ring" in res:
        her = res["1-step" if "1-step" in res else "full"]  # one-step hindsight replay
        d = (her["per_iter_ms"] - res["ring"]["per_iter_ms"]) / base["updates_per_iter"]
        parts["hindsight sampling (in updates)"] = upd * d / 1e3
    n_eval = len(range(base["eval_every"], base["total_steps"] + 1, base["eval_every"])) or 1
    parts["evaluation (worst case)"] = n_eval * res["eval"]["eval_s"]
    parts["compile (chunk + eval)"] = res["full"]["compile_s"] + res["eval"]["compile_s"]
    res["run"] = {"total_env_steps": iters * n, "updates": upd, "evaluations": n_eval,
                  "seconds": {k: round(v, 1) for k, v in parts.items()}}
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
