"""Training: ``make_train(config, env)`` -> pure init / chunk / evaluate functions.

PureJaxRL's closure-over-config pattern.  ``TrainConfig`` holds the static (structural)
choices; ``HParams`` holds every numeric hyperparameter as an array leaf (rejax style),
including the environment's ``EnvParams`` (reward weights, ...), so
``jax.jit(jax.vmap(chunk, in_axes=(0, 0, None)))`` trains a whole batch of seeds *and*
hyperparameter settings as one compiled program.

One *iteration* of a chunk: every one of the ``num_envs`` parallel envs of a run takes one
step with the behaviour policy, the ``num_envs`` transitions go into the replay buffer,
and -- every ``update_every`` iterations once ``warmup_steps`` env steps were collected --
``updates_per_iter`` gradient updates follow.  A chunk is ``chunk_iters`` iterations in
one ``lax.scan``; it returns the per-iteration episode ends (total reward, steps, success)
and losses, which the host driver turns into ``metrics.csv`` and the progress bar.

Termination vs truncation: the env does not auto-reset; this loop stores the transition
with the env's own terminal observation and ``discount_mask = 1 - (done and not
truncation)``, i.e. it bootstraps through the 600-step limit and not through a completed
task, and only then resets the finished envs (a fresh lesion from a fresh key).

Warm-up and update schedule depend only on the (unbatched) iteration index, so they are
real ``lax.cond`` branches, not vmapped selects: skipped updates cost nothing.

Episode counter for the epsilon schedule: episodes completed by all envs of a run.

Schedules over the run: ``progress = i / (horizon - 1)`` of the (unbatched) iteration
index, ``horizon = HParams.horizon`` the run's whole budget in iterations (data, not part
of the compiled program, so a program cached for one budget schedules another correctly),
scales both learning rates by ``cosine_scale(progress, lr_final)`` and the Gaussian
/ OU exploration std by ``linear_scale(progress, noise_final)``; both fractions are
``HParams`` leaves (1 = constant, the paper), so they can be swept.  With
``exploration = "ou"`` every env carries a unit-variance AR(1) noise state
(``TrainState.noise``), redrawn from its stationary law when its episode ends.

Resets and the lesion pool (``task_pool``): a reset of LaparoscopeEnv runs the planner
(a few hundred azimuths plus redraws of infeasible lesions), ~40x the cost of a step,
and under ``vmap`` every env would pay it on every step.  With ``task_pool = P > 0`` a
chunk starts by planning P fresh lesions (``env.sample_task`` from a key split off the
run's key) and a finished env restarts on a uniformly drawn lesion of that pool with
fresh initial joints uniform in ``[init_low, init_high]^3`` (``env.task_state``) --
the same lesion and joint distributions as ``env.reset_fn``; lesions are reused a few
times within one chunk and the pool is new every chunk.  ``task_pool = 0`` calls
``env.reset_fn`` (used for envs that lack ``sample_task``/``task_state``).
Evaluation always uses ``env.reset_fn`` on its own lesion keys.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from lapjax.agents.ddpg import (
    DDPG,
    AgentState,
    cosine_scale,
    linear_scale,
    ou_step,
    NetworkSpec,
    Transition,
    UpdateHParams,
    explore,
    linear_epsilon,
)
from lapjax.agents import her
from lapjax.agents.replay import make_buffer
from lapjax.errors import InputError
from lapjax.evaluation import (
    EvalOut,
    _where_tree,
    eval_keys,
    evaluate_policy,
    min_steps_fn,
    summarize_eval,
)

Array = jax.Array
PyTree = Any


@dataclass(frozen=True)
class TrainConfig:
    """Static choices (network shape, buffer, schedule); hashable."""

    network: NetworkSpec = NetworkSpec()
    exploration: str = "eps"  # "eps" | "gaussian" | "ou"
    num_envs: int = 1
    batch_size: int = 16
    buffer_size: int = 60_000
    replay: str = "brax"  # "brax" | "ring" | "her" (hindsight relabeling, lapjax.agents.her)
    updates_per_iter: int = 1
    update_every: int = 1
    warmup_steps: int = 16
    chunk_iters: int = 1000
    n_chunks: int = 1
    task_pool: int = 0  # >0: reset from a per-chunk pool of this many planned lesions

    def __post_init__(self):
        for name in ("num_envs", "batch_size", "buffer_size", "updates_per_iter",
                     "update_every", "chunk_iters", "n_chunks"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: got {getattr(self, name)}, allowed >= 1")
        if self.warmup_steps < 0:
            raise ValueError(f"warmup_steps: got {self.warmup_steps}, allowed >= 0")
        if self.buffer_size < self.num_envs:
            raise ValueError(
                f"buffer_size: got {self.buffer_size}, must be >= num_envs ({self.num_envs})"
            )
        if self.replay not in ("brax", "ring", "her"):
            raise ValueError(f"replay: got {self.replay!r}, allowed 'brax', 'ring' or 'her'")
        if self.exploration not in ("eps", "gaussian", "ou"):
            raise ValueError(
                f"exploration: got {self.exploration!r}, allowed 'eps', 'gaussian' or 'ou'"
            )

    @property
    def total_iters(self) -> int:
        return self.chunk_iters * self.n_chunks

    @property
    def steps_per_chunk(self) -> int:
        return self.chunk_iters * self.num_envs


@struct.dataclass
class HParams:
    """Numeric hyperparameters: every leaf may carry a vmapped batch axis."""

    update: UpdateHParams
    eps_start: Array
    eps_end: Array
    eps_decay_episodes: Array
    noise_std: Array
    lr_final: Array  # learning rates anneal (cosine) to this fraction at the last iteration
    noise_final: Array  # Gaussian exploration std anneals (linearly) to this fraction
    ou_theta: Array  # mean reversion of the "ou" exploration noise (1 = white)
    horizon: Array  # iterations of the whole run (TrainConfig.total_iters): schedules' length
    env: PyTree  # the environment's EnvParams
    her_ratio: Array  # replay "her": probability that a sampled transition is relabeled


@struct.dataclass
class TrainState:
    """Full training state of one run (checkpointed as is)."""

    agent: AgentState
    buffer: PyTree
    env_state: PyTree  # brax State, leading axis num_envs
    ep_return: Array  # (num_envs,)
    ep_steps: Array  # (num_envs,) int32
    noise: Array  # (num_envs, action_size) unit-variance "ou" exploration state (else unused)
    episodes: Array  # () int32, completed episodes (all envs)
    env_steps: Array  # () int32
    updates: Array  # () int32
    key: Array


class ChunkOut(NamedTuple):
    """Per-iteration outputs of a chunk (leading axis: iteration)."""

    done: Array  # (iters, num_envs) bool: an episode ended at this step
    ep_return: Array  # (iters, num_envs) total reward of the ended episode
    ep_steps: Array  # (iters, num_envs) its length
    success: Array  # (iters, num_envs) its success flag
    critic_loss: Array  # (iters,) mean TD loss of this iteration's updates (0: none)
    actor_loss: Array  # (iters,)
    q: Array  # (iters,)
    epsilon: Array  # (iters,)





class Trainer(NamedTuple):
    init: Any
    chunk: Any
    evaluate: Any
    agent: DDPG
    config: TrainConfig


def make_train(config: TrainConfig, env) -> Trainer:
    """Closures over ``config`` and ``env``: ``init(key, hp)``, ``chunk(ts, hp,
    start_iter)``, ``evaluate(actor_vars, hp, lesion_keys, episode_length)``."""
    cfg = config
    agent = DDPG(env.observation_size, env.action_size, cfg.network)
    n = cfg.num_envs
    dummy = Transition(
        obs=jnp.zeros((env.observation_size,), jnp.float32),
        action=jnp.zeros((env.action_size,), jnp.float32),
        reward=jnp.zeros((), jnp.float32),
        next_obs=jnp.zeros((env.observation_size,), jnp.float32),
        discount_mask=jnp.zeros((), jnp.float32),
    )
    use_her = cfg.replay == "her"
    if use_her:
        if not all(hasattr(env, a) for a in ("goal_transition", "achieved_goal", "goal_size")):
            raise ValueError("replay 'her' needs an env with goal_transition / achieved_goal")
        if not getattr(env, "episode_length", None):
            raise ValueError("replay 'her' needs an env that keeps its own episode_length")
        buffer = her.HERReplay(cfg.buffer_size, n, her.dummy_row(env, env.params),
                               env.goal_size, cfg.batch_size, env.episode_length)
    else:
        buffer = make_buffer(cfg.replay, cfg.buffer_size, dummy, cfg.batch_size)
    v_reset = jax.vmap(env.reset_fn, in_axes=(None, 0))
    v_step = jax.vmap(env.step_fn, in_axes=(None, 0, 0))
    get_min_steps = min_steps_fn(env)

    def init(key: Array, hp: HParams) -> TrainState:
        k_agent, k_buf, k_env, k_noise, key = jax.random.split(key, 5)
        return TrainState(
            agent=agent.init(k_agent, hp.update),
            buffer=buffer.init(k_buf),
            env_state=v_reset(hp.env, jax.random.split(k_env, n)),
            ep_return=jnp.zeros((n,), jnp.float32),
            ep_steps=jnp.zeros((n,), jnp.int32),
            noise=jax.random.normal(k_noise, (n, env.action_size), jnp.float32),
            episodes=jnp.zeros((), jnp.int32),
            env_steps=jnp.zeros((), jnp.int32),
            updates=jnp.zeros((), jnp.int32),
            key=key,
        )

    def _progress(i: Array, hp: HParams) -> Array:
        return i.astype(jnp.float32) / jnp.maximum(hp.horizon - 1.0, 1.0)

    def _update_phase(ts: TrainState, hp: HParams, i: Array, key: Array):
        lr_scale = cosine_scale(_progress(i, hp), hp.lr_final)
        upd = hp.update.replace(actor_lr=hp.update.actor_lr * lr_scale,
                                critic_lr=hp.update.critic_lr * lr_scale)

        def one(carry, j):
            agent_state, buf = carry
            if use_her:
                buf, sample = buffer.sample(buf, hp.her_ratio)
                batch = her.transitions(env, hp.env, sample)
            else:
                buf, batch = buffer.sample_internal(buf)
            phase = i // cfg.update_every
            do_actor = ((phase * cfg.updates_per_iter + j) % cfg.network.policy_delay) == 0
            if cfg.network.policy_delay == 1:
                do_actor = True
            agent_state, info = agent.update(
                agent_state, batch, upd, jax.random.fold_in(key, j), do_actor
            )
            return (agent_state, buf), info

        (agent_state, buf), infos = jax.lax.scan(
            one, (ts.agent, ts.buffer), jnp.arange(cfg.updates_per_iter)
        )
        ts = ts.replace(agent=agent_state, buffer=buf,
                        updates=ts.updates + cfg.updates_per_iter)
        return ts, jax.tree.map(jnp.mean, infos)

    def _no_update(ts, hp, i, key):
        z = jnp.zeros((), jnp.float32)
        return ts, {"actor_loss": z, "critic_loss": z, "q": z}

    use_pool = cfg.task_pool > 0
    if use_pool and not (hasattr(env, "sample_task") and hasattr(env, "task_state")):
        raise ValueError("task_pool > 0 needs an env with sample_task and task_state")

    def _fresh_states(hp: HParams, pool, key):
        if not use_pool:
            return v_reset(hp.env, jax.random.split(key, n))
        k_idx, k_q = jax.random.split(key)
        idx = jax.random.randint(k_idx, (n,), 0, cfg.task_pool)
        tasks = jax.tree.map(lambda x: x[idx], pool)
        q0 = jax.random.uniform(k_q, (n, env.action_size), jnp.float32,
                                hp.env.init_low, hp.env.init_high)
        return jax.vmap(env.task_state, in_axes=(None, 0, 0))(hp.env, tasks, q0)

    def _iteration(ts: TrainState, i: Array, hp: HParams, pool):
        key, k_act, k_reset, k_upd = jax.random.split(ts.key, 4)
        obs = ts.env_state.obs
        mu = agent.policy(ts.agent.actor, obs)
        eps = linear_epsilon(ts.episodes.astype(jnp.float32), hp.eps_start, hp.eps_end,
                             hp.eps_decay_episodes)
        noise_std = hp.noise_std * linear_scale(_progress(i, hp), hp.noise_final)
        noise = ts.noise
        if cfg.exploration == "ou":
            k_act, k_ou = jax.random.split(k_act)
            noise = ou_step(noise, k_ou, hp.ou_theta)
        action = explore(mu, k_act, cfg.exploration, eps, noise_std, noise)
        warm = i * n < cfg.warmup_steps  # unbatched: iteration index only
        if cfg.warmup_steps > 0:
            rand = jax.random.uniform(jax.random.fold_in(k_act, 1), action.shape,
                                      minval=-1.0, maxval=1.0)
            action = jnp.where(warm, rand, action)

        nxt = v_step(hp.env, ts.env_state, action)
        done = nxt.done > 0.5
        truncated = nxt.info["truncation"] > 0.5
        terminal = jnp.logical_and(done, jnp.logical_not(truncated))
        if use_her:  # the env recomputes obs/reward at sampling time (lapjax.agents.her)
            rows = her.HERRow(mech=ts.env_state.pipeline_state, action=action)
            achieved = jax.vmap(env.achieved_goal)(nxt.pipeline_state)
            buf = buffer.insert(ts.buffer, rows, achieved, nxt.done)
        else:
            buf = buffer.insert_internal(ts.buffer, Transition(
                obs=obs,
                action=action,
                reward=nxt.reward.astype(jnp.float32),
                next_obs=nxt.obs,
                discount_mask=1.0 - terminal.astype(jnp.float32),
            ))

        ep_return = ts.ep_return + nxt.reward
        ep_steps = ts.ep_steps + 1
        success = nxt.info["success"] > 0.5
        fresh = _fresh_states(hp, pool, k_reset)
        env_state = _where_tree(done, fresh, nxt)
        ts = ts.replace(
            buffer=buf,
            env_state=env_state,
            ep_return=jnp.where(done, 0.0, ep_return),
            ep_steps=jnp.where(done, 0, ep_steps),
            noise=noise if cfg.exploration != "ou" else jnp.where(
                done[:, None], jax.random.normal(jax.random.fold_in(k_reset, 7), noise.shape),
                noise),
            episodes=ts.episodes + jnp.sum(done).astype(jnp.int32),
            env_steps=ts.env_steps + n,
            key=key,
        )
        learn = jnp.logical_and((i + 1) % cfg.update_every == 0,
                                (i + 1) * n >= cfg.warmup_steps)
        ts, info = jax.lax.cond(learn, _update_phase, _no_update, ts, hp, i, k_upd)
        out = ChunkOut(done, ep_return, ep_steps, success,
                       info["critic_loss"], info["actor_loss"], info["q"], eps)
        return ts, out

    def chunk(ts: TrainState, hp: HParams, start_iter: Array):
        """``cfg.chunk_iters`` iterations from iteration index ``start_iter`` (unbatched)."""
        iters = start_iter + jnp.arange(cfg.chunk_iters, dtype=jnp.int32)
        pool = None
        if use_pool:
            key, k_pool = jax.random.split(ts.key)
            ts = ts.replace(key=key)
            pool = jax.vmap(env.sample_task, in_axes=(None, 0))(
                hp.env, jax.random.split(k_pool, cfg.task_pool))
        return jax.lax.scan(lambda t, i: _iteration(t, i, hp, pool), ts, iters)

    def evaluate(actor_vars: PyTree, hp: HParams, lesion_keys: Array,
                 episode_length: int) -> EvalOut:
        """Deterministic policy (BN eval mode, no noise) from each lesion key's reset."""
        return evaluate_policy(env, hp.env, lambda s: agent.policy(actor_vars, s.obs),
                               lesion_keys, episode_length, get_min_steps)

    return Trainer(init, chunk, evaluate, agent, cfg)


def replace_config(cfg: TrainConfig, **kw) -> TrainConfig:
    return dataclasses.replace(cfg, **kw)


# =========================================================================== host driver
# Everything below runs on the host: building configs from settings, the chunk loop,
# files, checkpoints, progress.  Nothing here is traced.


class NonFiniteLoss(RuntimeError):
    """A loss became NaN/inf; the message names the env step and the seed."""


def build_env(settings: dict):
    """LaparoscopeEnv from a setting's static env keys."""
    from lapjax.env import LaparoscopeEnv

    return LaparoscopeEnv(descriptor=settings["descriptor"], reward=settings["reward"],
                          episode_length=int(settings["episode_length"]))


class Budget(NamedTuple):
    """A run's exact budget in iterations (one iteration = one env step of every env).

    ``total_iters = ceil(total_steps / num_envs)``: the run trains ``total_steps`` env
    steps, rounded up by less than one vector step.  The chunks are ``chunk_iters =
    max(1, chunk_steps // num_envs)`` iterations each, except the last, which has
    ``last_iters`` (<= chunk_iters) -- a second compiled chunk program when it is shorter
    (:func:`chunk_program`, compiled once per length through the program cache)."""

    chunk_iters: int
    n_chunks: int
    last_iters: int
    total_iters: int
    env_steps: int  # total_iters * num_envs

    def iters_of(self, c: int) -> int:
        return self.last_iters if c == self.n_chunks - 1 else self.chunk_iters


def budget(settings: dict) -> Budget:
    n = settings["num_envs"]
    chunk_iters = max(1, settings["chunk_steps"] // n)
    total_iters = max(1, -(-settings["total_steps"] // n))
    n_chunks = -(-total_iters // chunk_iters)
    return Budget(chunk_iters, n_chunks, total_iters - (n_chunks - 1) * chunk_iters,
                  total_iters, total_iters * n)


def build_config(settings: dict) -> TrainConfig:
    """The static TrainConfig of a (validated) setting: chunks of ``chunk_iters =
    chunk_steps // num_envs`` iterations, ``n_chunks`` of them.  The exact budget (a
    shorter last chunk) is :func:`budget`; ``TrainConfig.total_iters`` is an upper bound."""
    b = budget(settings)
    n, chunk_iters, n_chunks = settings["num_envs"], b.chunk_iters, b.n_chunks
    spec = NetworkSpec(hidden=tuple(settings["hidden"]), action_layer=settings["action_layer"],
                       batch_norm=settings["batch_norm"], init=settings["init"],
                       td3=settings["td3"], policy_delay=settings["policy_delay"],
                       layer_norm=settings.get("layer_norm", False))
    return TrainConfig(
        network=spec, exploration=settings["exploration"], num_envs=n,
        batch_size=settings["batch_size"], buffer_size=settings["buffer_size"],
        replay=settings["replay"], updates_per_iter=settings["updates_per_iter"],
        update_every=settings["update_every"], warmup_steps=settings["warmup_steps"],
        chunk_iters=chunk_iters, n_chunks=n_chunks, task_pool=settings.get("task_pool", 0),
    )


_UPDATE_KEYS = ("actor_lr", "critic_lr", "tau", "gamma", "critic_l1", "critic_l2", "actor_l2",
                "target_noise", "target_noise_clip")


def run_table(settings: dict, grid_pts: list[dict]) -> list[dict]:
    """One row per vmapped run: grid point values (innermost: seeds
    ``seed_offset .. seed_offset + S - 1``)."""
    rows = []
    first = settings.get("seed_offset", 0)
    for g, point in enumerate(grid_pts):
        for seed in range(first, first + settings["seeds"]):
            rows.append({"run": len(rows), "grid": g, "seed": seed, **point})
    return rows


def build_hparams(settings: dict, env, runs: list[dict]) -> HParams:
    """Batched HParams (leading axis = run) from the setting and each run's grid point."""
    def val(run, k):
        return run.get(k, settings[k])

    f32 = lambda k: jnp.asarray([val(r, k) for r in runs], jnp.float32)  # noqa: E731
    upd = UpdateHParams(**{k: f32(k) for k in _UPDATE_KEYS})
    B = len(runs)
    env_p = jax.tree.map(lambda x: jnp.broadcast_to(x, (B,) + jnp.shape(x)), env.params)
    fields = {k[4:] for k in settings if k.startswith("env.")}
    fields |= {k[4:] for r in runs for k in r if isinstance(k, str) and k.startswith("env.")}
    for fld in sorted(fields):
        old = getattr(env_p, fld)
        vals = jnp.asarray([val(r, "env." + fld) for r in runs], old.dtype)
        env_p = env_p.replace(**{fld: jnp.broadcast_to(
            vals.reshape((B,) + (1,) * (old.ndim - 1)), old.shape)})
    return HParams(update=upd, eps_start=f32("eps_start"), eps_end=f32("eps_end"),
                   eps_decay_episodes=f32("eps_decay_episodes"), noise_std=f32("noise_std"),
                   lr_final=f32("lr_final"), noise_final=f32("noise_final"),
                   ou_theta=f32("ou_theta"),
                   horizon=jnp.full((B,), budget(settings).total_iters, jnp.float32),
                   env=env_p, her_ratio=f32("her_ratio"))


class Program(NamedTuple):
    """The compiled pieces of a run: jitted vmapped init / chunk / evaluate."""

    trainer: Trainer
    init: Any
    chunk: Any
    evaluate: Any


def compile_program(cfg: TrainConfig, env) -> Program:
    tr = make_train(cfg, env)
    init = jax.jit(jax.vmap(tr.init))
    chunk = jax.jit(jax.vmap(tr.chunk, in_axes=(0, 0, None)), donate_argnums=(0,))
    evaluate = jax.jit(jax.vmap(tr.evaluate, in_axes=(0, 0, None, None)), static_argnums=(3,))
    return Program(tr, init, chunk, evaluate)


@functools.lru_cache(maxsize=8)
def _cached_program(cfg: TrainConfig, descriptor: str, reward: str, episode_length: int):
    env = build_env({"descriptor": descriptor, "reward": reward,
                     "episode_length": episode_length})
    return env, compile_program(cfg, env)


def program_for(settings: dict):
    """``(env, cfg, program)`` of a setting.  Programs are cached per process on their
    static choices (not the budget), so another run with the same structure (a resume,
    ``load_run``, a test) reuses the compiled executables instead of compiling again."""
    cfg = build_config(settings)
    # the chunk program does not depend on the budget (number of chunks)
    env, prog = _cached_program(replace_config(cfg, n_chunks=1), settings["descriptor"],
                                settings["reward"], int(settings["episode_length"]))
    return env, cfg, prog


def chunk_program(settings: dict, iters: int):
    """The jitted vmapped chunk of ``iters`` iterations for a setting (the full-length
    one of :func:`program_for`, or the shorter last chunk of an exact budget); cached
    like :func:`program_for`, so each length is compiled once per process."""
    cfg = replace_config(build_config(settings), n_chunks=1, chunk_iters=iters)
    return _cached_program(cfg, settings["descriptor"], settings["reward"],
                           int(settings["episode_length"]))[1].chunk


def policy_params(state: TrainState, settings: dict) -> PyTree:
    """The actor variables that evaluation, ``lapjax evaluate`` and ``render`` use:
    the online actor (``eval_actor = "online"``, default) or its Polyak-averaged
    target copy (``"target"``, TD3's slowly moving average of the same weights)."""
    agent = state.agent
    return agent.target_actor if settings.get("eval_actor", "online") == "target" else agent.actor


# run.json "format": 2 added TrainState.noise and the schedule / OU hyperparameters
# 3 added the her_ratio hyperparameter and the layer_norm / replay "her" settings
RUN_FORMAT = 3


def read_run_record(run_dir) -> dict:
    """run.json of a run directory, refusing one whose checkpoints have another layout."""
    from lapjax import checkpoint as ckpt

    rec = ckpt.read_run_json(run_dir)
    if rec.get("format") != RUN_FORMAT:
        raise ckpt.CheckpointError(
            f"{run_dir} was written by another lapjax version (run format {rec.get('format')}, "
            f"this one reads {RUN_FORMAT}); train it again")
    return rec


def _run_keys(runs: list[dict]) -> Array:
    return jax.vmap(jax.random.PRNGKey)(jnp.asarray([r["seed"] for r in runs], jnp.uint32))


METRIC_FIELDS = ["run", "seed", "env_steps", "episode", "total_reward", "steps_to_target",
                 "success"]
EVAL_FIELDS = ["run", "seed", "env_steps", "n", "success_rate", "median_steps_to_target",
               "p90_steps_to_target", "median_min_steps", "median_ratio_to_min",
               "p90_ratio_to_min", "mean_total_reward", "final"]


def _fmt(v) -> str:
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else repr(v))
    return str(v)


def _episode_rows(out: ChunkOut, runs: list[dict], start_iter: int, num_envs: int,
                  episode_counts: list[int]) -> list[list]:
    """metrics.csv rows of the episodes that ended in a chunk, in (iteration, env) order.

    ``steps_to_target`` is the episode's length: the step of completion when
    ``success`` is 1, the step limit (600) otherwise -- the paper's Fig. 15/17 quantity.
    """
    import numpy as np

    done = np.asarray(out.done)
    ret = np.asarray(out.ep_return)
    steps = np.asarray(out.ep_steps)
    succ = np.asarray(out.success)
    rows = []
    for r, run in enumerate(runs):
        it, e = np.nonzero(done[r])
        for a, b in zip(it, e):
            episode_counts[r] += 1
            rows.append([run["run"], run["seed"], int((start_iter + a + 1) * num_envs),
                         episode_counts[r], float(ret[r, a, b]), int(steps[r, a, b]),
                         int(succ[r, a, b])])
    return rows


def _check_finite(out: ChunkOut, runs: list[dict], start_iter: int, num_envs: int) -> None:
    import numpy as np

    loss = np.stack([np.asarray(out.critic_loss), np.asarray(out.actor_loss)], -1)
    bad = ~np.isfinite(loss).all(-1)  # (runs, iters)
    if bad.any():
        r, it = np.argwhere(bad)[0]
        run = runs[r]
        which = "critic" if not np.isfinite(loss[r, it, 0]) else "actor"
        grid = {k: v for k, v in run.items() if k not in ("run", "grid", "seed")}
        raise NonFiniteLoss(
            f"non-finite {which} loss at env step {(start_iter + it + 1) * num_envs} "
            f"(iteration {start_iter + it}) of seed {run['seed']} (run {run['run']}"
            f"{', ' + str(grid) if grid else ''}); training stopped, the last good "
            "checkpoint is kept")


CSV_NEWLINE = "\n"  # metrics.csv / eval.csv: one line ending everywhere, byte-stable on resume


def _truncate_csv(path, n_rows: int, header: list[str]) -> None:
    from pathlib import Path

    path = Path(path)
    # newline="": keep the bytes as written (every line ends in "\n", CSV_NEWLINE)
    lines = []
    if path.exists():
        with open(path, newline="") as fh:
            lines = fh.read().splitlines(keepends=True)
    keep = [",".join(header) + "\n"] + lines[1:1 + n_rows]
    if len(keep) - 1 < n_rows:
        raise ValueError(f"{path} has fewer rows ({len(keep) - 1}) than its checkpoint "
                         f"records ({n_rows}); the run directory is inconsistent")
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w", newline="") as fh:
        fh.write("".join(keep))
    tmp.replace(path)


def _eval_rows(ev: EvalOut, runs, env_steps: int, final: bool) -> tuple[list[list], list[dict]]:
    rows, stats = [], []
    for r, run in enumerate(runs):
        s = summarize_eval(jax.tree.map(lambda x: x[r], ev))
        stats.append(s)
        rows.append([run["run"], run["seed"], env_steps] +
                    [s[k] for k in EVAL_FIELDS[3:-1]] + [int(final)])
    return rows, stats


class Interrupted(KeyboardInterrupt):
    """Ctrl-C stopped training at a chunk boundary, after that chunk's checkpoint; the
    message says how to resume."""


class _DeferredSigint:
    """While training: the first Ctrl-C (SIGINT) asks to stop at the next chunk boundary
    (``flag["stop"]``); it also restores the default action, so a second Ctrl-C aborts
    at once (the previous checkpoint stays intact).  A no-op off the main thread."""

    def __enter__(self) -> dict:
        import signal
        import threading

        self.flag = {"stop": False}
        self.old = None
        if threading.current_thread() is threading.main_thread():
            self.old = signal.signal(signal.SIGINT, self._on_sigint)
        return self.flag

    def _on_sigint(self, signum, frame) -> None:
        import signal
        import sys

        self.flag["stop"] = True
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        print("\nlapjax: Ctrl-C: stopping after the current chunk and its checkpoint "
              "(Ctrl-C again aborts at once)", file=sys.stderr, flush=True)

    def __exit__(self, *exc) -> None:
        import signal

        if self.old is not None:
            signal.signal(signal.SIGINT, self.old)


def run_training(settings: dict, grid: dict | None, out_dir, *, resume: bool = False,
                 progress: bool = True, max_chunks: int | None = None,
                 plot: bool = True) -> dict:
    """Train every run (grid point x seed) as one vmapped program; write DIR's files.

    One writer per run directory: the whole call holds ``DIR/.lock``
    (:mod:`lapjax.runlock`); a second writer is refused with InputError naming the pid.
    Ctrl-C stops at the next chunk boundary after its checkpoint and raises
    :class:`Interrupted` (a ``KeyboardInterrupt``) saying how to resume.

    The budget is exact (:func:`budget`): ``total_steps`` env steps rounded up to whole
    steps of all ``num_envs`` envs (said on stderr when it rounds), the last chunk
    shorter when the chunk does not divide it.  ``metrics.csv`` / ``eval.csv`` end every
    line in ``"\n"`` and a resume rewrites them byte for byte.

    ``max_chunks`` stops after that many chunks in this call (tests use it to simulate a
    killed process; ``resume=True`` continues).  Returns the summary dict.
    """
    from pathlib import Path

    from lapjax import runlock

    out = Path(out_dir)
    if resume:
        read_run_record(out)  # not a run directory: refused before anything is created
    lock = runlock.acquire(out)
    try:
        with _DeferredSigint() as flag:
            return _train_locked(settings, grid, out, resume=resume, progress=progress,
                                 max_chunks=max_chunks, plot=plot, stop=flag)
    finally:
        lock.release()


def _train_locked(settings: dict, grid: dict | None, out, *, resume: bool, progress: bool,
                  max_chunks: int | None, plot: bool, stop: dict) -> dict:
    """:func:`run_training` with DIR locked."""
    import csv
    import json
    import sys
    import time
    from pathlib import Path

    import numpy as np

    from lapjax import checkpoint as ckpt
    from lapjax.presets import grid_points

    out = Path(out)
    grid = grid or {}
    runs = run_table(settings, grid_points(grid))
    record = {"settings": {k: list(v) if isinstance(v, tuple) else v for k, v in settings.items()},
              "grid": grid, "runs": runs, "format": RUN_FORMAT}
    if resume:
        saved = read_run_record(out)
        if saved.get("settings") != json.loads(json.dumps(record["settings"])) or \
                saved.get("grid") != json.loads(json.dumps(grid)):
            diff = sorted(k for k in set(saved.get("settings", {})) | set(record["settings"])
                          if saved.get("settings", {}).get(k) != json.loads(json.dumps(
                              record["settings"])).get(k))
            raise ckpt.CheckpointError(
                f"--resume: {out} was trained with different settings "
                f"(differs in: {', '.join(diff) or 'grid'}); resume without changing them")
    else:
        if (out / "checkpoints").exists() and any((out / "checkpoints").iterdir()):
            raise InputError(f"--out: {out} already holds a run; use --resume or a new directory")
        ckpt.write_run_json(out, record)

    env, cfg, prog = program_for(settings)
    bud = budget(settings)
    n_env = cfg.num_envs
    if bud.env_steps != settings["total_steps"]:
        print(f"lapjax: total_steps {settings['total_steps']} is not a multiple of num_envs "
              f"{n_env}: training {bud.env_steps} env steps ({bud.total_iters} steps of all "
              f"{n_env} envs)", file=sys.stderr)
    hp = build_hparams(settings, env, runs)
    keys = _run_keys(runs)
    ekeys = eval_keys(settings["lesion_seed"], settings["eval_n"])
    ep_len = int(settings["episode_length"])

    t_start = time.time()
    if resume:
        if ckpt.latest_step(out) is None:
            raise ckpt.CheckpointError(
                f"--resume: {out} has no checkpoint: the run stopped before its first chunk "
                "finished, so nothing was saved; start it again without --resume (same --out)")
        like = jax.eval_shape(prog.init, keys, hp)
        state, meta, step = ckpt.restore(out, like)
        state = jax.tree.map(jnp.asarray, state)
        first_chunk = meta["chunk"] + 1
        _truncate_csv(out / "metrics.csv", meta["metric_rows"], METRIC_FIELDS)
        _truncate_csv(out / "eval.csv", meta["eval_rows"], EVAL_FIELDS)
        episode_counts = meta["episode_counts"]
        metric_rows, eval_rows = meta["metric_rows"], meta["eval_rows"]
        wall_before = meta["wall_s"]
        last_stats = meta.get("last_eval")
    else:
        state = prog.init(keys, hp)
        first_chunk = 0
        for name, header in (("metrics.csv", METRIC_FIELDS), ("eval.csv", EVAL_FIELDS)):
            (out / name).write_text(",".join(header) + CSV_NEWLINE, newline="")
        episode_counts = [0] * len(runs)
        metric_rows = eval_rows = 0
        wall_before = 0.0
        last_stats = None

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=bud.env_steps, initial=min(first_chunk * bud.chunk_iters * n_env,
                                                    bud.env_steps),
                   unit="step", desc=f"train x{len(runs)}", dynamic_ncols=True)
    eval_every = settings["eval_every"]
    final_stats = last_stats if first_chunk >= bud.n_chunks else None
    chunks_done = 0
    interrupted = None
    for c in range(first_chunk, bud.n_chunks):
        if max_chunks is not None and chunks_done >= max_chunks:
            break
        t0 = time.time()
        start_iter = c * bud.chunk_iters
        iters = bud.iters_of(c)
        chunk = prog.chunk if iters == cfg.chunk_iters else chunk_program(settings, iters)
        state, chunk_out = chunk(state, hp, jnp.int32(start_iter))
        chunk_out = jax.device_get(chunk_out)
        dt = time.time() - t0
        _check_finite(chunk_out, runs, start_iter, n_env)
        rows = _episode_rows(chunk_out, runs, start_iter, n_env, episode_counts)
        with open(out / "metrics.csv", "a", newline="") as fh:
            csv.writer(fh, lineterminator=CSV_NEWLINE).writerows([[_fmt(v) for v in row] for row in rows])
        metric_rows += len(rows)
        env_steps = (start_iter + iters) * n_env
        is_last = c == bud.n_chunks - 1
        if is_last or (env_steps // eval_every) > ((start_iter * n_env) // eval_every):
            ev = jax.device_get(prog.evaluate(policy_params(state, settings), hp, ekeys, ep_len))
            erows, last_stats = _eval_rows(ev, runs, env_steps, is_last)
            with open(out / "eval.csv", "a", newline="") as fh:
                csv.writer(fh, lineterminator=CSV_NEWLINE).writerows([[_fmt(v) for v in row] for row in erows])
            eval_rows += len(erows)
            if is_last:
                final_stats = last_stats
        wall = wall_before + (time.time() - t_start)
        meta = {"chunk": c, "metric_rows": metric_rows, "eval_rows": eval_rows,
                "episode_counts": episode_counts, "wall_s": wall, "last_eval": last_stats}
        ckpt.save(out, c, state, meta)
        chunks_done += 1
        if bar is not None:
            done = np.asarray(chunk_out.done)
            n_ep = max(int(done.sum()), 1)
            bar.update(iters * n_env)
            post = {"success": f"{float(np.asarray(chunk_out.success)[done].sum()) / n_ep:.2f}",
                    "reward": f"{float(np.asarray(chunk_out.ep_return)[done].sum()) / n_ep:.1f}",
                    "steps/s": f"{iters * n_env * len(runs) / dt:.0f}"}
            if last_stats is not None:
                post["eval"] = f"{np.mean([s['success_rate'] for s in last_stats]):.2f}"
            bar.set_postfix(post)
        if stop["stop"] and not is_last:
            interrupted = (f"interrupted: stopped after chunk {c + 1} of {bud.n_chunks} "
                           f"(env step {env_steps} of {bud.env_steps}), checkpoint saved; "
                           f"continue with: lapjax train --resume --out {out}")
            break
    if bar is not None:
        bar.close()
    if interrupted:
        raise Interrupted(interrupted)
    if final_stats is None:  # stopped early (max_chunks): no summary yet
        return {}
    wall = wall_before + (time.time() - t_start)
    summary = _write_summary(out, runs, final_stats, state, wall)
    if plot:
        from lapjax.curves import plot_run

        plot_run(out)
    return summary


def _write_summary(out, runs, stats, state, wall: float) -> dict:
    import json

    import numpy as np

    per = []
    env_steps = np.asarray(state.env_steps)
    updates = np.asarray(state.updates)
    for r, run in enumerate(runs):
        per.append({**run, **stats[r], "env_steps": int(env_steps[r]), "updates": int(updates[r]),
                    "wall_s": wall})
    keys = [k for k in per[0] if k not in ("run", "grid", "seed") and
            isinstance(per[0][k], (int, float))]
    mean = {k: float(np.nanmean([p[k] for p in per])) if not all(
        isinstance(p[k], float) and math.isnan(p[k]) for p in per) else math.nan for k in keys}
    from lapjax.commands.info import device_record

    summary = {"mean": mean, "runs": per, "n_runs": len(per), "device": device_record(),
               "note": "wall_s is the wall time of the whole vmapped program (all runs together)"}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def load_run(run_dir, step: int | None = None):
    """(settings, runs, env, program, state) of a trained run directory."""
    from lapjax import checkpoint as ckpt

    rec = read_run_record(run_dir)
    settings = dict(rec["settings"])
    settings["hidden"] = tuple(settings["hidden"])
    runs = rec["runs"]
    env, cfg, prog = program_for(settings)
    hp = build_hparams(settings, env, runs)
    like = jax.eval_shape(prog.init, _run_keys(runs), hp)
    state, _, _ = ckpt.restore(run_dir, like, step)
    state = jax.tree.map(jnp.asarray, state)
    return settings, runs, env, prog, hp, state


def load_run_policy(run_dir, run: int = 0):
    """``(env, policy)`` of a trained run: ``policy(obs) -> action`` in [-1, 1]^3,
    deterministic (BN eval mode, no noise), jittable; ``run`` picks the vmapped run."""
    settings, runs, env, prog, hp, state = load_run(run_dir)
    if not 0 <= run < len(runs):
        raise InputError(f"run: got {run}, allowed 0..{len(runs) - 1}")
    actor = jax.tree.map(lambda x: x[run], policy_params(state, settings))
    agent = prog.trainer.agent

    def policy(obs):
        obs = jnp.asarray(obs, jnp.float32)
        if obs.ndim == 1:
            return agent.policy(actor, obs[None])[0]
        return agent.policy(actor, obs)

    return env, policy
