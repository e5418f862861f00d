"""One tuning protocol for every method of the benchmark, fixed before any of its runs.

Every method gets :data:`N_CONFIGS` configurations, the first points of one scrambled
Sobol sequence (``scipy.stats.qmc.Sobol``, seed :data:`SOBOL_SEED`) mapped onto its
documented space (:data:`SPACES`: the discount and learning rate for all; update-to-data
ratio, width, τ, n-step and relabelling where the method has them; envs and epochs for
PPO), trained on the development split (seeds 0-1, lesion seed 0) at one budget per kind
(:data:`BUDGET`) and scored by :func:`score`: the mean over seeds of the success at a
quarter, half, three quarters and all of the budget, interpolated between evaluations (a
discrete area under the success curve).  The winner is the best score (ties: the higher final success, then the lower
index).  lapjax's agents run as ``lapjax sweep`` files (:func:`sweep_text`), the peers
through :func:`lapjax.bench.sample_efficiency.run_peer`; ``benchmarks/tune.py`` plans,
runs and scores, and writes the winners (:data:`WINNERS`) that the benchmark's ``-tuned``
methods train (:func:`tuned_methods`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

N_CONFIGS = 8
SOBOL_SEED = 43
TUNE_SEEDS = 2  # development seeds 0 .. TUNE_SEEDS - 1
TUNE_LESION_SEED = 0
#: (env steps, evaluation interval) of a tuning run, per kind of method
BUDGET = {"off-policy": (20_000, 5_000), "ppo": (1_000_000, 50_000)}
CHECKPOINTS = (0.25, 0.5, 0.75, 1.0)  # fractions of the budget the score reads
WINNERS = Path(__file__).with_name("tuned.json")


@dataclass(frozen=True)
class Dim:
    """One searched knob: ``gap`` is log-uniform in ``1 - x`` (a discount), ``log``
    log-uniform, ``lin`` uniform, ``choice`` one of ``choices`` (equal shares of [0, 1))."""

    name: str
    kind: str
    lo: float = 0.0
    hi: float = 1.0
    choices: tuple = ()

    def value(self, u: float):
        if self.kind == "choice":
            return self.choices[min(int(u * len(self.choices)), len(self.choices) - 1)]
        if self.kind == "gap":  # 1 - x log-uniform between 1 - hi and 1 - lo
            a, b = math.log(1 - self.hi), math.log(1 - self.lo)
            return round(1 - math.exp(a + u * (b - a)), 6)
        if self.kind == "log":
            a, b = math.log(self.lo), math.log(self.hi)
            return float(f"{math.exp(a + u * (b - a)):.3g}")
        return round(self.lo + u * (self.hi - self.lo), 4)


GAMMA = Dim("gamma", "gap", 0.9, 0.99)
LR = Dim("lr", "log", 1e-4, 3e-3)
TAU = Dim("tau", "log", 0.002, 0.05)
UTD = Dim("utd", "choice", choices=(1, 2, 4))
WIDTH = Dim("width", "choice", choices=(128, 256))
N_STEP = Dim("n_step", "choice", choices=(1, 3))
HER = Dim("her_ratio", "lin", 0.5, 0.9)
SPACES: dict[str, tuple[Dim, ...]] = {
    # lapjax's agents with the efficient recipe (16 envs, HER replay, LayerNorm critics,
    # the discount's gap halving over the run, log reward with action cost 0.05)
    "td3": (GAMMA, LR, TAU, UTD, WIDTH, N_STEP, HER),
    "sac": (GAMMA, LR, TAU, UTD, WIDTH, N_STEP, HER),
    "crossq": (GAMMA, LR, UTD, WIDTH, N_STEP, HER),  # no target networks: no τ
    "brax-sac": (GAMMA, LR, TAU, UTD, WIDTH),
    "brax-ppo": (GAMMA, LR, Dim("num_envs", "choice", choices=(128, 256, 512, 1024)),
                 Dim("epochs", "choice", choices=(2, 4, 8))),
    "sb3-td3-her": (GAMMA, LR, TAU, UTD, WIDTH,
                    Dim("n_sampled_goal", "choice", choices=(2, 4, 8))),
}
LAPJAX_AGENTS = ("td3", "sac", "crossq")
#: the benchmark method each peer's configurations change (its task: log + action cost)
PEER_BASE = {"brax-sac": "sac-utd-1", "brax-ppo": "ppo-256", "sb3-td3-her": "sb3-td3-her"}


def kind(method: str) -> str:
    return "ppo" if method == "brax-ppo" else "off-policy"


def draw(method: str, n: int = N_CONFIGS, seed: int = SOBOL_SEED) -> list[dict]:
    """The method's ``n`` configurations: the first ``n`` points of a scrambled Sobol
    sequence in as many dimensions as it has knobs, each mapped by its :class:`Dim`."""
    from scipy.stats import qmc

    if method not in SPACES:
        raise KeyError(method)
    dims = SPACES[method]
    pts = qmc.Sobol(len(dims), scramble=True, rng=seed).random(n)
    return [{d.name: d.value(float(u)) for d, u in zip(dims, p)} for p in pts]


def overrides(method: str, cfg: dict) -> dict:
    """A configuration as the method's own keys: lapjax settings over the ``efficient``
    preset, brax keywords over its base variant, SB3 settings over its defaults."""
    if method in LAPJAX_AGENTS:
        out = {"agent": method, "gamma": cfg["gamma"], "actor_lr": cfg["lr"],
               "critic_lr": cfg["lr"], "updates_per_iter": 16 * cfg["utd"],
               "hidden": (cfg["width"], cfg["width"]), "n_step": cfg["n_step"],
               "her_ratio": cfg["her_ratio"]}
        if method == "crossq":
            out["policy_delay"] = 3  # its published operating point
        else:
            out["tau"] = cfg["tau"]
        return out
    if method == "brax-sac":  # 16 envs: 16 updates per vector step is update-to-data 1
        return {"discounting": cfg["gamma"], "learning_rate": cfg["lr"], "tau": cfg["tau"],
                "grad_updates_per_step": 16 * cfg["utd"],
                "hidden": (cfg["width"], cfg["width"])}
    if method == "brax-ppo":  # 4 minibatches of num_envs / 4 envs x 20 steps
        return {"discounting": cfg["gamma"], "learning_rate": cfg["lr"],
                "num_envs": cfg["num_envs"], "batch_size": cfg["num_envs"] // 4,
                "num_updates_per_batch": cfg["epochs"]}
    if method == "sb3-td3-her":
        return {"gamma": cfg["gamma"], "learning_rate": cfg["lr"], "tau": cfg["tau"],
                "gradient_steps": cfg["utd"], "net_arch": [cfg["width"], cfg["width"]],
                "n_sampled_goal": cfg["n_sampled_goal"]}
    raise KeyError(method)


def sweep_text(method: str, i: int, cfg: dict) -> str:
    """The ``lapjax sweep`` file of a lapjax agent's configuration ``i``."""
    budget, every = BUDGET[kind(method)]
    # whole vector steps of the recipe's 16 envs: a chunk of 4,992 env steps is one
    # evaluation interval, so every chunk ends with an evaluation (the first at 4,992)
    every -= every % 16
    lines = [f"# Tuning protocol (lapjax.bench.tuning): {method}, configuration {i} of "
             f"{N_CONFIGS} (Sobol seed {SOBOL_SEED}): " + ", ".join(
                 f"{k} {v}" for k, v in cfg.items()),
             "# development seeds 0-1, lesion seed 0; written by `python benchmarks/tune.py "
             "plan`, run by `python benchmarks/tune.py run`.",
             'preset = "efficient"', f"seeds = {TUNE_SEEDS}", "", "[set]",
             "seed_offset = 0", f"lesion_seed = {TUNE_LESION_SEED}",
             f"total_steps = {budget}", f"chunk_steps = {every}", f"eval_every = {every}"]
    for k, v in overrides(method, cfg).items():
        val = f'"{v}"' if isinstance(v, str) else (f"[{v[0]}, {v[1]}]" if isinstance(v, tuple)
                                                   else repr(v))
        lines.append(f"{k} = {val}")
    return "\n".join(lines) + "\n"


def score(curves: dict[int, list[tuple[float, float]]], budget: int) -> dict:
    """The protocol's score of one configuration: per seed the mean success at
    :data:`CHECKPOINTS` of the budget, each read off the seed's success curve by linear
    interpolation between the evaluations around it (brax evaluates at steps of its own,
    not at round numbers; a checkpoint more than 5 % outside the evaluated range is an
    error), then the mean over seeds; ``final`` the mean success at the budget."""
    import numpy as np

    per_seed, finals = [], []
    for seed in sorted(curves):
        pts = sorted(curves[seed])
        xs, ys = np.array([p[0] for p in pts], float), np.array([p[1] for p in pts], float)
        vals = []
        for f in CHECKPOINTS:
            x = f * budget
            if x < xs[0] - 0.05 * x or x > xs[-1] + 0.05 * x:
                raise ValueError(f"seed {seed}: no evaluation within 5 % of {x:.0f} env steps")
            vals.append(float(np.interp(x, xs, ys)))
        per_seed.append(sum(vals) / len(vals))
        finals.append(vals[-1])
    return {"score": sum(per_seed) / len(per_seed), "per_seed": per_seed,
            "final": sum(finals) / len(finals), "seeds": len(per_seed)}


def winner(scores: list[dict]) -> int:
    """Index of the best configuration: highest score, then final success, then lowest
    index."""
    return min(range(len(scores)), key=lambda i: (-scores[i]["score"], -scores[i]["final"], i))


#: the benchmark method of each tuned method
TUNED_NAMES = {m: f"{m}-tuned" for m in SPACES}


def tuned_methods(path: Path = WINNERS) -> dict[str, tuple[str, dict]]:
    """``{benchmark method: (tuned method, its overrides)}`` from the winners file
    (``{}`` before any tuning has been scored)."""
    if not path.exists():
        return {}
    data = json.loads(path.read_text())
    out = {}
    for m, w in data.items():
        ov = overrides(m, w["config"])
        out[TUNED_NAMES[m]] = (m, ov)
    return out
