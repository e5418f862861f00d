"""Training presets as data, and ``--set key=value`` overrides.

A *setting* is one flat ``dict`` of ``key -> value``; every key, its kind, range, default
and destination is declared once in the settings table, :mod:`lapjax.train.settings`
(which also validates).  A preset is the paper's setting (the table's defaults) with
some keys changed.  Three presets (:data:`PRESETS`):

* ``paper``: the paper's DDPG verbatim (docs/MODEL.md, "The learner"), 1.2M env steps a seed;
* ``fast``: TD3, 128x128, 64 envs with one update per vector step (update-to-data 1/64),
  Gaussian noise, γ 0.95, the ``fine`` descriptor, 2.4M env steps; the wall-time preset;
* ``efficient``: ``fast``'s TD3 at 16 envs with hindsight relabeling, 3-step returns,
  LayerNorm critics, update-to-data 4, γ rising from 0.9 to 0.95, the ``"log"`` reward with
  an action cost, 50k env steps; the sample-efficiency preset (each key: :data:`EFFICIENT`).

In words: docs/learners.md; what each was measured at and tried before: docs/results/presets.md.
"""

from __future__ import annotations

import ast
import copy
import itertools

from lapjax.errors import InputError
from lapjax.train import settings

#: the paper's DDPG verbatim: every key of the settings table at its default
PAPER: dict = settings.defaults()

FAST: dict = {
    **PAPER,
    "descriptor": "fine",
    "hidden": (128, 128),
    "action_layer": 0,
    "batch_norm": False,
    "init": "lecun",
    "td3": True,
    "policy_delay": 2,
    "exploration": "gaussian",
    "num_envs": 64,  # fresh data per update: 64 envs x 1 update per vector step
    "batch_size": 256,
    "buffer_size": 200_000,
    "replay": "ring",
    "updates_per_iter": 1,
    "update_every": 1,
    "warmup_steps": 5_000,
    "task_pool": 256,
    "total_steps": 2_400_000,  # 37.5k updates
    "chunk_steps": 400_000,
    "seeds": 1,
    "eval_every": 400_000,
    "actor_lr": 1e-3,
    "critic_lr": 1e-3,
    "tau": 0.005,
    "gamma": 0.95,
    "critic_l1": 0.0,
    "critic_l2": 0.0,
    "noise_std": 0.2,
}

EFFICIENT: dict = {
    **FAST,
    "num_envs": 16,
    "gamma": 0.9,  # earlier discounts and ratios: docs/results/presets.md
    "gamma_gap_final": 0.5,  # γ 0.9 -> 0.95 over the run
    "reward": "log",  # the paper reward on a log-distance scale (lapjax.env.rewards)
    "env.action_cost": 0.05,  # - 0.05 * mean(a^2) per step: damps the +a/-a chatter at the goal
    "replay": "her",
    "her_ratio": 0.8,
    "layer_norm": True,
    "eval_actor": "target",
    "hidden": (128, 128),
    "updates_per_iter": 64,  # 16 envs: update-to-data ratio 4
    "n_step": 3,  # 3-step returns over the stored episode, for the relabeled goal too
    "warmup_steps": 2_000,
    "buffer_size": 100_000,
    "total_steps": 50_000,
    "chunk_steps": 10_000,
    "eval_every": 10_000,
}

PRESETS: dict[str, dict] = {"paper": PAPER, "fast": FAST, "efficient": EFFICIENT}

def preset(name: str) -> dict:
    if name not in PRESETS:
        raise InputError(f"--preset: got {name!r}, allowed {', '.join(sorted(PRESETS))}")
    return copy.deepcopy(PRESETS[name])


def parse_value(text: str):
    """``--set`` value: a Python/TOML-ish literal (1e-3, 64, true, (256, 256), fast)."""
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def parse_sets(items: list[str] | None) -> dict:
    out = {}
    for item in items or []:
        if "=" not in item:
            raise InputError(f"--set: got {item!r}, allowed key=value")
        k, v = item.split("=", 1)
        out[k.strip()] = parse_value(v)
    return out


def apply_overrides(base: dict, overrides: dict, flag: str = "--set") -> dict:
    """``base`` with ``overrides`` (keys of the settings table), validated."""
    static, numeric = settings.STATIC, settings.NUMERIC
    s = dict(base)
    for k, v in overrides.items():
        if k not in static and k not in numeric and not k.startswith("env."):
            raise InputError(f"{flag}: got unknown key {k!r}, allowed "
                             f"{', '.join(sorted(static | numeric))} or env.<EnvParams field>")
        if (k in numeric or k.startswith("env.")) and isinstance(v, (list, tuple)):
            raise InputError(f"{k}: got {v!r}, allowed one number ({flag}); a list of values "
                             "is a sweep: put it in a sweep file's [grid] (lapjax sweep)")
        s[k] = v
    settings.check_agent_keys(overrides, settings.value(s, "agent"), flag)
    return settings.validate(s)


def grid_points(grid: dict[str, list], zipped=()) -> list[dict]:
    """Cartesian product of a grid, in key order; [{}] for an empty grid.  The keys named
    in ``zipped`` (equal-length lists) are one axis of the product, at the place of the
    first of them: their value ``i`` together make point ``i`` of that axis."""
    if not grid:
        return [{}]
    zipped = [k for k in grid if k in set(zipped)]
    axes = []  # (keys, [tuple of values per point])
    for k in grid:
        if k not in zipped:
            axes.append(((k,), [(v,) for v in grid[k]]))
        elif k == zipped[0]:
            axes.append((tuple(zipped), list(zip(*(grid[z] for z in zipped), strict=True))))
    points = []
    for combo in itertools.product(*(rows for _, rows in axes)):
        point = {}
        for (keys, _), vals in zip(axes, combo):
            point.update(zip(keys, vals))
        points.append(point)
    return points
