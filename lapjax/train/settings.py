"""The settings table: every key of a training setting, declared once.

A *setting* is one flat ``dict`` of ``key -> value`` (:mod:`lapjax.train.presets`).  Each
key is one :class:`Key` row of :data:`KEYS`: its kind (``static``: part of the compiled
program; ``numeric``: an array leaf of ``HParams``, sweepable as a vmapped axis; ``env``:
an :class:`~lapjax.env.laparoscope.EnvParams` field set as ``env.<field>``), its type and
range, its default (the paper's value, docs/MODEL.md, "The learner") and where it goes
(``Key.dest``: ``env``, ``network``, ``config``, ``update``, ``hparams``, ``budget``,
``runs`` or ``envparams``; what each feeds: docs/CONTRACTS.md, "Training").

:func:`validate` checks a setting against the table (one line per bad value, as
:class:`lapjax.errors.InputError`) and then the rules that tie keys together
(:func:`_cross_rules`, :func:`_check_ranges`, in one place).  The presets, the program's
builders, the sweep loader and docs/INPUTS.md (``python -m lapjax.train.settings``
writes its key tables; tests/test_settings.py fails when they drift) all read it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

from lapjax.errors import InputError

INT_MAX = 2**31 - 1  # env steps, iterations and counters are int32 inside the program
SEED_MAX = 2**32 - 1  # PRNGKey seeds are uint32
MAX_TOTAL_STEPS = 2_000_000_000  # int32 env-step counters, with room for the last vector step


@dataclass(frozen=True)
class Bound:
    """One range condition on a number: ``ok(x)``, else ``"<key>: got x, allowed <text>"``."""

    ok: Callable[[float], bool]
    text: str


POSITIVE = Bound(lambda x: x > 0, "> 0")
NONNEG = Bound(lambda x: x >= 0, ">= 0")
UNIT = Bound(lambda x: 0 <= x <= 1, "0..1")


@dataclass(frozen=True)
class Key:
    """One settings key.  ``type``: ``int`` (``lo`` .. ``hi``), ``bool``, ``float``
    (finite, and every one of ``bounds``), ``choice`` (one of ``choices``), ``name`` (a
    registered descriptor or reward), ``layers`` (a non-empty list of positive ints).
    ``optional``: left out of the presets; absent means ``default`` (keys added after
    results were recorded without them, so old run records still compare equal)."""

    name: str
    kind: str  # "static" | "numeric" | "env"
    type: str
    default: Any
    dest: str
    doc: str
    lo: int = 0
    hi: int = INT_MAX
    bounds: tuple[Bound, ...] = ()
    choices: tuple[str, ...] = ()
    optional: bool = False
    rule: str = ""  # a cross-field rule, for the docs (checked in _cross_rules/_check_ranges)
    agents: tuple[str, ...] = ()  # the agents the key belongs to; () = every agent


def _k(name, kind, type_, default, dest, doc, **kw) -> Key:
    return Key(name, kind, type_, default, dest, doc, **kw)


_I1, _I0 = {"lo": 1}, {"lo": 0}
_DDPG = ("ddpg", "td3")  # lapjax.agents.ddpg: DDPG, and DDPG with td3 = true
AGENTS = ("ddpg", "td3", "sac", "crossq")  # lapjax.agents.registry
KEYS: tuple[Key, ...] = (
    # ---- the agent (static)
    _k("agent", "static", "choice", "ddpg", "agent",
       "the learner (lapjax.agents.registry); `td3` is `ddpg` with `td3 = true`",
       choices=AGENTS, optional=True,
       rule="a key of one agent (the agents column) is refused with another"),
    # ---- env (static)
    _k("descriptor", "static", "name", "paper20", "env", "observation descriptor"),
    _k("reward", "static", "name", "paper", "env", "reward function"),
    _k("episode_length", "static", "int", 600, "env", "evaluation episode limit (steps)", **_I1),
    _k("train_episode_length", "static", "int", 0, "env",
       "training episode limit (steps); 0 = `episode_length`", **_I0, optional=True,
       rule="0 or 1 .. `episode_length`: training may truncate earlier than evaluation "
            "(bootstrapping through the limit), never later"),
    # ---- network (static)
    _k("hidden", "static", "layers", (900, 900, 60), "network", "hidden layer widths"),
    _k("action_layer", "static", "int", 2, "network",
       "critic hidden layer the action enters (0-based)", **_I0, rule="<= len(`hidden`)",
       agents=_DDPG),
    _k("batch_norm", "static", "bool", True, "network", "batch normalisation (the paper's)",
       agents=_DDPG),
    _k("init", "static", "choice", "paper", "network", "weight initialisation",
       choices=("paper", "lecun"), agents=_DDPG),
    _k("td3", "static", "bool", False, "network", "TD3: twin critics, target smoothing",
       agents=_DDPG),
    _k("policy_delay", "static", "int", 1, "network",
       "actor/target update every this many critic updates", **_I1, agents=_DDPG + ("crossq",)),
    # ---- acting and replay (static)
    _k("exploration", "static", "choice", "eps", "network", "behaviour noise",
       choices=("eps", "gaussian", "ou"), agents=_DDPG),
    _k("num_envs", "static", "int", 1, "config", "parallel envs per run", **_I1),
    _k("batch_size", "static", "int", 16, "config", "transitions per update", **_I1,
       rule="<= `buffer_size`"),
    _k("buffer_size", "static", "int", 60_000, "config", "replay capacity (transitions)",
       **_I1, rule=">= `num_envs`; replay `her`: >= (2 · training episode length + 1) · "
                   "`num_envs`"),
    _k("replay", "static", "choice", "ring", "config",
       "replay buffer (`her`: hindsight relabelling)", choices=("brax", "ring", "her")),
    _k("updates_per_iter", "static", "int", 1, "config",
       "gradient updates per vector step", **_I1),
    _k("update_every", "static", "int", 1, "config", "vector steps between update phases",
       **_I1),
    _k("warmup_steps", "static", "int", 16, "config", "env steps before the first update",
       **_I0),
    _k("task_pool", "static", "int", 0, "config",
       "planned lesions per chunk to reset from (0: plan at every reset)", **_I0),
    _k("n_step", "static", "int", 1, "config", "n-step returns", **_I1, optional=True,
       rule="<= the training episode length; > 1 only with replay `her` (n-step returns "
            "over the stored episode)"),
    _k("run_block", "static", "int", 0, "config",
       "runs computed side by side (0: auto, 1 on the CPU, 16 on a GPU/TPU)", **_I0,
       optional=True, rule="a run's numbers depend on it, not on how many runs share the "
                           "program (README, \"Reproducibility\")"),
    # ---- budget, runs and evaluation (static)
    _k("total_steps", "static", "int", 2000 * 600, "budget",
       "env steps per run, summed over its envs", **_I1, hi=MAX_TOTAL_STEPS),
    _k("chunk_steps", "static", "int", 12_000, "budget",
       "env steps per compiled chunk (a checkpoint after each)", **_I1),
    _k("seeds", "static", "int", 10, "runs", "seeds per grid point", **_I1),
    _k("seed_offset", "static", "int", 0, "runs",
       "first seed (runs use `seed_offset` .. `seed_offset + seeds - 1`)", **_I0,
       hi=SEED_MAX, rule="seed_offset + seeds - 1 <= 2³² − 1 (uint32 PRNG seeds)"),
    _k("stop_at_success", "static", "float", 0.0, "budget",
       "end the runs at the first evaluation where every run (a diverged one apart) has at "
       "least this success rate; 0: train the whole budget", bounds=(UNIT,), optional=True),
    _k("stop_at_ratio", "static", "float", 0.0, "budget",
       "with `stop_at_success`: every such run's median over its successful evaluation "
       "lesions of steps to target ÷ the IK minimum must also be at most this; 0: success "
       "alone", bounds=(NONNEG,), optional=True,
       rule="> 0 only with `stop_at_success` > 0"),
    _k("eval_n", "static", "int", 1000, "runs", "evaluation lesions", **_I1),
    _k("eval_every", "static", "int", 120_000, "budget", "env steps between evaluations",
       **_I1),
    _k("lesion_seed", "static", "int", 0, "runs", "seed of the evaluation lesion set", **_I0,
       hi=SEED_MAX),
    _k("eval_actor", "static", "choice", "online", "runs",
       "actor evaluated: online or its Polyak average", choices=("online", "target")),
    # ---- numeric (vmappable) and the last network switches
    _k("actor_lr", "numeric", "float", 1e-5, "update", "actor learning rate",
       bounds=(POSITIVE,)),
    _k("critic_lr", "numeric", "float", 1e-5, "update", "critic learning rate",
       bounds=(POSITIVE,)),
    _k("tau", "numeric", "float", 0.01, "update", "Polyak rate of the target networks",
       bounds=(POSITIVE, UNIT), agents=_DDPG + ("sac",)),
    _k("gamma", "numeric", "float", 0.9, "update", "discount",
       bounds=(Bound(lambda x: 0 <= x < 1, "0 <= gamma < 1"),)),
    _k("critic_l1", "numeric", "float", 0.1, "update", "L1 weight decay of Q",
       bounds=(NONNEG,), agents=_DDPG),
    _k("critic_l2", "numeric", "float", 1e-3, "update", "L2 weight decay of Q",
       bounds=(NONNEG,), agents=_DDPG),
    _k("actor_l2", "numeric", "float", 0.0, "update", "L2 weight decay of the actor",
       bounds=(NONNEG,), agents=_DDPG),
    _k("eps_start", "numeric", "float", 1.0, "hparams", "eps-greedy start", bounds=(UNIT,),
       agents=_DDPG),
    _k("eps_end", "numeric", "float", 0.1, "hparams", "eps-greedy end", bounds=(UNIT,),
       agents=_DDPG),
    _k("eps_decay_episodes", "numeric", "float", 100.0, "hparams",
       "episodes of the eps decay", bounds=(NONNEG,), agents=_DDPG),
    _k("noise_std", "numeric", "float", 0.1, "hparams", "Gaussian / OU exploration std",
       bounds=(NONNEG,), agents=_DDPG),
    _k("lr_final", "numeric", "float", 1.0, "hparams",
       "cosine learning-rate end fraction (1: constant)", bounds=(UNIT,)),
    _k("noise_final", "numeric", "float", 1.0, "hparams",
       "linear exploration-std end fraction (1: constant)", bounds=(UNIT,), agents=_DDPG),
    _k("gamma_gap_final", "numeric", "float", 1.0, "hparams",
       "linear end fraction of the discount's gap 1 - gamma (1: constant)",
       bounds=(Bound(lambda x: 0 < x <= 1, "0 < gamma_gap_final <= 1"),), optional=True),
    _k("ou_theta", "numeric", "float", 0.15, "hparams", "OU mean reversion (1: white)",
       bounds=(Bound(lambda x: 0 < x <= 1, "0 < ou_theta <= 1"),), agents=_DDPG),
    _k("target_noise", "numeric", "float", 0.2, "update", "TD3 target policy noise std",
       bounds=(NONNEG,), agents=_DDPG),
    _k("target_noise_clip", "numeric", "float", 0.5, "update", "TD3 target noise clip",
       bounds=(POSITIVE,), agents=_DDPG),
    _k("her_ratio", "numeric", "float", 0.0, "hparams",
       "replay `her`: fraction of sampled transitions relabelled", bounds=(UNIT,)),
    _k("layer_norm", "static", "bool", False, "network",
       "LayerNorm after every critic hidden layer", agents=_DDPG + ("sac",)),
    _k("action_smoothing", "static", "bool", False, "network",
       "CAPS smoothness terms in the actor loss", rule="needs `batch_norm = false`", agents=_DDPG),
    _k("smooth_temporal", "numeric", "float", 0.0, "update", "CAPS temporal weight",
       bounds=(NONNEG,), rule="non-zero only with `action_smoothing = true`", agents=_DDPG),
    _k("smooth_spatial", "numeric", "float", 0.0, "update", "CAPS spatial weight",
       bounds=(NONNEG,), rule="non-zero only with `action_smoothing = true`", agents=_DDPG),
    _k("smooth_sigma", "numeric", "float", 0.05, "update", "CAPS spatial perturbation std",
       bounds=(NONNEG,), agents=_DDPG),
    # ---- SAC and CrossQ (lapjax.agents.sac, lapjax.agents.crossq)
    _k("alpha_lr", "numeric", "float", 3e-4, "update", "learning rate of the entropy "
       "temperature (target entropy -|A|)", bounds=(POSITIVE,), optional=True,
       agents=("sac", "crossq")),
    _k("init_alpha", "numeric", "float", 1.0, "update", "initial entropy temperature",
       bounds=(POSITIVE,), optional=True, agents=("sac", "crossq")),
    _k("crossq_renorm_warmup", "static", "int", 100_000, "network",
       "critic updates during which batch renormalisation acts as batch norm", **_I0,
       optional=True, agents=("crossq",)),
    # ---- env.<field>: EnvParams (their defaults are EnvParams.create's)
    _k("env.lesion_low", "env", "float", None, "envparams", "lesion box, low corner (m)",
       rule="a non-empty box (low < high in x, y and z) at z ≥ 0 whose every corner is "
            "strictly inside the env patient's abdomen (the paper patient: a_p = 0.155, "
            "b_p = 0.145, c_p = 0.2270 m); default x, y ∈ [−0.08, 0.08], z ∈ [0, 0.08] m"),
    _k("env.lesion_high", "env", "float", None, "envparams", "lesion box, high corner (m)",
       rule="as `env.lesion_low`"),
    _k("env.init_low", "env", "float", None, "envparams", "initial joints, low (rad)",
       bounds=(Bound(lambda x: -math.pi <= x <= math.pi, "-pi..pi (rad)"),),
       rule="< `env.init_high`"),
    _k("env.init_high", "env", "float", None, "envparams", "initial joints, high (rad)",
       bounds=(Bound(lambda x: -math.pi <= x <= math.pi, "-pi..pi (rad)"),)),
    _k("env.max_step", "env", "float", None, "envparams", "joint step per action (rad)",
       bounds=(Bound(lambda x: 0 < x <= math.pi, "0 < max_step <= 3.14159"),)),
    _k("env.tol_fixed_point", "env", "float", None, "envparams",
       "fixed-point tolerance (m)", bounds=(Bound(lambda x: 0 < x <= 1, "0 < tol_fixed_point <= 1"),)),
    _k("env.tol_tip", "env", "float", None, "envparams", "tip tolerance (m)",
       bounds=(Bound(lambda x: 0 < x <= 1, "0 < tol_tip <= 1"),)),
    _k("env.hold_steps", "env", "float", None, "envparams",
       "steps the pose must be held for success",
       rule="an integer 1 .. `episode_length`; replay `her`: exactly 1"),
    _k("env.success_bonus", "env", "float", None, "envparams", "reward on success"),
    _k("env.distance_weight", "env", "float", None, "envparams", "distance reward weight"),
    _k("env.on_target_bonus", "env", "float", None, "envparams", "reward while on target"),
    _k("env.shaping_gamma", "env", "float", None, "envparams",
       "discount of the `potential` reward's shaping", bounds=(UNIT,)),
    _k("env.step_cost", "env", "float", None, "envparams", "cost per step",
       bounds=(NONNEG,)),
    _k("env.action_cost", "env", "float", None, "envparams", "cost per unit mean(a²)",
       bounds=(NONNEG,)),
)

TABLE: dict[str, Key] = {k.name: k for k in KEYS}
STATIC = frozenset(k.name for k in KEYS if k.kind == "static")
NUMERIC = frozenset(k.name for k in KEYS if k.kind == "numeric")
ENV_KEYS = frozenset(k.name for k in KEYS if k.kind == "env")
OPTIONAL_DEFAULTS = {k.name: k.default for k in KEYS if k.optional}
#: the keys that define a run's success test (lapjax sweep report's criterion column)
CRITERION_KEYS = ("env.tol_fixed_point", "env.tol_tip", "env.hold_steps", "env.max_step",
                  "episode_length")


def keys_to(dest: str, agent: str | None = None) -> tuple[str, ...]:
    """The keys that go to ``dest`` (table order); with ``agent``, only those of that
    agent (untagged keys belong to every agent)."""
    return tuple(k.name for k in KEYS if k.dest == dest and (
        agent is None or not k.agents or agent in k.agents))


def resolved(s: dict) -> dict:
    """Every static and numeric key of the table: ``s``'s value or the default."""
    return {k.name: value(s, k.name) for k in KEYS if k.kind != "env"}


def check_agent_keys(keys, agent: str, flag: str = "--set") -> None:
    """Refuse a key that belongs to other agents than ``agent`` (one line)."""
    for k in keys:
        key = TABLE.get(k)
        if key is not None and key.agents and agent not in key.agents:
            raise InputError(f"{k}: got it ({flag}) with agent {agent!r}, allowed only with "
                             f"agent {' or '.join(repr(a) for a in key.agents)}")


def defaults() -> dict:
    """The paper's setting: every non-optional static and numeric key at its default
    (the ``env.<field>`` keys stay at ``EnvParams.create``'s)."""
    return {k.name: k.default for k in KEYS if k.kind != "env" and not k.optional}


def value(s: dict, name: str):
    """``s[name]``, or the table's default when a setting (or a run record written before
    the key existed) leaves it out; for ``env.<field>`` the env's default."""
    if name in s:
        return s[name]
    key = TABLE[name]
    return env_default(name[4:]) if key.kind == "env" else key.default


def env_fields() -> list[str]:
    """Numeric EnvParams fields settable as ``env.<field>``."""
    from lapjax.env.laparoscope import EnvParams

    return [f for f in EnvParams.__dataclass_fields__ if f != "planner"]


def env_default(field: str):
    import inspect

    from lapjax.env.laparoscope import EnvParams

    return inspect.signature(EnvParams.create).parameters[field].default


def canonical(s: dict) -> dict:
    """``s`` without the optional keys that are at their default (:data:`OPTIONAL_DEFAULTS`)."""
    return {k: v for k, v in s.items()
            if not (k in OPTIONAL_DEFAULTS and v == OPTIONAL_DEFAULTS[k])}


def _each(v) -> list:
    """The values a key takes: one, or every value of a sweep grid list."""
    return list(v) if isinstance(v, (list, tuple)) else [v]


# ------------------------------------------------------------------------------- validation
def _check_key(k: str, v):
    """The table's type and lower-bound checks of one key; returns the normalised value."""
    key = TABLE.get(k)
    if key is None and k.startswith("env."):
        key = Key(k, "env", "float", None, "envparams", "")  # an unknown field: _cross_rules
    if key is None:
        return v
    if key.type == "bool":
        if not isinstance(v, bool):
            raise InputError(f"{k}: got {v!r}, allowed true or false")
    elif key.type == "int":
        if isinstance(v, float) and v.is_integer():
            v = int(v)
        if not isinstance(v, int) or isinstance(v, bool):
            raise InputError(f"{k}: got {v!r}, allowed an integer")
        if v < key.lo:
            raise InputError(f"{k}: got {v}, allowed >= {key.lo}")
    elif key.type == "choice":
        if v not in key.choices:
            raise InputError(f"{k}: got {v!r}, allowed {', '.join(key.choices)}")
    elif key.type == "layers":
        if isinstance(v, int) and not isinstance(v, bool):
            v = (v,)
        if not isinstance(v, (list, tuple)) or not v or not all(
            isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in v
        ):
            raise InputError(f"{k}: got {v!r}, allowed a list of positive integers")
        v = tuple(int(h) for h in v)
    elif key.type == "name":
        if not isinstance(v, str):
            raise InputError(f"{k}: got {v!r}, allowed a name")
    elif key.type == "float":
        for x in _each(v):
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                raise InputError(f"{k}: got {x!r}, allowed a finite number")
            if key.kind in ("numeric", "static"):  # env keys: in _check_ranges
                for b in key.bounds:
                    if not b.ok(x):
                        raise InputError(f"{k}: got {x}, allowed {b.text}")
        v = float(v) if not isinstance(v, (list, tuple)) else v
    return v


def validate(s: dict) -> dict:
    """Type-check and range-check a full setting; returns a normalised copy (``agent =
    td3`` sets ``td3 = true``)."""
    s = {k: _check_key(k, v) for k, v in s.items()}
    if s.get("agent") == "td3":
        s["td3"] = True
    _cross_rules(s)
    _check_ranges(s)
    return s


def _cross_rules(s: dict) -> None:
    """The rules that tie keys together (and the registered names)."""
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
    if s.get("stop_at_ratio", 0.0) and not s.get("stop_at_success", 0.0):
        raise InputError(f"stop_at_ratio: got {s['stop_at_ratio']} with stop_at_success 0, "
                         "allowed 0 unless stop_at_success > 0 (the path bar is added to the "
                         "success target)")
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
        if any(h != 1 for h in _each(hold)):
            raise InputError(f"env.hold_steps: got {hold}, allowed 1 with replay 'her' (it "
                             "relabels exactly only with hold_steps = 1)")
        need = (2 * train_ep + 1) * s.get("num_envs", 1)
        if s.get("buffer_size", need) < need:
            raise InputError(f"buffer_size: got {s['buffer_size']}, allowed >= (2 * "
                             f"{train_key} + 1) * num_envs = {need} with replay 'her'")
    if s.get("buffer_size", 1) < s.get("num_envs", 1):
        raise InputError(f"buffer_size: got {s['buffer_size']}, allowed >= num_envs ({s['num_envs']})")


def _check_ranges(s: dict) -> None:
    """Upper bounds and the remaining cross-field rules (:func:`validate` did types and
    lower bounds); a key holding a list is a sweep grid axis, and every value is checked."""
    for k in (k.name for k in KEYS if k.type == "int" and k.name in s):
        if s[k] > TABLE[k].hi:
            raise InputError(f"{k}: got {s[k]}, allowed <= {TABLE[k].hi}")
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
    for key in KEYS:
        if key.kind == "env" and key.bounds:
            for x in _each(value(s, key.name)):
                for b in key.bounds:
                    if not b.ok(x):
                        raise InputError(f"{key.name}: got {x:g}, allowed {b.text}")
    for lo in _each(value(s, "env.init_low")):
        for hi in _each(value(s, "env.init_high")):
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
    lows = _each(s["env.lesion_low"]) if "env.lesion_low" in s else [env_default("lesion_low")]
    highs = _each(s["env.lesion_high"]) if "env.lesion_high" in s else [env_default("lesion_high")]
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


# ------------------------------------------------------------------------ docs/INPUTS.md
DOC_BEGIN = "<!-- settings table: written by `python -m lapjax.train.settings`; edit lapjax/train/settings.py -->"
DOC_END = "<!-- end of settings table -->"
_PRETTY = {INT_MAX: "2³¹ − 1", SEED_MAX: "2³² − 1", MAX_TOTAL_STEPS: "2,000,000,000"}


def _allowed(key: Key) -> str:
    if key.type == "int":
        text = f"integer {key.lo} .. {_PRETTY.get(key.hi, key.hi)}"
    elif key.type == "bool":
        text = "`true` / `false`"
    elif key.type == "choice":
        text = " / ".join(f"`{c}`" for c in key.choices)
    elif key.type == "layers":
        text = "a non-empty list of positive integers"
    elif key.type == "name":
        from lapjax.env import descriptors, rewards

        names = descriptors.names() if key.name == "descriptor" else rewards.names()
        text = " / ".join(f"`{n}`" for n in names)
    elif key.bounds:
        text = ", ".join(b.text.replace("<=", "≤").replace(">=", "≥") for b in key.bounds)
    else:
        return key.rule or "a finite number"
    return f"{text}; {key.rule}" if key.rule else text


def _default(key: Key) -> str:
    v = key.default if key.kind != "env" else env_default(key.name[4:])
    if isinstance(v, bool):
        return f"`{str(v).lower()}`"
    if isinstance(v, tuple):
        return "`" + str(list(v)) + "`"
    if isinstance(v, float) and key.name in ("env.init_low", "env.init_high"):
        return "`−π`" if v < 0 else "`π`"
    return f"`{v!r}`" if isinstance(v, str) else f"`{v:g}`" if isinstance(v, float) else f"`{v}`"


def markdown() -> str:
    """The key tables of docs/INPUTS.md, one row per key of :data:`KEYS`."""
    lines = [DOC_BEGIN, "",
             "| key | kind | goes to | agents | default (paper) | allowed | what |",
             "|---|---|---|---|---|---|---|"]
    for key in KEYS:
        agents = ", ".join(key.agents) if key.agents else "all"
        lines.append(f"| `{key.name}` | {key.kind}{' (optional)' if key.optional else ''} "
                     f"| {key.dest} | {agents} | {_default(key)} | {_allowed(key)} | {key.doc} |")
    return "\n".join(lines + ["", DOC_END])


def write_docs(path) -> bool:
    """Replace the generated block of ``path`` (docs/INPUTS.md); True if it changed."""
    from pathlib import Path

    path = Path(path)
    text = path.read_text()
    head, rest = text.split(DOC_BEGIN, 1)
    _, tail = rest.split(DOC_END, 1)
    new = head + markdown() + tail
    if new != text:
        path.write_text(new)
    return new != text


if __name__ == "__main__":
    import sys
    from pathlib import Path

    doc = Path(sys.argv[1] if len(sys.argv) > 1 else
               Path(__file__).resolve().parents[2] / "docs" / "INPUTS.md")
    print(f"{doc}: {'rewritten' if write_docs(doc) else 'up to date'}")
