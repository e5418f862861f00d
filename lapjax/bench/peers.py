"""In-ecosystem baselines: brax's own SAC and PPO trainers on lapjax's env.

``train_peer("sac" | "ppo", ...)`` runs ``brax.training.agents.{sac,ppo}.train`` (brax
0.14.2) unchanged on ``LaparoscopeEnv(descriptor="fine", reward="paper",
episode_length=None)`` (brax's ``EpisodeWrapper`` owns the step limit) and evaluates the
trainer's *deterministic* policy with lapjax's own
:func:`lapjax.train.evaluation.evaluate_policy` on the fixed lesion set
``eval_keys(lesion_seed, eval_n)``, so the curves are comparable with lapjax's ``eval.csv``.
:class:`FreshLesionAutoReset` (``wrap_fresh``) replaces brax's ``AutoResetWrapper`` so
that every reset draws a new lesion; a proxy of ``brax.training.acting`` inside the
trainer's module records the params brax evaluates.  Not safe for two calls of the same
method in concurrent threads of one process.

The wrapper's contract, how the params leave brax, the evaluation points, the ``updates``
count, the timing fields and the default hyperparameters: docs/CONTRACTS.md, "Benchmarks".
"""

from __future__ import annotations

import functools
import math
import threading
import time
import types
from typing import Callable

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State, Wrapper
from brax.envs.wrappers import training as brax_training

from lapjax.errors import InputError

#: info key of the per-env reset key carried by FreshLesionAutoReset
KEY_INFO = "fresh_reset_key"
#: fold_in salt: the carried key stream differs from the keys of the initial reset
_KEY_SALT = 0x5EED
#: info keys of the done step that are *not* refreshed from the new episode's reset:
#: EpisodeWrapper's bookkeeping and the transition's own outputs (brax semantics)
KEEP_INFO = ("steps", "truncation", "episode_done", "episode_metrics", "success",
             "terminal_obs", KEY_INFO, "first_pipeline_state", "first_obs")


def _map_keys(fn: Callable, keys: jax.Array) -> jax.Array:
    """Apply ``fn`` (raw key (2,) -> array) over any leading axes of ``keys``."""
    lead = keys.shape[:-1]
    out = jax.vmap(fn)(keys.reshape((-1, keys.shape[-1])))
    return out.reshape(lead + out.shape[1:])


class FreshLesionAutoReset(Wrapper):
    """Auto-reset done envs with a *fresh* ``env.reset`` (new lesion); module docstring."""

    def __init__(self, env: Env, keep_info: tuple = KEEP_INFO):
        super().__init__(env)
        self.keep_info = tuple(keep_info)

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        info = dict(state.info)
        info[KEY_INFO] = _map_keys(lambda k: jax.random.fold_in(k, _KEY_SALT), rng)
        return state.replace(info=info)

    def step(self, state: State, action: jax.Array) -> State:
        info = dict(state.info)
        if "steps" in info:
            info["steps"] = jnp.where(state.done, jnp.zeros_like(info["steps"]), info["steps"])
        state = state.replace(done=jnp.zeros_like(state.done), info=info)
        state = self.env.step(state, action)
        done = state.done

        def where_done(x, y):
            d = done
            if d.shape and (not x.shape or d.shape[0] != x.shape[0]):
                return y  # a leaf without the env axis (as brax's AutoResetWrapper)
            if d.shape:
                d = jnp.reshape(d, d.shape + (1,) * (x.ndim - d.ndim))
            return jnp.where(d, x, y)

        def fresh(s: State) -> State:
            key = s.info[KEY_INFO]
            pair = _map_keys(jax.random.split, key)  # (..., 2, 2)
            nxt_key, sub = pair[..., 0, :], pair[..., 1, :]
            new = self.env.reset(sub)
            info = dict(s.info)
            for k, v in new.info.items():
                if k in info and k not in self.keep_info:
                    info[k] = jax.tree.map(where_done, v, info[k])
            info[KEY_INFO] = where_done(nxt_key, key)
            return s.replace(
                pipeline_state=jax.tree.map(where_done, new.pipeline_state, s.pipeline_state),
                obs=jax.tree.map(where_done, new.obs, s.obs),
                info=info,
            )

        return jax.lax.cond(jnp.any(done != 0), fresh, lambda s: s, state)


def wrap_fresh(env: Env, episode_length: int = 1000, action_repeat: int = 1,
               randomization_fn=None) -> Wrapper:
    """``brax.envs.training.wrap`` with ``FreshLesionAutoReset`` in place of
    ``AutoResetWrapper`` (use as the trainers' ``wrap_env_fn``)."""
    if randomization_fn is None:
        env = brax_training.VmapWrapper(env)
    else:
        env = brax_training.DomainRandomizationVmapWrapper(env, randomization_fn)
    env = brax_training.EpisodeWrapper(env, episode_length, action_repeat)
    return FreshLesionAutoReset(env)


# =========================================================================== timing

_COMPILE_EVENTS = frozenset({
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
})


class _CompileClock:
    """Union of JAX's trace/lower/compile time spans while active (nested spans once)."""

    def __init__(self):
        self._spans: list[tuple[float, float]] = []
        self._lock = threading.Lock()

    def _listener(self, event, start_time, end_time, **kwargs):
        if event in _COMPILE_EVENTS:
            with self._lock:
                self._spans.append((start_time, end_time))

    def __enter__(self):
        jax.monitoring.register_event_time_span_listener(self._listener)
        return self

    def __exit__(self, *exc):
        jax.monitoring.unregister_event_time_span_listener(self._listener)

    def total(self) -> float:
        with self._lock:
            spans = sorted(self._spans)
        tot, cur_s, cur_e = 0.0, None, None
        for s, e in spans:
            if cur_e is None or s > cur_e:
                if cur_e is not None:
                    tot += cur_e - cur_s
                cur_s, cur_e = s, e
            else:
                cur_e = max(cur_e, e)
        if cur_e is not None:
            tot += cur_e - cur_s
        return tot


# =========================================================================== trainers

SAC_DEFAULTS: dict = dict(
    num_envs=16, batch_size=256, grad_updates_per_step=4, learning_rate=3e-4,
    discounting=0.98, reward_scaling=1.0, tau=0.005, min_replay_size=2048,
    normalize_observations=True, num_eval_envs=1, hidden=(256, 256),
)
PPO_DEFAULTS: dict = dict(
    num_envs=128, unroll_length=20, batch_size=64, num_minibatches=4,
    num_updates_per_batch=4, learning_rate=3e-4, entropy_cost=1e-3, discounting=0.98,
    gae_lambda=0.95, clipping_epsilon=0.2, reward_scaling=1.0,
    normalize_observations=True, num_eval_envs=1, hidden=(256, 256),
)
#: train keywords train_peer sets itself
_OWNED = frozenset({"environment", "num_timesteps", "episode_length", "wrap_env",
                    "wrap_env_fn", "seed", "num_evals", "progress_fn", "policy_params_fn",
                    "network_factory", "run_evals", "eval_env"})


class _ActingProxy(types.ModuleType):
    """``brax.training.acting`` with ``Evaluator`` replaced (for one trainer module)."""

    def __init__(self, real, evaluator_cls):
        super().__init__(real.__name__)
        self._real = real
        self.Evaluator = evaluator_cls

    def __getattr__(self, name):
        return getattr(self._real, name)


def _params_size(tree) -> int:
    return int(sum(math.prod(x.shape) for x in jax.tree.leaves(tree)))


def _to_py(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return None


def _check_peer_args(method: str, total_steps, eval_every, eval_n, episode_length) -> None:
    """Refuse an unknown ``method`` or a step/count argument that is not a positive int."""
    if method not in ("sac", "ppo"):
        raise InputError(f"method: got {method!r}, allowed 'sac' or 'ppo'")
    for name, v in (("total_steps", total_steps), ("eval_every", eval_every),
                    ("eval_n", eval_n), ("episode_length", episode_length)):
        if not isinstance(v, int) or v < 1:
            raise InputError(f"{name}: got {v!r}, allowed a positive int")


def _peer_hparams(method: str, hparams: dict | None, num_envs: int | None,
                  total_steps: int) -> tuple[dict, tuple]:
    """The brax ``train`` keywords (defaults, then ``hparams``, then ``num_envs``) and
    the hidden layer sizes taken out of them."""
    hp = dict(SAC_DEFAULTS if method == "sac" else PPO_DEFAULTS)
    bad = sorted(set(hparams or {}) & _OWNED)
    if bad:
        raise InputError(f"hparams: got {bad}, allowed keys other than those train_peer sets "
                         "itself")
    hp.update(hparams or {})
    if num_envs is not None:
        hp["num_envs"] = int(num_envs)
    hidden = tuple(hp.pop("hidden"))
    if method == "sac":
        hp["min_replay_size"] = min(int(hp["min_replay_size"]), total_steps // 4)
        hp.setdefault("max_replay_size", total_steps)
    return hp, hidden


def _updates_schedule(method: str, hp: dict, action_repeat: int) -> Callable[[int], int]:
    """``updates_at(env_steps)``: brax's gradient steps so far (module docstring)."""
    if method == "sac":
        prefill = -(-hp["min_replay_size"] // hp["num_envs"]) * hp["num_envs"] * action_repeat

        def updates_at(step: int) -> int:
            steps = max(0, step - prefill) // (hp["num_envs"] * action_repeat)
            return int(steps * hp.get("grad_updates_per_step", 1))
    else:
        per_iter = (hp["batch_size"] * hp["unroll_length"] * hp["num_minibatches"]
                    * action_repeat)

        def updates_at(step: int) -> int:
            return int(step // per_iter * hp["num_minibatches"]
                       * hp.get("num_updates_per_batch", 2))
    return updates_at


def _lapjax_evaluator(eval_env, lesion_keys, episode_length: int, act_key) -> Callable:
    """``evaluator(make_policy)``: a jitted lapjax evaluation of ``params`` on the lesion
    set with the deterministic policy (one per ``make_policy``, cached)."""
    from lapjax.train.evaluation import evaluate_policy

    @functools.lru_cache(maxsize=None)
    def evaluator(make_policy):
        @jax.jit
        def run(params):
            policy = make_policy(params, deterministic=True)
            act = lambda s: policy(s.obs, act_key)[0]  # noqa: E731
            return evaluate_policy(eval_env, eval_env.params, act, lesion_keys,
                                   episode_length)
        return run

    return evaluator


def _capturing_factory(nets: dict, base, **kw):
    """A ``network_factory`` calling ``base`` that keeps the network in ``nets["net"]``."""
    def make(*a, **k):
        nets["net"] = base(*a, **kw, **k)
        return nets["net"]
    return make


def _curve_evaluate(evaluator, updates_at, clock: _CompileClock, t0: float, progress,
                    curve: list, timing: dict, counts: dict) -> Callable:
    """``evaluate(step, make_policy, params)``: one lapjax evaluation, appended to
    ``curve`` as a row (and passed to ``progress``); its run and compile time go into
    ``timing``, the policy's parameter count (first call) into ``counts``."""
    from lapjax.train.evaluation import summarize_eval

    def evaluate(step: int, make_policy, params) -> None:
        if not counts:
            counts["policy"] = _params_size(params[1])
        c0, e0 = clock.total(), time.time()
        # host copies: brax's step-0 params carry weak types its later ones do not,
        # which would compile the evaluation twice
        params = jax.device_get(params)
        out = jax.block_until_ready(evaluator(make_policy)(params))
        dc = clock.total() - c0
        timing["eval_compile_s"] += dc
        timing["eval_s"] += time.time() - e0 - dc
        row = {"env_steps": int(step), "updates": updates_at(int(step)),
               "elapsed_s": time.time() - t0, "eval_s": timing["eval_s"],
               **summarize_eval(out)}
        curve.append(row)
        if progress is not None:
            progress(row)

    return evaluate


def _walltime_progress(timing: dict) -> Callable:
    """A brax ``progress_fn`` keeping brax's ``training/walltime`` in ``timing``."""
    def progress_fn(step, metrics):
        w = metrics.get("training/walltime")
        if w is not None:
            timing["brax_walltime_s"] = _to_py(w)
    return progress_fn


def _recording_evaluator(stash: dict) -> type:
    """The stand-in for brax's ``Evaluator`` class, recording into ``stash["params"]``."""

    class _Evaluator:
        """Stands in for brax's Evaluator: records the params brax would evaluate
        (SAC's only way out of brax 0.14.2) and runs no brax evaluation, so brax's
        eval env is never reset or compiled."""

        def __init__(self, eval_env, eval_policy_fn, num_eval_envs, episode_length,
                     action_repeat, key):
            pass

        def run_evaluation(self, policy_params, training_metrics, aggregate_episodes=True):
            stash["params"] = policy_params
            return dict(training_metrics)

    return _Evaluator


def _trainer(method: str, hidden: tuple, nets: dict, stash: dict, evaluate,
             progress_fn) -> tuple[types.ModuleType, dict]:
    """The brax trainer module of ``method`` and the ``train`` keywords that hook the
    network capture and the lapjax evaluations into it (module docstring)."""
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo_train
    from brax.training.agents.sac import networks as sac_networks
    from brax.training.agents.sac import train as sac_train

    def sac_progress(step, metrics):
        progress_fn(step, metrics)
        if "make_policy" not in nets:
            nets["make_policy"] = sac_networks.make_inference_fn(nets["net"])
        evaluate(step, nets["make_policy"], stash.pop("params"))

    if method == "sac":
        return sac_train, dict(
            network_factory=_capturing_factory(nets, sac_networks.make_sac_networks,
                                               hidden_layer_sizes=hidden),
            progress_fn=sac_progress)
    return ppo_train, dict(
        network_factory=_capturing_factory(nets, ppo_networks.make_ppo_networks,
                                           policy_hidden_layer_sizes=hidden,
                                           value_hidden_layer_sizes=hidden),
        progress_fn=progress_fn, run_evals=False,
        policy_params_fn=lambda step, mp, params: evaluate(step, mp, params))


def _run_patched(module, evaluator_cls: type, train_kw: dict, kw: dict) -> None:
    """``module.train(**train_kw, **kw)``, ``module.acting`` swapped for the proxy meanwhile."""
    real = module.acting
    module.acting = _ActingProxy(real, evaluator_cls)  # this trainer module only
    try:
        module.train(**train_kw, **kw)
    finally:
        module.acting = real


def _total_params(method: str, net, act_key) -> int:
    """Parameter count of the policy network plus the Q nets (SAC) / value net (PPO)."""
    other = net.q_network if method == "sac" else net.value_network
    return (_params_size(jax.eval_shape(net.policy_network.init, act_key))
            + _params_size(jax.eval_shape(other.init, act_key)))


def train_peer(method: str, *, seed: int, total_steps: int, eval_every: int,
               lesion_seed: int, eval_n: int, episode_length: int = 600,
               num_envs: int | None = None, hparams: dict | None = None,
               descriptor: str = "fine", reward: str = "paper", action_cost: float = 0.0,
               progress: Callable[[dict], None] | None = None) -> dict:
    """Train brax's ``method`` ("sac" | "ppo") on LaparoscopeEnv; lapjax-evaluated curve.

    Returns ``{"method", "curve": [{"env_steps", "updates", "elapsed_s",
    **summarize_eval(...)}, ...], "params_count" (policy network), "params_count_total"
    (policy + Q nets / value net), "hparams" (the brax keywords used), "wall_s",
    "compile_s", "eval_s", "train_s", "brax_walltime_s"}``; see the module docstring
    for defaults, evaluation points, ``updates`` and timing.  ``progress(row)`` is called
    with every curve row.
    """
    from lapjax.env.laparoscope import EnvParams, LaparoscopeEnv
    from lapjax.train.evaluation import eval_keys

    _check_peer_args(method, total_steps, eval_every, eval_n, episode_length)
    hp, hidden = _peer_hparams(method, hparams, num_envs, total_steps)
    n_after = max(1, -(-total_steps // eval_every))
    action_repeat = int(hp.get("action_repeat", 1))

    if not (isinstance(action_cost, (int, float)) and action_cost >= 0):
        raise InputError(f"action_cost: got {action_cost!r}, allowed a number >= 0")
    params = EnvParams.create(action_cost=float(action_cost))
    env = LaparoscopeEnv(descriptor=descriptor, reward=reward, episode_length=None,
                         params=params)
    eval_env = LaparoscopeEnv(descriptor=descriptor, reward=reward,
                              episode_length=episode_length, params=params)
    lesion_keys = eval_keys(lesion_seed, eval_n)
    act_key = jax.random.PRNGKey(0)  # unused by deterministic policies
    evaluator = _lapjax_evaluator(eval_env, lesion_keys, episode_length, act_key)
    updates_at = _updates_schedule(method, hp, action_repeat)

    nets: dict = {}
    curve: list = []
    timing = {"eval_s": 0.0, "eval_compile_s": 0.0, "brax_walltime_s": math.nan}
    counts: dict = {}
    clock = _CompileClock()
    t0 = time.time()
    evaluate = _curve_evaluate(evaluator, updates_at, clock, t0, progress, curve, timing,
                               counts)
    kw = dict(environment=env, num_timesteps=total_steps, episode_length=episode_length,
              wrap_env_fn=wrap_fresh, seed=seed, num_evals=n_after + 1, **hp)
    stash: dict = {}
    module, train_kw = _trainer(method, hidden, nets, stash, evaluate,
                                _walltime_progress(timing))

    with clock:
        _run_patched(module, _recording_evaluator(stash), train_kw, kw)
        total = _total_params(method, nets["net"], act_key)
        wall = time.time() - t0
        compile_s = clock.total()
    brax_kw = {k: (list(v) if isinstance(v, tuple) else v) for k, v in hp.items()}
    brax_kw.update(hidden=list(hidden), num_evals=n_after + 1, episode_length=episode_length)
    return {
        "method": method,
        "curve": curve,
        "params_count": counts.get("policy", 0),
        "params_count_total": total,
        "hparams": brax_kw,
        "wall_s": wall,
        "compile_s": compile_s,
        "eval_s": timing["eval_s"],
        "train_s": wall - compile_s - timing["eval_s"],
        "brax_walltime_s": timing["brax_walltime_s"],
    }

