"""``lapjax bench sample-efficiency``: env steps (and updates) each method needs to learn.

Every method trains ``--seeds`` seeds on ``LaparoscopeEnv`` with the default task and is
scored by the same function on the same lesions: the deterministic policy on the fixed
evaluation set ``eval_keys(--lesion-seed, --eval-n)``
(:func:`lapjax.train.evaluation.evaluate_policy`), every ``--eval-every`` env steps.  Per
seed, the env steps of the first evaluation at >= 90 % and >= 95 % success (a seed that
never gets there is censored, never dropped); over seeds the median and the IQM with
bootstrap CIs (:mod:`lapjax.report.stats`); wall seconds to 95 % are run time only
(compile reported apart).  Methods (``--methods``): the lapjax presets and their
ablations (:data:`ABLATIONS`), brax's SAC and PPO (:data:`PEER_VARIANTS`),
Stable-Baselines3 (:data:`SB3_VARIANTS`), the paper's values (:data:`PAPER_REPORTED`);
superseded presets by name only (:data:`HISTORY`).
How it counts, every method, the per-method protocol flags and the output files:
docs/CONTRACTS.md, "Benchmarks"; the results: docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import csv
import functools
import json
import math
import os
import shutil
import sys
import time
from pathlib import Path

from lapjax import jsonout
from lapjax.bench import splits, tuning
from lapjax.train import presets
from lapjax.train import settings as settings_table
from lapjax.errors import InputError

# each against the efficient preset: one change (the ring replay: two); the older presets
# (efficient-utd-2, efficient-gamma-0.98) and the rows measured against them change
# their keys too, so that each method's settings stay the ones its results were run with
#: the efficient preset before the current one: update-to-data 2, a constant γ 0.9
#: (when each earlier preset held: docs/results/presets.md)
EFFICIENT_UTD_2 = {"updates_per_iter": 32, "gamma_gap_final": 1.0}
#: the preset before that, as the development table and the first validation table
#: measured it: that at γ 0.98 and 100k env steps; its ablations keep both
EFFICIENT_GAMMA_098 = {**EFFICIENT_UTD_2, "gamma": 0.98, "total_steps": 100_000}
EFFICIENT_128_ENVS = {"num_envs": 128, "updates_per_iter": 1, "total_steps": 3_200_000,
                      "warmup_steps": 10_000, "buffer_size": 400_000}
#: superseded presets and the rows measured against them: runnable by name (their
#: results stay in docs/results/heldout and docs/results/sample_efficiency; when each
#: preset held: docs/results/presets.md), never a --methods default or a main-table row
HISTORY = {
    "efficient-utd-2": dict(EFFICIENT_UTD_2),
    "efficient-gamma-0.98": dict(EFFICIENT_GAMMA_098),
    "efficient-1-step": {**EFFICIENT_GAMMA_098, "n_step": 1},
    # the update-to-data ratio, measured with one-step returns (the preset before n-step);
    # ratio 4 is the preset's own, so that row's setting has no updates_per_iter key
    "efficient-1-step-utd-1": {**EFFICIENT_GAMMA_098, "n_step": 1, "updates_per_iter": 16},
    "efficient-1-step-utd-4": {**{k: v for k, v in EFFICIENT_GAMMA_098.items()
                                  if k != "updates_per_iter"}, "n_step": 1},
    # fast's discount, at ratio 2 (docs/results/cheap_learning/12_efficient_gamma_0.95.md)
    "efficient-gamma-0.95": {**EFFICIENT_UTD_2, "gamma": 0.95},
}
#: the current efficient preset with one change each (the ring replay: two)
ABLATIONS = {
    "efficient-no-action-cost": {"env.action_cost": 0.0},
    "efficient-paper-reward": {"reward": "paper"},
    # the ring buffer keeps no episode order, so no n-step returns either (two changes)
    "efficient-no-her": {"replay": "ring", "her_ratio": 0.0, "n_step": 1},
    "efficient-no-layernorm": {"layer_norm": False},
    "efficient-utd-1/16": {"updates_per_iter": 1},
    # update-to-data 4 at a constant γ 0.9 (docs/results/cheap_learning/14_shorter_paths.md)
    "efficient-utd-4": {"gamma_gap_final": 1.0},
    # the discount rising from 0.9 to 0.95 over the run (its gap 1 - γ to half of itself),
    # at ratio 2 (docs/results/cheap_learning/14_shorter_paths.md)
    "efficient-gamma-rise": {"updates_per_iter": 32},
    # fast's regime at 128 envs: one update per vector step (update-to-data 1/128), over
    # 3.2M env steps = 25k updates (docs/results/cheap_learning/17_efficient_128_envs.md)
    "efficient-128-envs": EFFICIENT_128_ENVS,
    # that with the actor (and the targets) updated at every critic update, over 2.4M env
    # steps = 18.7k updates (docs/results/cheap_learning/18_stops_xla_policy_delay.md)
    "efficient-128-envs-pd1": {**EFFICIENT_128_ENVS, "total_steps": 2_400_000,
                               "policy_delay": 1},
}
#: every change against the efficient preset, current or history (method_settings)
VARIANTS = {**HISTORY, **ABLATIONS}
LAPJAX_METHODS = ["efficient", *ABLATIONS, "fast", "paper-d2", "paper-d1"]
#: the task the brax peers learn by default (train_peer's defaults): lapjax's descriptor,
#: the paper's reward, no action cost
PEER_TASK = {"descriptor": "fine", "reward": "paper"}
#: the task's best reward, as ``efficient`` trains on it (docs/results/presets.md)
BEST_TASK = {"descriptor": "fine", "reward": "log", "action_cost": 0.05}
#: brax peer methods: name -> (brax trainer, its keywords over peers' defaults, the task)
PEER_VARIANTS: dict[str, tuple[str, dict, dict]] = {
    "sac": ("sac", {}, PEER_TASK),
    "ppo": ("ppo", {}, PEER_TASK),
    # 16 envs x 16 (32, 64) updates per vector step: update-to-data 1 (2, 4), as
    # efficient's rows; learning rate and batch tuned for sac-utd-1 on dev seed 0 / lesion
    # seed 0 at 30k env steps over {3e-4, 1e-3} x {256, 512} (docs/results/peers_tuning.md);
    # sac-utd-2, sac-utd-4 and sac-utd-1-paper take sac-utd-1's values
    "sac-utd-1": ("sac", {"grad_updates_per_step": 16, "learning_rate": 1e-3}, BEST_TASK),
    "sac-utd-2": ("sac", {"grad_updates_per_step": 32, "learning_rate": 1e-3}, BEST_TASK),
    "sac-utd-4": ("sac", {"grad_updates_per_step": 64, "learning_rate": 1e-3}, BEST_TASK),
    "sac-utd-1-paper": ("sac", {"grad_updates_per_step": 16, "learning_rate": 1e-3},
                        PEER_TASK),
    # the env counts PPO is made for: 256 (1,024) envs, 5,120 (20,480) env steps per PPO
    # iteration; learning rate tuned over {3e-4, 1e-3} x {256, 1024} envs, then 3e-3 and
    # 8 updates per batch at 256 envs, on dev seed 0 / lesion seed 0 at 1M env steps
    # (docs/results/peers_tuning.md)
    "ppo-256": ("ppo", {"num_envs": 256, "batch_size": 64, "num_minibatches": 4,
                        "unroll_length": 20, "learning_rate": 1e-3,
                        "num_updates_per_batch": 8}, BEST_TASK),
    "ppo-1024": ("ppo", {"num_envs": 1024, "batch_size": 256, "num_minibatches": 4,
                         "unroll_length": 20, "learning_rate": 1e-3}, BEST_TASK),
}
# ppo-256-paper: ppo-256's tuned keywords with the paper reward (its row beside ppo-256)
PEER_VARIANTS["ppo-256-paper"] = ("ppo", PEER_VARIANTS["ppo-256"][1], PEER_TASK)
TASK_KEYS = ("reward", "action_cost")  # --peer-set keys that change the task, not brax
#: Stable-Baselines3 methods: name -> their settings over lapjax.bench.sb3_peer's defaults
#: (the task's best reward); sb3-td3-her-paper learns the paper reward, no action cost
SB3_VARIANTS: dict[str, dict] = {"sb3-td3-her": {},
                                 "sb3-td3-her-paper": {"reward": "paper", "action_cost": 0.0}}
#: every method's winner of the tuning protocol (lapjax.bench.tuning, lapjax/bench/tuned.json),
#: as ``<method>-tuned``: lapjax's agents over the efficient preset, the peers over their
#: base variant (none before the protocol has been scored)
TUNED: dict[str, tuple[str, dict]] = tuning.tuned_methods()
TUNED_LAPJAX = {n: ov for n, (m, ov) in TUNED.items() if m in tuning.LAPJAX_AGENTS}
for _name, (_m, _ov) in TUNED.items():
    if _m in ("brax-sac", "brax-ppo"):
        _trainer, _kw, _ = PEER_VARIANTS[tuning.PEER_BASE[_m]]
        PEER_VARIANTS[_name] = (_trainer, {**_kw, **_ov}, BEST_TASK)
    elif _m == "sb3-td3-her":
        SB3_VARIANTS[_name] = dict(_ov)
VARIANTS.update(TUNED_LAPJAX)
LAPJAX_METHODS += list(TUNED_LAPJAX)
PEER_METHODS = [*PEER_VARIANTS, *SB3_VARIANTS]
HISTORY_METHODS = list(HISTORY)
#: the --methods default: the current presets, their ablations and the peers
DEFAULT_METHODS = LAPJAX_METHODS + PEER_METHODS
ALL_METHODS = DEFAULT_METHODS + HISTORY_METHODS

#: The paper's reported values (Yu et al. 2019, Sect. 5 and Figs. 14-17), read off its
#: text and figures: mean over 10 training sessions.  It reports no evaluation success
#: rate and no env-step counts; an episode is at most 600 steps, so 400 episodes are at
#: most 240,000 env steps.
PAPER_REPORTED = {
    "descriptor two (paper20)": {"episodes_to_converge": 400, "max_env_steps_to_converge": 240_000,
                                 "total_reward_converged": 120.0, "steps_to_target_converged": 150.0},
    "descriptor one (joints)": {"episodes_to_converge": None, "note": "never reaches the target "
                                "(600 steps every episode, total reward stays negative)"},
}

CURVE_FIELDS = ["method", "seed", "env_steps", "updates", "wall_s", "success_rate",
                "median_steps_to_target", "p90_steps_to_target", "median_ratio_to_min",
                "p90_ratio_to_min", "mean_total_reward"]
EPISODE_FIELDS = ["method", "seed", "episode", "env_steps", "total_reward", "steps_to_target",
                  "success"]

SMOKE = {"hidden": (32, 32), "batch_size": 32, "warmup_steps": 256, "eval_n": 16}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--methods", default=None,
                   help=f"comma-separated subset of {','.join(ALL_METHODS)} (default: all "
                        "but the superseded presets' history; the sb3 methods where the "
                        "peers extra is installed)")
    p.add_argument("--seeds", type=int, default=None, help="seeds per method (default 5; the test "
                                                        "split: 10)")
    p.add_argument("--eval-every", type=int, default=None,
                   help="env steps between evaluations (default 10,000)")
    p.add_argument("--eval-n", type=int, default=None, help="evaluation lesions (default 1000)")
    p.add_argument("--split", choices=list(splits.SPLITS), default=None,
                   help="development (seeds from 0, lesion seed 0), validation (from 100, "
                        "lesion seed 1) or test (seeds 1000-1009, lesion seed 2, each "
                        "method's fixed budget, a line per method in --ledger); the only "
                        "way to the test split")
    p.add_argument("--ledger", type=Path, default=splits.LEDGER,
                   help=f"the test split's ledger (default {splits.LEDGER})")
    p.add_argument("--lesion-seed", type=int, default=None,
                   help="seed of the evaluation lesion set (default 0; not with --split)")
    p.add_argument("--seed-offset", type=int, default=None,
                   help="first training seed: seeds OFFSET .. OFFSET + SEEDS - 1 (default 0; "
                        "not with --split)")
    p.add_argument("--budget", type=int, default=None,
                   help="env steps per seed of the paper methods (default 24,000; paper: "
                        "2000 x 600 = 1.2M)")
    p.add_argument("--budget-of", action="append", default=[], metavar="METHOD=STEPS",
                   help="env-step budget of one method (repeatable), e.g. fast=400000")
    p.add_argument("--seeds-of", action="append", default=[], metavar="METHOD=N",
                   help="seeds of one method (repeatable), e.g. sb3-td3-her=5 where a peer's "
                        "CPU cost forces fewer than --seeds")
    p.add_argument("--eval-every-of", action="append", default=[], metavar="METHOD=STEPS",
                   help="env steps between one method's evaluations (repeatable), e.g. "
                        "fast=200000")
    p.add_argument("--peer-set", action="append", default=[], metavar="METHOD:KEY=VALUE",
                   help="a brax peer's keyword (e.g. sac-utd-1:learning_rate=1e-3) or its "
                        "task (reward=log, action_cost=0.05), repeatable; recorded in the "
                        "method's settings, so a result with other values is rerun")
    p.add_argument("--sb3-workers", type=int, default=1,
                   help="SB3 seeds trained at a time, each in its own process on one CPU "
                        "thread (default 1; at most the CPU count); changes seconds only")
    p.add_argument("--smoke", action="store_true", help="every method at a tiny budget (tests)")
    p.add_argument("--out", default="runs/bench-sample-efficiency", help="output directory")
    p.add_argument("--no-plot", action="store_true")
    p.add_argument("--json", action="store_true", help="print the results as JSON only")


# --------------------------------------------------------------------------- settings


def method_settings(method: str, *, budget: int, smoke: bool) -> dict:
    """The full lapjax setting of a method (validated)."""
    if method == "efficient":
        s, over = presets.preset("efficient"), {}
    elif method in VARIANTS:
        s, over = presets.preset("efficient"), dict(VARIANTS[method])
    elif method == "fast":
        s, over = presets.preset("fast"), {}
    elif method in ("paper-d2", "paper-d1"):
        s = presets.preset("paper")
        over = {"descriptor": "paper20" if method == "paper-d2" else "joints",
                "total_steps": budget}
    else:
        raise InputError(f"--methods: got {method!r}, allowed {', '.join(ALL_METHODS)}")
    if smoke:
        over.update(SMOKE)
        if method.startswith("paper"):
            over.update(hidden=(32, 32, 8), batch_size=16, warmup_steps=16)
    return presets.apply_overrides(s, over)


# --------------------------------------------------------------------------- lapjax runs


def run_settings(settings: dict, *, seeds: int, eval_every: int, eval_n: int,
                 lesion_seed: int, seed_offset: int = 0) -> dict:
    """The setting a lapjax method is trained with: the method's, with the protocol's
    seeds (``seed_offset .. seed_offset + seeds - 1``), evaluation set and chunk length
    (one chunk per evaluation)."""
    return settings_table.canonical(presets.apply_overrides(settings, {
        "seeds": seeds, "seed_offset": seed_offset,
        "chunk_steps": max(settings["num_envs"], eval_every),
        "eval_n": eval_n, "lesion_seed": lesion_seed}))


def run_lapjax(method: str, settings: dict, *, seeds: int, eval_every: int, eval_n: int,
               lesion_seed: int, seed_offset: int = 0, log=None) -> dict:
    """Train ``seeds`` vmapped seeds of a setting, evaluating every ``eval_every`` steps.

    The chunk length is the evaluation interval rounded to whole vector steps (the last
    chunk shorter: the budget is exact, :func:`lapjax.train.program.budget`); programs are
    compiled ahead of time so ``compile_s`` and ``wall_s`` are apart.
    """
    import jax
    import jax.numpy as jnp
    import numpy as np

    from lapjax.runs import driver
    from lapjax.train import program
    from lapjax.train.evaluation import eval_keys, summarize_runs

    n_env = settings["num_envs"]
    s = run_settings(settings, seeds=seeds, eval_every=eval_every, eval_n=eval_n,
                     lesion_seed=lesion_seed, seed_offset=seed_offset)
    env, cfg, prog = program.program_for(s)
    runs = program.run_table(s, [{}])
    hp = program.build_hparams(s, env, runs)
    keys = program.run_keys(runs)
    ekeys = eval_keys(lesion_seed, eval_n)
    ep_len = int(s["episode_length"])

    bud = program.budget(s)  # exact: total_steps rounded up to whole vector steps
    t0 = time.perf_counter()
    init_c = prog.init.lower(keys, hp).compile()
    state = init_c(keys, hp)
    chunks = {it: program.chunk_program(s, it).lower(state, hp, jnp.int32(0)).compile()
              for it in {bud.chunk_iters, bud.last_iters}}
    actor = program.policy_params(state, s)
    eval_c = prog.evaluate.lower(actor, hp, ekeys, ep_len).compile()
    compile_s = time.perf_counter() - t0

    n_params = int(sum(np.prod(x.shape[1:]) for x in jax.tree.leaves(state.agent.actor["params"])))
    n_params += int(sum(np.prod(x.shape[1:]) for x in jax.tree.leaves(state.agent.critic["params"])))
    curves = {r["seed"]: [] for r in runs}
    episodes: list[list] = []
    counts = [0] * len(runs)
    wall = eval_s = 0.0
    for c in range(bud.n_chunks):
        t1 = time.perf_counter()
        state, out = chunks[bud.iters_of(c)](state, hp, jnp.int32(c * cfg.chunk_iters))
        out = jax.device_get(out)
        driver.check_finite(out, runs, c * cfg.chunk_iters, n_env)
        wall += time.perf_counter() - t1  # run time: training only, as every method's
        t1 = time.perf_counter()
        ev = jax.device_get(eval_c(program.policy_params(state, s), hp, ekeys))
        eval_s += time.perf_counter() - t1
        episodes += [[method] + row[1:] for row in driver.episode_rows(
            out, runs, c * cfg.chunk_iters, n_env, counts)]
        env_steps = np.asarray(state.env_steps)
        updates = np.asarray(state.updates)
        for r, (run, st) in enumerate(zip(runs, summarize_runs(ev, len(runs)))):
            curves[run["seed"]].append({"env_steps": int(env_steps[r]), "updates": int(updates[r]),
                                        "wall_s": wall, "eval_s": eval_s, **st})
        if log:
            succ = [curves[run["seed"]][-1]["success_rate"] for run in runs]
            log(f"{method}: {int(env_steps[0]):>8} env steps  eval success "
                + " ".join(f"{x:.3f}" for x in succ) + f"  ({wall:.0f} s)")
    for row in episodes:  # (method, seed, env_steps, episode, ...) -> EPISODE_FIELDS order
        row[2], row[3] = row[3], row[2]
    return {"method": method, "settings": _jsonable(s), "params": n_params,
            "compile_s": compile_s, "curves": curves, "episodes": episodes,
            "wall_note": "vmapped seeds share one program: wall_s is the time of all seeds together"}


def _jsonable(s: dict) -> dict:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in s.items()}


# --------------------------------------------------------------------------- peers


PEER_SMOKE = {"sac": {"hidden": (32, 32), "num_envs": 4, "batch_size": 32},
              "ppo": {"hidden": (32, 32), "num_envs": 16, "unroll_length": 8,
                      "batch_size": 8, "num_minibatches": 2},
              "sb3": {"net_arch": [32, 32], "batch_size": 32, "learning_starts": 700}}


def peer_config(method: str, *, smoke: bool, overrides: dict | None = None
                ) -> tuple[str, dict, dict]:
    """A brax peer's trainer, keywords (over :mod:`lapjax.bench.peers`' defaults) and task:
    its variant's, then the smoke sizes, then ``overrides`` (``--peer-set``; the keys
    ``reward`` and ``action_cost`` change the task)."""
    trainer, hp, task = PEER_VARIANTS[method]
    hp, task = dict(hp), {"action_cost": 0.0, **task}
    if smoke:
        hp.update(PEER_SMOKE[trainer])
    for k, v in (overrides or {}).items():
        (task if k in TASK_KEYS else hp)[k] = v
    return trainer, hp, task


def _sb3_hparams(method: str, smoke: bool, overrides: dict | None) -> dict:
    """An SB3 method's settings over the defaults: its variant's, the smoke sizes, then
    ``--peer-set``."""
    return {**SB3_VARIANTS[method], **(PEER_SMOKE["sb3"] if smoke else {}),
            **(overrides or {})}


def peer_settings(method: str, *, total_steps: int, eval_every: int, smoke: bool,
                  overrides: dict | None = None) -> dict:
    """The settings a peer method runs with now, as its result file records them: brax's
    keywords (:func:`lapjax.bench.peers.train_peer`'s ``hparams``), the budget, the
    descriptor, the reward and a nonzero action cost; a stored result is reused only if
    they are equal."""
    from lapjax.bench import peers, sb3_peer

    if method in SB3_VARIANTS:
        # the goal env's episode convention is part of the method: the files trained when
        # it ended episodes at success (no such key) are never reused as current
        return json.loads(json.dumps({"total_steps": total_steps,
                                      "goal_env": sb3_peer.GOAL_ENV_CONVENTION,
                                      **sb3_peer.settings_of(
                                          _sb3_hparams(method, smoke, overrides))}))
    trainer, hp, task = peer_config(method, smoke=smoke, overrides=overrides)
    hp, hidden = peers._peer_hparams(trainer, hp, None, total_steps)
    brax_kw = {k: (list(v) if isinstance(v, tuple) else v) for k, v in hp.items()}
    brax_kw.update(hidden=list(hidden), num_evals=max(1, -(-total_steps // eval_every)) + 1,
                   episode_length=600)
    plain = {k: v for k, v in brax_kw.items()
             if isinstance(v, (int, float, str, bool, tuple, list))}
    rec = {"total_steps": total_steps, **plain, "descriptor": task["descriptor"],
           "reward": task["reward"]}
    if task.get("action_cost", 0.0):  # absent at 0, as in the files written before it
        rec["action_cost"] = task["action_cost"]
    if trainer != method:
        rec["trainer"] = trainer
    return json.loads(json.dumps(_jsonable(rec)))


def run_peer(method: str, *, seeds: int, eval_every: int, eval_n: int, lesion_seed: int,
             total_steps: int, smoke: bool, seed_offset: int = 0, log=None,
             overrides: dict | None = None, done: dict | None = None,
             on_seed=None, sb3_workers: int = 1) -> dict:
    """brax's or SB3's trainer (:func:`lapjax.bench.peers.train_peer`,
    :func:`lapjax.bench.sb3_peer.train_sb3`) on seeds ``seed_offset .. seed_offset +
    seeds - 1``, one after another; SB3's ``sb3_workers`` at a time, each in its own
    process (SB3 trains on one CPU thread, so a 2-core machine runs two).

    ``done``: {seed: result} of seeds finished earlier, not trained again; ``on_seed(seed,
    result)`` is called as each other seed finishes (the benchmark stores it there)."""
    from lapjax.bench import peers, sb3_peer

    wanted = range(seed_offset, seed_offset + seeds)
    results = {sd: (done or {}).get(sd) for sd in wanted}
    todo = [sd for sd in wanted if results[sd] is None]

    def finish(seed: int, res: dict) -> None:
        results[seed] = res
        if on_seed:
            on_seed(seed, res)
        if log:
            log(f"{method} seed {seed}: final eval success "
                f"{res['curve'][-1]['success_rate']:.3f} ({res.get('wall_s', math.nan):.0f} s)")

    if method in SB3_VARIANTS:
        train_seeds(sb3_peer.train_sb3, todo, finish, workers=sb3_workers,
                    total_steps=total_steps, eval_every=eval_every, lesion_seed=lesion_seed,
                    eval_n=eval_n, hparams=_sb3_hparams(method, smoke, overrides),
                    method=method)
    else:  # brax's JAX programs use every core: one seed at a time
        trainer, hp, task = peer_config(method, smoke=smoke, overrides=overrides)
        train_seeds(functools.partial(peers.train_peer, trainer), todo, finish,
                    total_steps=total_steps, eval_every=eval_every, lesion_seed=lesion_seed,
                    eval_n=eval_n, hparams=hp, **task)
    curves, params, compile_s = {}, None, []
    for seed in wanted:
        res = results[seed]
        # time of an evaluation point = seconds since the call started minus all of the
        # call's compilation (brax compiles during its first epoch, before any point
        # past step 0) and the evaluations so far, so it is training time as the lapjax
        # methods' wall_s
        comp = float(res.get("compile_s", 0.0))
        curves[seed] = [{**p, "wall_s": max(p.get("elapsed_s", math.nan) - comp
                                            - p.get("eval_s", 0.0), 0.0)}
                        for p in res["curve"]]
        params = res.get("params_count_total", res.get("params_count"))
        compile_s.append(float(res.get("compile_s", math.nan)))
    at_once = (f"SB3 ran up to {sb3_workers} seeds at a time, one CPU thread each: "
               if method in SB3_VARIANTS and sb3_workers > 1 else "")
    return {"method": method,
            "settings": peer_settings(method, total_steps=total_steps, eval_every=eval_every,
                                      smoke=smoke, overrides=overrides),
            "params": params, "compile_s": sum(compile_s) / max(len(compile_s), 1),
            "curves": curves, "episodes": [],
            "wall_note": at_once + "a peer's wall_s is per seed"}


def train_seeds(fn, seeds, finish, *, workers: int = 1, **kw) -> None:
    """``finish(seed, fn(seed=seed, **kw))`` for every seed: in this process one after
    another, or with ``workers`` > 1 that many at a time in spawned processes (``fn`` and
    ``kw`` picklable), each finished seed handed to ``finish`` as it ends."""
    if workers > 1 and len(seeds) > 1:
        import concurrent.futures as cf
        import multiprocessing

        with cf.ProcessPoolExecutor(min(workers, len(seeds)),
                                    mp_context=multiprocessing.get_context("spawn")) as pool:
            jobs = {pool.submit(fn, seed=sd, **kw): sd for sd in seeds}
            for job in cf.as_completed(jobs):
                finish(jobs[job], job.result())
    else:
        for sd in seeds:
            finish(sd, fn(seed=sd, **kw))


def _nan_for_null(points: list[dict]) -> list[dict]:
    """Curve points read back from strict JSON, which stored an undefined statistic (NaN)
    as null."""
    return [{f: math.nan if x is None else x for f, x in pt.items()} for pt in points]


def stored_seeds(seed_dir: Path, seeds, key: dict) -> dict[int, dict]:
    """{seed: result} of the seeds of ``seeds`` that ``seed_dir`` holds for ``key`` (a
    peer's finished seeds, ``SEED.json``, each with the method's protocol and settings)."""
    want, out = json.loads(jsonout.dumps(key)), {}
    for sd in seeds:
        path = seed_dir / f"{sd}.json"
        stored = json.loads(path.read_text()) if path.exists() else {}
        if stored.get("key") == want:
            out[sd] = {**stored["result"], "curve": _nan_for_null(stored["result"]["curve"])}
    return out


def store_seed(seed_dir: Path, key: dict, seed: int, res: dict) -> None:
    """Write one finished seed's result for :func:`stored_seeds` (atomically)."""
    seed_dir.mkdir(parents=True, exist_ok=True)
    tmp = seed_dir / f"{seed}.tmp"
    tmp.write_text(jsonout.dumps({"key": key, "result": res}))
    tmp.replace(seed_dir / f"{seed}.json")


# --------------------------------------------------------------------------- statistics


def summarize_method(res: dict) -> dict:
    """Per-seed reach points and their statistics for one method's result."""
    from lapjax.report import stats

    curves = res["curves"]
    row = {"method": res["method"], "params": res["params"], "compile_s": res["compile_s"],
           "seeds": len(curves)}
    for thr in (0.90, 0.95):
        tag = f"{int(thr * 100)}"
        steps, upd, wall = [], [], []
        for seed, cur in curves.items():
            xs = [p["env_steps"] for p in cur]
            ys = [p["success_rate"] for p in cur]
            at = stats.first_reach(xs, ys, thr)
            steps.append(at)
            hit = [p for p in cur if p["env_steps"] == at]
            upd.append(float(hit[0]["updates"]) if hit else math.inf)
            wall.append(float(hit[0]["wall_s"]) if hit else math.inf)
        row[f"env_steps_to_{tag}"] = stats.summarize_reach(steps)
        row[f"updates_to_{tag}"] = stats.summarize_reach(upd)
        row[f"wall_s_to_{tag}"] = stats.summarize_reach(wall)
    finals = [cur[-1] for cur in curves.values()]
    for k in ("success_rate", "median_steps_to_target", "p90_steps_to_target",
              "median_ratio_to_min", "p90_ratio_to_min", "mean_total_reward"):
        vals = [float(f.get(k, math.nan)) for f in finals]
        row[f"final_{k}"] = {"per_seed": vals, "median": stats.median(vals) if not any(
            math.isnan(v) for v in vals) else math.nan}
    row["budget_env_steps"] = max(cur[-1]["env_steps"] for cur in curves.values())
    row["final_updates"] = max(cur[-1]["updates"] for cur in curves.values())
    return row


def _fmt_steps(x: float) -> str:
    if x is None or (isinstance(x, float) and math.isinf(x)):
        return "n.r."
    if isinstance(x, float) and math.isnan(x):
        return "-"
    return f"{x / 1000:.0f}k" if x >= 1000 else f"{x:.0f}"


def _num(x: float, spec: str) -> str:
    """A median over seeds; "-" where a seed had no successful episode to measure."""
    return "-" if x is None or math.isnan(x) else format(x, spec)


def table(rows: list[dict]) -> str:
    """The benchmark table (text)."""
    head = (f"{'method':<24} {'params':>8} {'to 90% med':>11} {'to 95% med [95% CI]':>24} "
            f"{'IQM':>6} {'reached':>7} {'upd to 95%':>10} {'wall to 95%':>11} {'compile':>8} "
            f"{'final':>6} {'steps med/p90':>13} {'÷IK med':>7}")
    lines = [head, "-" * len(head)]
    for r in rows:
        s95 = r["env_steps_to_95"]
        lo, hi = s95["median_ci"]
        wall = r["wall_s_to_95"]["median"]
        lines.append(
            f"{r['method']:<24} {r['params']:>8} {_fmt_steps(r['env_steps_to_90']['median']):>11} "
            f"{_fmt_steps(s95['median']) + ' [' + _fmt_steps(lo) + ', ' + _fmt_steps(hi) + ']':>24} "
            f"{_fmt_steps(s95['iqm']):>6} {str(s95['reached']) + '/' + str(s95['seeds']):>7} "
            f"{_fmt_steps(r['updates_to_95']['median']):>10} "
            f"{('n.r.' if math.isinf(wall) else f'{wall:.0f} s'):>11} {r['compile_s']:>6.1f} s "
            f"{r['final_success_rate']['median']:>6.3f} "
            f"{_num(r['final_median_steps_to_target']['median'], '.0f'):>6}/"
            f"{_num(r['final_p90_steps_to_target']['median'], '.0f'):<6} "
            f"{_num(r['final_median_ratio_to_min']['median'], '.2f'):>7}")
    p = PAPER_REPORTED["descriptor two (paper20)"]
    lines.append(f"{'paper (read off Figs.)':<24} descriptor two converges after ~{p['episodes_to_converge']} "
                 f"episodes (<= {p['max_env_steps_to_converge'] // 1000}k env steps), total reward "
                 f"~{p['total_reward_converged']:.0f}, ~{p['steps_to_target_converged']:.0f} steps "
                 "to target; descriptor one never reaches it; no success rate reported")
    lines.append("n.r. = not reached within the budget (censored); medians/IQM over seeds, "
                 "CIs: percentile bootstrap over seeds")
    return "\n".join(lines)


# --------------------------------------------------------------------------- files


def write_tables(out: Path, results: list[dict]) -> None:
    with open(out / "curves.csv", "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(CURVE_FIELDS)
        for res in results:
            for seed, cur in res["curves"].items():
                for p in cur:
                    w.writerow([res["method"], seed] + [p.get(k, math.nan) for k in CURVE_FIELDS[2:]])
    with open(out / "episodes.csv", "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(EPISODE_FIELDS)
        for res in results:
            w.writerows(res["episodes"])


def plot(out: Path, results: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from lapjax.report.curves import _smooth, band

    fig, ax = plt.subplots(figsize=(8, 5))
    for res in results:
        cur = list(res["curves"].values())
        n = min(len(c) for c in cur)
        x = np.array([p["env_steps"] for p in cur[0][:n]])
        y = np.array([[p["success_rate"] for p in c[:n]] for c in cur])
        line, = ax.plot(x, np.median(y, 0), marker="o", ms=3,
                        label=f"{res['method']} ({len(cur)} seeds)")
        ax.fill_between(x, y.min(0), y.max(0), color=line.get_color(), alpha=0.15)
    ax.axhline(0.95, color="k", lw=0.8, ls="--")
    ax.set_xlabel("env steps (summed over parallel envs, warm-up included)")
    ax.set_ylabel("evaluation success (deterministic policy)")
    ax.set_title("success vs env steps: median over seeds, band = min..max")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "efficiency.png", dpi=120)
    plt.close(fig)

    eps = [r for r in results if r["episodes"]]
    if not eps:
        return
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for res in eps:
        by_seed: dict = {}
        for row in res["episodes"]:
            by_seed.setdefault(row[1], []).append(row)
        win = 20
        ret = [_smooth(np.array([r[4] for r in rows], float), win) for rows in by_seed.values()]
        stp = [_smooth(np.array([r[5] for r in rows], float), win) for rows in by_seed.values()]
        for ax, ser in zip(axes, (ret, stp)):
            m, lo, hi = band(ser)
            x = np.arange(1, len(m) + 1)
            line, = ax.plot(x, m, label=res["method"])
            ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.15)
    p = PAPER_REPORTED["descriptor two (paper20)"]
    axes[0].axhline(p["total_reward_converged"], color="k", ls=":", lw=1,
                    label="paper, descriptor two (read off)")
    axes[1].axhline(p["steps_to_target_converged"], color="k", ls=":", lw=1,
                    label="paper, descriptor two (read off)")
    axes[0].set_ylabel("total reward per episode")
    axes[1].set_ylabel("steps to target per episode")
    for ax in axes:
        ax.set_xlabel("episode (per seed; mean over seeds, band = min..max, 20-episode average)")
        ax.set_xscale("log")
        ax.legend(fontsize=7)
    fig.suptitle("paper-style curves (Figs. 14-17 layout)")
    fig.tight_layout()
    fig.savefig(out / "paper_figure.png", dpi=120)
    plt.close(fig)


# --------------------------------------------------------------------------- command


def _protocol(args, method: str, budget: int) -> dict:
    """What a method's result file must record to be reused: its seeds, evaluation
    interval and budget (its own where ``--seeds-of`` / ``--eval-every-of`` /
    ``--budget-of`` name it) and the evaluation set."""
    proto = {"seeds": args.seeds_of.get(method, args.seeds),
             "eval_every": args.eval_every_of.get(method, args.eval_every),
             "eval_n": args.eval_n, "lesion_seed": args.lesion_seed, "budget": budget,
             "smoke": bool(args.smoke)}
    if args.seed_offset:  # absent at 0, as in the files written before the flag existed
        proto["seed_offset"] = args.seed_offset
    if args.split == "test":  # the other splits are seeds and lesions, recorded above
        proto["split"] = args.split
    return proto


def _parse(args) -> tuple[list[str], dict, str | None]:
    """The methods, their budgets, and a note for stderr once everything is valid."""
    note = None
    _resolve_split(args)
    if args.methods is None:  # every method; SB3's only where its extra is installed
        from lapjax.bench import sb3_peer

        have_sb3 = sb3_peer.available()
        args.methods = ",".join(m for m in DEFAULT_METHODS if m not in SB3_VARIANTS or have_sb3)
        if not have_sb3:
            note = f"{', '.join(SB3_VARIANTS)} left out: {sb3_peer.INSTALL_HINT}"
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    cpus = os.cpu_count() or 1
    if not 1 <= args.sb3_workers <= cpus:
        raise InputError(f"--sb3-workers: got {args.sb3_workers}, allowed 1..{cpus} (the CPU "
                         "count)")
    bad = [m for m in methods if m not in ALL_METHODS]
    if bad or not methods:
        raise InputError(f"--methods: got {args.methods!r}, allowed a comma-separated subset of "
                         f"{', '.join(ALL_METHODS)}")
    wants_sb3 = [m for m in methods if m in SB3_VARIANTS]
    if wants_sb3:
        from lapjax.bench import sb3_peer

        sb3_peer.require(wants_sb3[0])
    for name in ("seeds", "eval_every", "eval_n", "budget"):
        v = getattr(args, name)
        if v < 1:
            raise InputError(f"--{name.replace('_', '-')}: got {v}, allowed >= 1")
    if args.lesion_seed < 0:
        raise InputError(f"--lesion-seed: got {args.lesion_seed}, allowed >= 0")
    args.peer_overrides = {}
    for item in args.peer_set:
        from lapjax.bench import peers

        m, _, kv = item.partition(":")
        k, eq, v = kv.partition("=")
        if m not in PEER_METHODS or not eq or not k.strip() or not v.strip():
            raise InputError(f"--peer-set: got {item!r}, allowed METHOD:KEY=VALUE with METHOD "
                             f"in {', '.join(PEER_METHODS)}")
        k = k.strip()
        if m in SB3_VARIANTS:
            from lapjax.bench import sb3_peer

            if k not in sb3_peer.SB3_DEFAULTS or k == "algo":
                raise InputError(f"--peer-set: got {item!r}, allowed keys of {m}: "
                                 f"{', '.join(k for k in sb3_peer.SB3_DEFAULTS if k != 'algo')}")
            args.peer_overrides.setdefault(m, {})[k] = presets.parse_value(v)
            continue
        refused = peers._OWNED | {"descriptor"}  # brax keywords train_peer sets itself
        if k in refused:
            raise InputError(f"--peer-set: got {item!r}, allowed keys other than "
                             f"{', '.join(sorted(refused))}")
        args.peer_overrides.setdefault(m, {})[k] = presets.parse_value(v)
    budgets = _per_method(args.budget_of, "--budget-of", "STEPS")
    args.seeds_of = _per_method(args.seeds_of, "--seeds-of", "N")
    args.eval_every_of = _per_method(args.eval_every_of, "--eval-every-of", "STEPS")
    top = max([args.seeds, *(n for m, n in args.seeds_of.items() if m in methods)])
    if not 0 <= args.seed_offset <= settings_table.SEED_MAX - top + 1:
        raise InputError(f"--seed-offset: got {args.seed_offset}, allowed 0.."
                         f"{settings_table.SEED_MAX - top + 1} with {top} seeds")
    if args.split == "test":
        splits.check_ledger(args.ledger)
        budgets = {m: test_budget(m)[0] for m in methods}
        args.eval_every_of = {m: test_budget(m)[1] for m in methods}
    else:
        splits.check_sealed(args.seed_offset, top, args.lesion_seed,
                            "--seed-offset/--seeds/--lesion-seed")
    return methods, budgets, note


def test_budget(method: str) -> tuple[int, int]:
    """(env steps, evaluation interval) of a method on the test split."""
    on_policy = method in PEER_VARIANTS and PEER_VARIANTS[method][0] == "ppo"
    return splits.TEST_BUDGET["ppo" if on_policy else "off-policy"]


#: the flags the test split fixes itself (its seeds, lesions, budgets and intervals, the
#: evaluation set's size, the methods' settings and their scale)
_TEST_FIXED = ("seeds", "seed_offset", "lesion_seed", "budget", "budget_of", "seeds_of",
               "eval_every", "eval_every_of", "eval_n", "peer_set", "smoke")
#: the defaults of the flags a split leaves to the command line
_DEFAULTS = {"seeds": 5, "eval_every": 10_000, "budget": 24_000, "eval_n": 1000,
             "seed_offset": 0, "lesion_seed": 0}


def _resolve_split(args) -> None:
    """``--split``: its seeds and lesion seed (and on the test split its seed count); the
    flags it fixes are refused beside it, and the test split needs ``--methods``.
    Without it (or where a split leaves a flag free): the defaults."""
    if args.split is not None:
        fixed = ("seed_offset", "lesion_seed") if args.split != "test" else _TEST_FIXED
        given = [k for k in fixed if getattr(args, k) not in (None, [], False)]
        if given:
            flag = "--" + given[0].replace("_", "-")
            what = ("seeds, lesions, budgets and settings" if args.split == "test"
                    else "seeds and lesions")
            raise InputError(f"{flag}: got {getattr(args, given[0])}, allowed only without "
                             f"--split {args.split} (the split sets its {what})")
        if args.split == "test" and args.methods is None:
            raise InputError("--methods: got none, allowed the methods to run once on the "
                             "test split (--split test never runs every method by default)")
        args.seed_offset = splits.SPLITS[args.split]["seed_offset"]
        args.lesion_seed = splits.SPLITS[args.split]["lesion_seed"]
        if args.split == "test":
            args.seeds = splits.TEST_SEEDS
    for k, v in _DEFAULTS.items():
        if getattr(args, k) is None:
            setattr(args, k, v)


def _per_method(items: list[str], flag: str, what: str) -> dict[str, int]:
    """``METHOD=VALUE`` items of a repeatable per-method flag as {method: positive int}."""
    out = {}
    for item in items:
        m, _, v = item.partition("=")
        if m not in ALL_METHODS or not (v.isascii() and v.isdigit()) or int(v) < 1:
            raise InputError(f"{flag}: got {item!r}, allowed METHOD={what} with METHOD in "
                             f"{', '.join(ALL_METHODS)} and {what} >= 1")
        out[m] = int(v)
    return out


def run(args) -> int:

    methods, budgets, note = _parse(args)
    if args.smoke:
        args.eval_every, args.eval_n = min(args.eval_every, 1000), min(args.eval_n, 16)
        args.eval_every_of = {m: min(v, 1000) for m, v in args.eval_every_of.items()}
        args.budget = min(args.budget, 2000)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"--out: got {str(out)!r}, allowed a directory that can be created "
                         f"({e.strerror})") from None

    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    if note:  # only once every flag is valid: a refusal stays one line
        log(note)

    results = []
    for m in methods:
        if m in PEER_METHODS:
            budget = budgets.get(m, 2000 if args.smoke else 100_000)
        else:
            s = method_settings(m, budget=args.budget, smoke=args.smoke)
            budget = budgets.get(m, 2000 if args.smoke else s["total_steps"])
        proto = _protocol(args, m, budget)
        seeds, eval_every = proto["seeds"], proto["eval_every"]
        path = out / (m.replace("/", "_") + ".json")
        # the settings file the method's run writes (JSON round trip)
        if m in PEER_METHODS:
            wanted = peer_settings(m, total_steps=budget, eval_every=eval_every,
                                   smoke=args.smoke, overrides=args.peer_overrides.get(m))
        else:
            s = presets.apply_overrides(s, {"total_steps": budget})
            wanted = json.loads(json.dumps(_jsonable(run_settings(
                s, seeds=seeds, eval_every=eval_every, eval_n=args.eval_n,
                lesion_seed=args.lesion_seed, seed_offset=args.seed_offset))))
        if path.exists():
            old = json.loads(path.read_text())
            # reused only if it ran the settings the method has now (a preset or peer
            # default edited since would otherwise report the old numbers under its name)
            if old.get("protocol") == proto and old.get("settings") == wanted:
                log(f"{m}: finished earlier with the same protocol and settings, reusing {path}")
                # strict JSON stored an undefined statistic (NaN) as null
                old["curves"] = {int(k): _nan_for_null(v) for k, v in old["curves"].items()}
                old["method"] = m  # its settings are this method's, whatever it was called then
                old["episodes"] = [[m] + row[1:] for row in old.get("episodes", [])]
                results.append(old)
                continue
            log(f"{m}: {path} is from another protocol or other settings; running it again")
        log(f"{m}: {seeds} seeds x {budget} env steps")

        def record(status: str) -> None:
            if args.split == "test":  # every look at the sealed split is a ledger line
                splits.append(args.ledger, splits.ledger_row(
                    status, m, wanted, budget=budget, eval_every=eval_every,
                    smoke=args.smoke, eval_n=args.eval_n, seeds=seeds))

        # a peer trains one seed after another and keeps each finished one here, so an
        # interrupted run goes on from its last finished seed: a "resumed" line (each
        # seed still meets the test split once)
        seed_dir = path.with_suffix(".seeds")
        key = {"protocol": proto, "settings": wanted}
        done = (stored_seeds(seed_dir, range(args.seed_offset, args.seed_offset + seeds), key)
                if m in PEER_METHODS else {})
        if done:
            log(f"{m}: seeds {', '.join(map(str, done))} finished earlier ({seed_dir}); "
                "going on")
        # before it starts: an interrupted run is recorded too
        record("resumed" if done else "started")
        if m in PEER_METHODS:
            res = run_peer(m, seeds=seeds, eval_every=eval_every, eval_n=args.eval_n,
                           lesion_seed=args.lesion_seed, total_steps=budget, smoke=args.smoke,
                           seed_offset=args.seed_offset, log=log,
                           overrides=args.peer_overrides.get(m), done=done,
                           on_seed=functools.partial(store_seed, seed_dir, key),
                           sb3_workers=args.sb3_workers)
        else:
            res = run_lapjax(m, s, seeds=seeds, eval_every=eval_every,
                             eval_n=args.eval_n, lesion_seed=args.lesion_seed,
                             seed_offset=args.seed_offset, log=log)
        res["protocol"] = proto
        res["settings_hash"] = splits.settings_hash(wanted)
        record("finished")
        tmp = path.with_suffix(".tmp")
        tmp.write_text(jsonout.dumps(res))
        tmp.replace(path)
        shutil.rmtree(seed_dir, ignore_errors=True)  # its seeds are in the method's file now
        results.append(res)

    # each row says its own protocol: with --seeds-of / --eval-every-of / --budget-of the
    # methods of one invocation differ in seeds, evaluation interval and budget
    rows = [{**summarize_method(r), "protocol": r["protocol"],
             **({"settings_hash": r["settings_hash"]} if "settings_hash" in r else {})}
            for r in results]
    from lapjax.runs.devices import device_record

    report = {"device": device_record(),
              # the invocation's flags; a method's own seeds, interval and budget are in
              # its row's "protocol"
              "protocol": {**({"split": args.split} if args.split == "test" else {}),
                           "seeds": args.seeds, "seed_offset": args.seed_offset,
                           "eval_every": args.eval_every,
                           "eval_n": args.eval_n, "lesion_seed": args.lesion_seed,
                           "task": "5 mm / 0.05 rad per step / 600 steps, random lesions",
                           "smoke": bool(args.smoke)},
              "methods": rows, "paper_reported": PAPER_REPORTED}
    report = jsonout.finite_or_none(report)
    write_tables(out, results)
    (out / "results.json").write_text(jsonout.dumps(report, indent=1))
    if not args.no_plot:
        plot(out, results)
    if args.json:
        print(jsonout.dumps(report, indent=1))
    else:
        print(table(rows))
        print(f"-> {out}/results.json, curves.csv, episodes.csv"
              + ("" if args.no_plot else ", efficiency.png, paper_figure.png"))
    return 0
