"""Training presets as data, ``--set key=value`` overrides, and validation.

A *setting* is one flat ``dict`` of ``key -> value``.  Keys are of three kinds:

* **static** (:data:`STATIC`): structure -- network shape, descriptor, reward name,
  buffer and batch size, env counts, budget.  Changing one compiles a new program.
* **numeric** (:data:`NUMERIC`): hyperparameters that become array leaves of
  :class:`lapjax.train.program.HParams`; a sweep grid over them is a vmapped axis.
* ``env.<field>``: a numeric field of :class:`lapjax.env.laparoscope.EnvParams` (reward weights:
  ``env.success_bonus``, ``env.distance_weight``, ...).  The task defaults
  (tolerances, joint step, initial joints) stay as they are in both presets.

Three presets (:data:`PRESETS`):

* ``paper``: the paper's DDPG verbatim (docs/MODEL.md §7); budget 2000 episodes x 600 steps
  taken as its upper bound, 1.2M env steps per seed (episodes end early on success);
* ``fast``: TD3, 256x256, 16 envs, Gaussian noise, the ``fine`` descriptor, 800k env
  steps; the wall-time preset;
* ``efficient``: ``fast``'s TD3 with hindsight relabeling (``replay = "her"``,
  ``her_ratio`` 0.8, :mod:`lapjax.agents.her`), 3-step returns (``n_step`` 3), LayerNorm
  critics, update-to-data ratio 2 (32 updates per vector step of 16 envs), 128x128, the
  Polyak-averaged actor evaluated (``eval_actor = "target"``), the ``"log"`` reward
  (:mod:`lapjax.env.rewards`) with an action cost (``env.action_cost`` 0.05), 100k env steps
  (2,000 of warm-up); the sample-efficiency preset (``lapjax bench sample-efficiency``).

What each was measured at, what was tried before it and with which command:
``docs/results/presets.md``.
"""

from __future__ import annotations

import ast
import copy
import itertools
import math

from lapjax.errors import InputError

PAPER: dict = {
    # env (static)
    "descriptor": "paper20",
    "reward": "paper",
    "episode_length": 600,
    # network (static)
    "hidden": (900, 900, 60),
    "action_layer": 2,
    "batch_norm": True,
    "init": "paper",
    "td3": False,
    "policy_delay": 1,
    # acting / replay (static)
    "exploration": "eps",
    "num_envs": 1,
    "batch_size": 16,
    "buffer_size": 60_000,
    "replay": "ring",  # brax's queue re-rolls the whole buffer per insert: see bench learner
    "updates_per_iter": 1,
    "update_every": 1,
    "warmup_steps": 16,
    "task_pool": 0,
    # budget (static)
    "total_steps": 2000 * 600,
    "chunk_steps": 12_000,
    "seeds": 10,
    "seed_offset": 0,  # runs use seeds seed_offset .. seed_offset + seeds - 1
    "eval_n": 1000,
    "eval_every": 120_000,
    "lesion_seed": 0,
    "eval_actor": "online",  # evaluate the online actor or its Polyak average ("target")
    # numeric (vmappable)
    "actor_lr": 1e-5,
    "critic_lr": 1e-5,
    "tau": 0.01,
    "gamma": 0.9,
    "critic_l1": 0.1,
    "critic_l2": 1e-3,
    "actor_l2": 0.0,
    "eps_start": 1.0,
    "eps_end": 0.1,
    "eps_decay_episodes": 100.0,
    "noise_std": 0.1,
    "lr_final": 1.0,  # 1 = constant learning rates (the paper)
    "noise_final": 1.0,  # 1 = constant Gaussian exploration std
    "ou_theta": 0.15,  # exploration "ou": mean reversion (correlation ~1/theta steps)
    "target_noise": 0.2,
    "target_noise_clip": 0.5,
    "her_ratio": 0.0,  # replay "her": fraction of sampled transitions given a hindsight goal
    "layer_norm": False,  # LayerNorm after every critic hidden layer
    # actor smoothness penalties (CAPS, lapjax.agents.ddpg.DDPG.actor_loss): static switch,
    # numeric weights (a sweep grid may vary them) and the spatial perturbation std
    "action_smoothing": False,
    "smooth_temporal": 0.0,
    "smooth_spatial": 0.0,
    "smooth_sigma": 0.05,
}

FAST: dict = {
    **PAPER,
    "descriptor": "fine",
    "hidden": (256, 256),
    "action_layer": 0,
    "batch_norm": False,
    "init": "lecun",
    "td3": True,
    "policy_delay": 2,
    "exploration": "gaussian",
    "num_envs": 16,
    "batch_size": 256,
    "buffer_size": 200_000,
    "replay": "ring",
    "updates_per_iter": 1,
    "update_every": 1,
    "warmup_steps": 5_000,
    "task_pool": 256,
    "total_steps": 800_000,
    "chunk_steps": 100_000,
    "seeds": 1,
    "eval_every": 400_000,
    "actor_lr": 1e-3,
    "critic_lr": 1e-3,
    "tau": 0.005,
    "gamma": 0.98,
    "critic_l1": 0.0,
    "critic_l2": 0.0,
    "noise_std": 0.2,
}

EFFICIENT: dict = {
    **FAST,
    "reward": "log",  # the paper reward on a log-distance scale (lapjax.env.rewards)
    "env.action_cost": 0.05,  # - 0.05 * mean(a^2) per step: damps the +a/-a chatter at the goal
    "replay": "her",
    "her_ratio": 0.8,
    "layer_norm": True,
    "eval_actor": "target",
    "hidden": (128, 128),
    "updates_per_iter": 32,  # 16 envs: update-to-data ratio 2
    "n_step": 3,  # 3-step returns over the stored episode, for the relabeled goal too
    "warmup_steps": 2_000,
    "buffer_size": 100_000,
    "total_steps": 100_000,
    "chunk_steps": 10_000,
    "eval_every": 10_000,
}

PRESETS: dict[str, dict] = {"paper": PAPER, "fast": FAST, "efficient": EFFICIENT}

STATIC = {
    "descriptor", "reward", "episode_length", "hidden", "action_layer", "batch_norm",
    "init", "td3", "policy_delay", "layer_norm", "action_smoothing", "exploration", "num_envs",
    "batch_size", "buffer_size", "replay", "updates_per_iter", "update_every", "warmup_steps",
    "task_pool", "total_steps", "chunk_steps", "seeds", "seed_offset", "eval_n", "eval_every",
    "lesion_seed", "eval_actor", "n_step", "run_block", "train_episode_length",
}
NUMERIC = {
    "actor_lr", "critic_lr", "tau", "gamma", "critic_l1", "critic_l2", "actor_l2",
    "eps_start", "eps_end", "eps_decay_episodes", "noise_std", "target_noise",
    "target_noise_clip", "lr_final", "noise_final", "ou_theta", "her_ratio",
    "smooth_temporal", "smooth_spatial", "smooth_sigma",
}

_INT_MIN1 = {"episode_length", "num_envs", "batch_size", "buffer_size", "updates_per_iter",
             "update_every", "total_steps", "chunk_steps", "seeds", "eval_n", "eval_every",
             "policy_delay", "n_step"}
_INT_MIN0 = {"action_layer", "warmup_steps", "task_pool", "lesion_seed", "seed_offset",
             "run_block", "train_episode_length"}
_BOOL = {"batch_norm", "td3", "layer_norm", "action_smoothing"}
_CHOICES = {"init": ("paper", "lecun"), "exploration": ("eps", "gaussian", "ou"),
            "replay": ("brax", "ring", "her"), "eval_actor": ("online", "target")}
_POSITIVE = {"actor_lr", "critic_lr", "tau", "target_noise_clip"}
_NONNEG = {"critic_l1", "critic_l2", "actor_l2", "eps_decay_episodes", "noise_std",
           "target_noise", "smooth_temporal", "smooth_spatial", "smooth_sigma"}
_UNIT = {"eps_start", "eps_end", "tau", "lr_final", "noise_final", "her_ratio"}
_POSITIVE_UNIT = {"ou_theta"}


# keys a setting may leave out, at the value they have then (added after results were
# recorded without them); canonical() drops them at that value, so a setting compares
# equal to the same setting recorded before the key existed
OPTIONAL_DEFAULTS = {"n_step": 1, "run_block": 0, "train_episode_length": 0}


def canonical(s: dict) -> dict:
    """``s`` without the optional keys that are at their default (:data:`OPTIONAL_DEFAULTS`)."""
    return {k: v for k, v in s.items()
            if not (k in OPTIONAL_DEFAULTS and v == OPTIONAL_DEFAULTS[k])}


def env_fields() -> list[str]:
    """Numeric EnvParams fields settable as ``env.<field>``."""
    from lapjax.env.laparoscope import EnvParams

    return [f for f in EnvParams.__dataclass_fields__ if f != "planner"]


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


def apply_overrides(settings: dict, overrides: dict, flag: str = "--set") -> dict:
    s = dict(settings)
    for k, v in overrides.items():
        if k not in STATIC and k not in NUMERIC and not k.startswith("env."):
            raise InputError(f"{flag}: got unknown key {k!r}, allowed "
                             f"{', '.join(sorted(STATIC | NUMERIC))} or env.<EnvParams field>")
        if (k in NUMERIC or k.startswith("env.")) and isinstance(v, (list, tuple)):
            raise InputError(f"{k}: got {v!r}, allowed one number ({flag}); a list of values "
                             "is a sweep: put it in a sweep file's [grid] (lapjax sweep)")
        s[k] = v
    return validate(s)


def validate(s: dict) -> dict:
    """Type-check and range-check a full setting; returns a normalised copy."""
    s = dict(s)
    for k in list(s):
        v = s[k]
        if k in _BOOL:
            if not isinstance(v, bool):
                raise InputError(f"{k}: got {v!r}, allowed true or false")
        elif k in _INT_MIN1 or k in _INT_MIN0:
            if isinstance(v, float) and v.is_integer():
                v = int(v)
            if not isinstance(v, int) or isinstance(v, bool):
                raise InputError(f"{k}: got {v!r}, allowed an integer")
            lo = 1 if k in _INT_MIN1 else 0
            if v < lo:
                raise InputError(f"{k}: got {v}, allowed >= {lo}")
            s[k] = v
        elif k in _CHOICES:
            if v not in _CHOICES[k]:
                raise InputError(f"{k}: got {v!r}, allowed {', '.join(_CHOICES[k])}")
        elif k == "hidden":
            if isinstance(v, int) and not isinstance(v, bool):
                v = (v,)
            if not isinstance(v, (list, tuple)) or not v or not all(
                isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in v
            ):
                raise InputError(f"hidden: got {v!r}, allowed a list of positive integers")
            s[k] = tuple(int(h) for h in v)
        elif k in ("descriptor", "reward"):
            if not isinstance(v, str):
                raise InputError(f"{k}: got {v!r}, allowed a name")
        elif k in NUMERIC or k.startswith("env."):
            vals = v if isinstance(v, (list, tuple)) else [v]
            for x in vals:
                if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                    raise InputError(f"{k}: got {x!r}, allowed a finite number")
                if k in _POSITIVE and x <= 0:
                    raise InputError(f"{k}: got {x}, allowed > 0")
                if k in _NONNEG and x < 0:
                    raise InputError(f"{k}: got {x}, allowed >= 0")
                if k in _UNIT and not (0 <= x <= 1):
                    raise InputError(f"{k}: got {x}, allowed 0..1")
                if k in _POSITIVE_UNIT and not (0 < x <= 1):
                    raise InputError(f"{k}: got {x}, allowed 0 < {k} <= 1")
                if k == "gamma" and not (0 <= x < 1):
                    raise InputError(f"gamma: got {x}, allowed 0 <= gamma < 1")
            s[k] = float(v) if not isinstance(v, (list, tuple)) else v
    if s.get("action_smoothing") and s.get("batch_norm"):
        raise InputError("action_smoothing: got true with batch_norm = true, allowed true only "
                         "with batch_norm = false (the smoothness terms need it off)")
    if not s.get("action_smoothing", False):
        for k in ("smooth_temporal", "smooth_spatial"):
            vals = s.get(k, 0.0)
            if any(x != 0 for x in _each(vals)):
                raise InputError(f"{k}: got {vals}, allowed 0 unless action_smoothing = true "
                                 "(without it the smoothness terms are not computed)")
    if s.get("action_layer", 0) > len(s.get("hidden", ())):
        raise InputError(
            f"action_layer: got {s['action_layer']}, allowed 0..{len(s['hidden'])} (len(hidden))"
        )
    if "descriptor" in s:
        from lapjax.env import descriptors

        if s["descriptor"] not in descriptors.names():
            raise InputError(f"--descriptor: got {s['descriptor']!r}, allowed "
                             f"{', '.join(descriptors.names())}")
    if "reward" in s:
        from lapjax.env import rewards

        if s["reward"] not in rewards.names():
            raise InputError(f"--reward: got {s['reward']!r}, allowed {', '.join(rewards.names())}")
    bad_env = [k for k in s if k.startswith("env.") and k[4:] not in env_fields()]
    if bad_env:
        raise InputError(f"{bad_env[0]}: got an unknown env field, allowed "
                         f"env.<{'|'.join(env_fields())}>")
    n_step = s.get("n_step", OPTIONAL_DEFAULTS["n_step"])
    if n_step != 1 and s.get("replay") != "her":
        raise InputError(f"n_step: got {n_step} with replay {s.get('replay')!r}, allowed 1 "
                         "unless replay = her (n-step returns need each episode stored in "
                         "time order)")
    ep = s.get("episode_length", 600)
    train_ep = s.get("train_episode_length", 0)
    if isinstance(train_ep, int) and isinstance(ep, int) and train_ep > ep:
        raise InputError(f"train_episode_length: got {train_ep}, allowed 0 (= episode_length) "
                         f"or 1 .. episode_length ({ep}): training may truncate earlier than "
                         "evaluation, not later")
    train_ep = train_ep or ep
    train_key = "episode_length" if train_ep == ep else "train_episode_length"
    if n_step > train_ep:
        raise InputError(f"n_step: got {n_step}, allowed 1 .. {train_key} ({train_ep})")
    if s.get("replay") == "her":
        hold = s.get("env.hold_steps", 1)
        if any(h != 1 for h in (hold if isinstance(hold, (list, tuple)) else [hold])):
            raise InputError(f"env.hold_steps: got {hold}, allowed 1 with replay 'her' (it "
                             "relabels exactly only with hold_steps = 1)")
        need = (2 * train_ep + 1) * s.get("num_envs", 1)
        if s.get("buffer_size", need) < need:
            raise InputError(f"buffer_size: got {s['buffer_size']}, allowed >= (2 * "
                             f"{train_key} + 1) * num_envs = {need} with replay 'her'")
    if s.get("buffer_size", 1) < s.get("num_envs", 1):
        raise InputError(f"buffer_size: got {s['buffer_size']}, allowed >= num_envs ({s['num_envs']})")
    _check_ranges(s)
    return s


# ------------------------------------------------------------------- ranges (docs/INPUTS.md)
INT_MAX = 2**31 - 1  # env steps, iterations and counters are int32 inside the program
SEED_MAX = 2**32 - 1  # PRNGKey seeds are uint32
MAX_TOTAL_STEPS = 2_000_000_000  # int32 env-step counters, with room for the last vector step
_ENV_POSITIVE = {"tol_fixed_point": 1.0, "tol_tip": 1.0, "max_step": math.pi}  # key: max
_ENV_NONNEG = {"step_cost", "action_cost"}


def _each(v) -> list:
    """The values a key takes: one, or every value of a sweep grid list."""
    return list(v) if isinstance(v, (list, tuple)) else [v]


def _env_default(field: str):
    import inspect

    from lapjax.env.laparoscope import EnvParams

    return inspect.signature(EnvParams.create).parameters[field].default


def _check_ranges(s: dict) -> None:
    """Upper bounds and cross-field rules of a setting (``validate`` did types and lower
    bounds); a key holding a list is a sweep grid axis, and every value is checked."""
    for k in sorted((_INT_MIN1 | _INT_MIN0) & set(s)):
        hi = {"seed_offset": SEED_MAX, "lesion_seed": SEED_MAX,
              "total_steps": MAX_TOTAL_STEPS}.get(k, INT_MAX)
        if s[k] > hi:
            raise InputError(f"{k}: got {s[k]}, allowed <= {hi}")
    if "seed_offset" in s and s["seed_offset"] + s.get("seeds", 1) - 1 > SEED_MAX:
        raise InputError(
            f"seed_offset: got {s['seed_offset']}, allowed 0..{SEED_MAX - s.get('seeds', 1) + 1} "
            f"with seeds = {s.get('seeds', 1)} (seeds seed_offset .. seed_offset + seeds - 1 "
            f"must fit uint32, <= {SEED_MAX})")
    if s.get("batch_size", 0) > s.get("buffer_size", INT_MAX):
        raise InputError(f"batch_size: got {s['batch_size']}, allowed <= buffer_size "
                         f"({s['buffer_size']})")
    # ---- env.<field>: one number each (a vector field gets it in every component)
    for x in _each(s.get("env.hold_steps", 1)):
        ep = s.get("episode_length", INT_MAX)
        if x != int(x) or not 1 <= x <= ep:
            raise InputError(f"env.hold_steps: got {x:g}, allowed an integer 1..episode_length "
                             f"({ep})")
    for f, hi in _ENV_POSITIVE.items():
        for x in _each(s.get("env." + f, _env_default(f))):
            if not 0 < x <= hi:
                raise InputError(f"env.{f}: got {x:g}, allowed 0 < {f} <= {hi:g}")
    for f in _ENV_NONNEG:
        for x in _each(s.get("env." + f, 0.0)):
            if x < 0:
                raise InputError(f"env.{f}: got {x:g}, allowed >= 0")
    for x in _each(s.get("env.shaping_gamma", 0.0)):
        if not 0 <= x <= 1:
            raise InputError(f"env.shaping_gamma: got {x:g}, allowed 0..1")
    for f in ("init_low", "init_high"):
        for x in _each(s.get("env." + f, 0.0)):
            if not -math.pi <= x <= math.pi:
                raise InputError(f"env.{f}: got {x:g}, allowed -pi..pi (rad)")
    for lo in _each(s.get("env.init_low", _env_default("init_low"))):
        for hi in _each(s.get("env.init_high", _env_default("init_high"))):
            if not lo < hi:
                raise InputError(f"env.init_low: got {lo:g}, allowed < env.init_high ({hi:g})")
    _check_lesion_box(s)


def _check_lesion_box(s: dict) -> None:
    """The lesion box ``[env.lesion_low, env.lesion_high]`` (a number sets all three
    components) must be non-empty, at z >= 0, and inside the env patient's abdomen
    (every corner strictly inside the ellipsoid of :meth:`PlannerParams.paper`)."""
    if "env.lesion_low" not in s and "env.lesion_high" not in s:
        return
    from lapjax.model.abdomen import solve_c_p
    from lapjax.model.planner import PlannerParams

    p = PlannerParams.paper()
    a, b, h, v = (float(getattr(p, k)) for k in ("a_p", "b_p", "h", "gas_volume"))
    c = float(solve_c_p(a, b, h, v))
    vec = lambda x: (float(x),) * 3 if not isinstance(x, tuple) else tuple(map(float, x))  # noqa: E731
    lows = _each(s["env.lesion_low"]) if "env.lesion_low" in s else [_env_default("lesion_low")]
    highs = _each(s["env.lesion_high"]) if "env.lesion_high" in s else [_env_default("lesion_high")]
    for lo_v in lows:  # a default is one (x, y, z) tuple, a set value one number or a grid
        for hi_v in highs:
            lo, hi = vec(lo_v), vec(hi_v)
            name = "env.lesion_low" if "env.lesion_low" in s else "env.lesion_high"
            shown = f"{name}: got {lo_v if name.endswith('low') else hi_v:g}"
            if not all(l_ < u for l_, u in zip(lo, hi)):
                raise InputError(f"{shown}, allowed lesion_low < lesion_high in x, y and z "
                                 f"(box {lo} .. {hi} m is empty)")
            if lo[2] < 0:
                raise InputError(f"{shown}, allowed a box at z >= 0 (the lesion lies under the "
                                 f"abdominal wall; box {lo} .. {hi} m)")
            far = max((x / a) ** 2 + (y / b) ** 2 + (z / c) ** 2
                      for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2]))
            if far >= 1.0:
                raise InputError(
                    f"{shown}, allowed a box inside the abdomen (x²/{a:g}² + y²/{b:g}² + "
                    f"z²/{c:.4f}² < 1 at every corner; box {lo} .. {hi} m)")


def grid_points(grid: dict[str, list]) -> list[dict]:
    """Cartesian product of a grid, in key order; [{}] for an empty grid."""
    if not grid:
        return [{}]
    keys = list(grid)
    return [dict(zip(keys, vals)) for vals in itertools.product(*(grid[k] for k in keys))]
