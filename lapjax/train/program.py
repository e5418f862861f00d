"""The pure training program: ``make_train(config, env)`` -> init / chunk / evaluate.

Nothing here touches files, prints or knows about devices: the host driver
(:mod:`lapjax.runs.driver`) places the arrays, runs the chunks and writes the run directory
(:mod:`lapjax.runs.rundir`).  This module also turns a flat *setting* (:mod:`lapjax.train.presets`)
into the static ``TrainConfig``, the batched ``HParams`` and the exact ``Budget``, and
caches the jitted vmapped programs per static choice.  ``TrainConfig`` holds the static
choices and ``HParams`` every numeric hyperparameter as an array leaf, so
``jax.jit(jax.vmap(chunk, in_axes=(0, 0, None)))`` trains a batch of seeds *and*
hyperparameter settings as one compiled program.

What one iteration of a chunk does, termination vs truncation (bootstrapped through the
step limit, not through completion), the schedules over the run (learning rates,
exploration noise, the rising discount) and the lesion pool (``task_pool``):
docs/MODEL.md, "The training loop in detail".
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from lapjax.agents import her, registry
from lapjax.agents.base import ActContext, Schedule, Transition, cosine_scale
from lapjax.train import settings as table
from lapjax.agents.replay import make_buffer
from lapjax.train.evaluation import (
    EvalOut,
    _where_tree,
    evaluate_policy,
    min_steps_fn,
)

Array = jax.Array
PyTree = Any

@dataclass(frozen=True)
class TrainConfig:
    """Static choices (the agent and its spec, buffer, schedule); hashable.  Validated
    once at the boundary (:func:`lapjax.train.settings.validate`), not here."""

    network: Any = None  # the agent's static spec (registry.spec); None: its default
    agent: str = "ddpg"  # a name of lapjax.agents.registry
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
    n_step: int = 1  # replay "her": n-step returns over the stored episode (her.nstep_transitions)
    run_block: int = 1  # runs vmapped together; blocks of them in sequence (over_runs)

    @property
    def total_iters(self) -> int:
        return self.chunk_iters * self.n_chunks

    @property
    def steps_per_chunk(self) -> int:
        return self.chunk_iters * self.num_envs


@struct.dataclass
class HParams:
    """Numeric hyperparameters: every leaf may carry a vmapped batch axis."""

    update: PyTree  # the agent's numeric hyperparameters (registry.hparams)
    eps_start: Array
    eps_end: Array
    eps_decay_episodes: Array
    noise_std: Array
    lr_final: Array  # learning rates anneal (cosine) to this fraction at the last iteration
    noise_final: Array  # Gaussian exploration std anneals (linearly) to this fraction
    gamma_gap_final: Array  # the discount's gap 1 - gamma anneals (linearly) to this fraction
    ou_theta: Array  # mean reversion of the "ou" exploration noise (1 = white)
    horizon: Array  # iterations of the whole run (TrainConfig.total_iters): schedules' length
    env: PyTree  # the environment's EnvParams
    her_ratio: Array  # replay "her": probability that a sampled transition is relabeled
    # bool: the run diverged in an earlier chunk and stays frozen (None: no run did);
    # set by the driver from its record of diverged runs (``lapjax.runs.driver``)
    frozen: Array | None = None


@struct.dataclass
class TrainState:
    """Full training state of one run (checkpointed as is)."""

    agent: PyTree  # the agent's state (its init)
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
    # (iters,) bool: the run is frozen after this iteration (it diverged here or earlier)
    frozen: Array | None = None





class Trainer(NamedTuple):
    init: Any
    chunk: Any
    evaluate: Any
    agent: Any  # the agent object (lapjax.agents.base.Agent)
    config: TrainConfig


class _Replay(NamedTuple):
    """A replay buffer as the training loop uses it (ring/brax transitions, or hindsight
    episodes): ``init(key)``, ``insert(buf, state, action, next_state, terminal, frozen)``,
    ``sample(buf, hp, gamma) -> (buf, Transition batch)`` (``gamma``: the n-step
    returns' discount), and ``revert(old, new, now)``:
    ``old`` where ``now``, for a ``new`` that is ``old`` plus this iteration's insert (the
    ring and hindsight buffers select only the written rows and their counters; brax's
    queue, which may roll its storage on an insert, is selected whole)."""

    init: Any
    insert: Any
    sample: Any
    revert: Any


def _hindsight_replay(cfg: TrainConfig, env) -> _Replay:
    """Episodes stored as mechanism states; the env recomputes obs and reward at sampling
    time for the stored or a hindsight goal, with ``n_step`` returns (:mod:`lapjax.agents.her`)."""
    if not all(hasattr(env, a) for a in ("goal_transition", "achieved_goal", "goal_size")):
        raise ValueError("replay 'her' needs an env with goal_transition / achieved_goal")
    if not getattr(env, "episode_length", None):
        raise ValueError("replay 'her' needs an env that keeps its own episode_length")
    buffer = her.HERReplay(cfg.buffer_size, cfg.num_envs, her.dummy_row(env, env.params),
                           env.goal_size, cfg.batch_size, env.episode_length)

    def insert(buf, state, action, nxt, terminal, frozen):
        rows = her.HERRow(mech=state.pipeline_state, action=action)
        achieved = jax.vmap(env.achieved_goal)(nxt.pipeline_state)
        return buffer.insert(buf, rows, achieved, nxt.done, keep=frozen)

    def sample(buf, hp: HParams, gamma: Array):
        buf, s = buffer.sample(buf, hp.her_ratio)
        if cfg.n_step == 1:
            return buf, her.transitions(env, hp.env, s)
        return buf, her.nstep_transitions(env, hp.env, buffer, buf, s, cfg.n_step, gamma)

    return _Replay(buffer.init, insert, sample, buffer.revert)


def _transition_replay(cfg: TrainConfig, env) -> _Replay:
    """(obs, action, reward, next obs, discount mask) rows: ``ring`` or brax's ``brax``."""
    f32 = jnp.float32
    dummy = Transition(obs=jnp.zeros((env.observation_size,), f32),
                       action=jnp.zeros((env.action_size,), f32), reward=jnp.zeros((), f32),
                       next_obs=jnp.zeros((env.observation_size,), f32),
                       discount_mask=jnp.zeros((), f32))
    buffer = make_buffer(cfg.replay, cfg.buffer_size, dummy, cfg.batch_size)
    masked = cfg.replay != "brax"

    def insert(buf, state, action, nxt, terminal, frozen):
        tr = Transition(obs=state.obs, action=action, reward=nxt.reward.astype(f32),
                        next_obs=nxt.obs, discount_mask=1.0 - terminal.astype(f32))
        return buffer.insert_internal(buf, tr, keep=frozen) if masked else \
            buffer.insert_internal(buf, tr)

    def sample(buf, hp: HParams, gamma: Array):
        return buffer.sample_internal(buf)

    if masked:
        def revert(old, new, now):
            return buffer.revert(old, new, now, cfg.num_envs)
    else:
        def revert(old, new, now):
            return jax.tree.map(lambda a, b: jnp.where(now, a, b), old, new)

    return _Replay(buffer.init, insert, sample, revert)


class _Resets(NamedTuple):
    """Where a finished env restarts: ``pool(ts, hp, frozen) -> (ts, pool)`` once per
    chunk, ``fresh(hp, pool, key) -> env states`` (one per env) every iteration."""

    pool: Any
    fresh: Any


def _resets(cfg: TrainConfig, env, v_reset) -> _Resets:
    """``task_pool = 0``: ``env.reset_fn`` (a planned lesion per reset); ``P > 0``: a pool
    of P lesions planned per chunk, drawn uniformly, with fresh initial joints."""
    n = cfg.num_envs
    if cfg.task_pool == 0:
        return _Resets(lambda ts, hp, frozen: (ts, None),
                       lambda hp, pool, key: v_reset(hp.env, jax.random.split(key, n)))
    if not (hasattr(env, "sample_task") and hasattr(env, "task_state")):
        raise ValueError("task_pool > 0 needs an env with sample_task and task_state")

    def pool(ts: TrainState, hp: HParams, frozen):
        key, k_pool = jax.random.split(ts.key)
        ts = ts.replace(key=jnp.where(frozen, ts.key, key))  # a frozen run's key stays
        return ts, jax.vmap(env.sample_task, in_axes=(None, 0))(
            hp.env, jax.random.split(k_pool, cfg.task_pool))

    def fresh(hp: HParams, tasks, key):
        k_idx, k_q = jax.random.split(key)
        idx = jax.random.randint(k_idx, (n,), 0, cfg.task_pool)
        picked = jax.tree.map(lambda x: x[idx], tasks)
        q0 = jax.random.uniform(k_q, (n, env.action_size), jnp.float32,
                                hp.env.init_low, hp.env.init_high)
        return jax.vmap(env.task_state, in_axes=(None, 0, 0))(hp.env, picked, q0)

    return _Resets(pool, fresh)


def _progress(i: Array, hp: HParams) -> Array:
    """Fraction of the run's iterations done at iteration ``i`` (the schedules' clock)."""
    return i.astype(jnp.float32) / jnp.maximum(hp.horizon - 1.0, 1.0)


def _behaviour(cfg: TrainConfig, agent):
    """``act(ts, i, hp, key) -> (action, epsilon, noise state)``: the agent's behaviour
    action (its exploration), uniform random during warm-up."""

    def act(ts: TrainState, i: Array, hp: HParams, k_act: Array):
        warm = None
        if cfg.warmup_steps > 0:
            warm = i * cfg.num_envs < cfg.warmup_steps  # unbatched: iteration index only
        ctx = ActContext(progress=_progress(i, hp), episodes=ts.episodes, noise=ts.noise,
                         warm=warm)
        action, noise, eps = agent.act(ts.agent, ts.env_state.obs, k_act, hp, ctx)
        return action, jnp.asarray(eps, jnp.float32), noise

    return act


LOGGED = ("critic_loss", "actor_loss", "q")  # the update info a chunk returns (ChunkOut)


def _updates(cfg: TrainConfig, agent, replay: _Replay):
    """``phase(ts, hp, i, key, frozen) -> (ts, mean losses, frozen)``: the
    ``updates_per_iter`` gradient updates of iteration ``i`` on the run's schedules
    (cosine learning rates, rising discount).  A non-finite loss or weight
    (``agent.finite``) freezes the run: this and every later update keep the last
    finite agent state -- the one place divergence is handled."""

    def phase(ts: TrainState, hp: HParams, i: Array, key: Array, frozen: Array):
        progress = _progress(i, hp)
        # gamma_t = 1 - (1 - gamma) * linear_scale(progress, gamma_gap_final), written as
        # gamma + ... so that it is gamma bit for bit at gamma_gap_final = 1 (1 - (1 - g)
        # rounds for g < 0.5)
        gamma = hp.update.gamma
        gamma = gamma + (1.0 - gamma) * (1.0 - hp.gamma_gap_final) * progress
        sched = Schedule(progress=progress, lr_scale=cosine_scale(progress, hp.lr_final),
                         gamma=gamma)
        first = (i // cfg.update_every) * cfg.updates_per_iter  # this phase's first update

        def one(carry, j):
            agent_state, buf, bad = carry
            buf, batch = replay.sample(buf, hp, sched.gamma)
            new, info = agent.update(agent_state, batch, hp.update, sched,
                                     jax.random.fold_in(key, j), first + j)
            bad = jnp.logical_or(bad, jnp.logical_not(agent.finite(new, info)))
            agent_state = jax.tree.map(lambda a, b: jnp.where(bad, a, b), agent_state, new)
            return (agent_state, buf, bad), {k: info[k] for k in LOGGED}

        (agent_state, buf, bad), infos = jax.lax.scan(
            one, (ts.agent, ts.buffer, frozen), jnp.arange(cfg.updates_per_iter))
        ts = ts.replace(agent=agent_state, buffer=buf, updates=ts.updates + cfg.updates_per_iter)
        return ts, jax.tree.map(jnp.mean, infos), bad

    def none(ts, hp, i, key, frozen):
        z = jnp.zeros((), jnp.float32)
        return ts, {k: z for k in LOGGED}, frozen

    return phase, none


def _freeze(now: Array, old: TrainState, new: TrainState, replay: _Replay) -> TrainState:
    """``old`` where ``now`` (a run that diverged keeps its state from before this
    iteration: the rows this iteration wrote are taken back out of its buffer), else
    ``new``.  The agent is not selected: the update phase already kept its last finite
    update."""
    sel = lambda a, b: jnp.where(now, a, b)  # noqa: E731
    rest = {f.name: jax.tree.map(sel, getattr(old, f.name), getattr(new, f.name))
            for f in dataclasses.fields(TrainState) if f.name not in ("buffer", "agent")}
    return new.replace(buffer=replay.revert(old.buffer, new.buffer, now), **rest)


def make_train(config: TrainConfig, env) -> Trainer:
    """Closures over ``config`` and ``env``: ``init(key, hp)``, ``chunk(ts, hp,
    start_iter)``, ``evaluate(actor_vars, hp, lesion_keys, episode_length)``.  The
    optional features come from small pieces chosen once here: the replay
    (:func:`_hindsight_replay` or :func:`_transition_replay`), the behaviour action
    (:func:`_behaviour`), the resets (:func:`_resets`) and the update phase (:func:`_updates`)."""
    cfg, n = config, config.num_envs
    spec = cfg.network if cfg.network is not None else registry.spec(cfg.agent, {})
    agent = registry.build(cfg.agent, env.observation_size, env.action_size, spec)
    replay = _hindsight_replay(cfg, env) if cfg.replay == "her" else _transition_replay(cfg, env)
    v_reset = jax.vmap(env.reset_fn, in_axes=(None, 0))
    v_step = jax.vmap(env.step_fn, in_axes=(None, 0, 0))
    resets = _resets(cfg, env, v_reset)
    act = _behaviour(cfg, agent)
    update_phase, no_update = _updates(cfg, agent, replay)
    get_min_steps = min_steps_fn(env)

    def init(key: Array, hp: HParams) -> TrainState:
        k_agent, k_buf, k_env, k_noise, key = jax.random.split(key, 5)
        return TrainState(
            agent=agent.init(k_agent, hp.update), buffer=replay.init(k_buf),
            env_state=v_reset(hp.env, jax.random.split(k_env, n)),
            ep_return=jnp.zeros((n,), jnp.float32), ep_steps=jnp.zeros((n,), jnp.int32),
            noise=jax.random.normal(k_noise, (n, env.action_size), jnp.float32),
            episodes=jnp.zeros((), jnp.int32), env_steps=jnp.zeros((), jnp.int32),
            updates=jnp.zeros((), jnp.int32), key=key)

    def iteration(ts: TrainState, i: Array, hp: HParams, pool, frozen: Array):
        """One env step of every env, its transitions stored, then the updates if due."""
        key, k_act, k_reset, k_upd = jax.random.split(ts.key, 4)
        action, eps, noise = act(ts, i, hp, k_act)
        nxt = v_step(hp.env, ts.env_state, action)
        done = nxt.done > 0.5
        terminal = jnp.logical_and(done, jnp.logical_not(nxt.info["truncation"] > 0.5))
        buf = replay.insert(ts.buffer, ts.env_state, action, nxt, terminal, frozen)
        ep_return, ep_steps = ts.ep_return + nxt.reward, ts.ep_steps + 1
        if getattr(agent, "uses_noise", False):  # a finished episode redraws its noise state
            noise = jnp.where(done[:, None], jax.random.normal(
                jax.random.fold_in(k_reset, 7), noise.shape), noise)
        ts = ts.replace(
            buffer=buf, env_state=_where_tree(done, resets.fresh(hp, pool, k_reset), nxt),
            ep_return=jnp.where(done, 0.0, ep_return), ep_steps=jnp.where(done, 0, ep_steps),
            noise=noise, episodes=ts.episodes + jnp.sum(done).astype(jnp.int32),
            env_steps=ts.env_steps + n, key=key)
        learn = jnp.logical_and((i + 1) % cfg.update_every == 0,
                                (i + 1) * n >= cfg.warmup_steps)
        ts, info, bad = jax.lax.cond(learn, update_phase, no_update, ts, hp, i, k_upd, frozen)
        return ts, ChunkOut(done, ep_return, ep_steps, nxt.info["success"] > 0.5,
                            info["critic_loss"], info["actor_loss"], info["q"], eps, bad)

    def chunk(ts: TrainState, hp: HParams, start_iter: Array):
        """``cfg.chunk_iters`` iterations from iteration index ``start_iter`` (unbatched);
        a run frozen before or during it keeps its state, its outputs masked."""
        iters = start_iter + jnp.arange(cfg.chunk_iters, dtype=jnp.int32)
        frozen = jnp.zeros((), bool) if hp.frozen is None else hp.frozen
        ts, pool = resets.pool(ts, hp, frozen)

        def body(carry, i):
            old, frozen = carry
            new, out = iteration(old, i, hp, pool, frozen)
            now = out.frozen  # frozen before, or an update of this iteration diverged
            nan = jnp.full((), jnp.nan, jnp.float32)
            out = out._replace(done=jnp.logical_and(out.done, jnp.logical_not(now)),
                               critic_loss=jnp.where(frozen, nan, out.critic_loss),
                               actor_loss=jnp.where(frozen, nan, out.actor_loss),
                               q=jnp.where(frozen, nan, out.q), frozen=now)
            return (_freeze(now, old, new, replay), now), out

        (ts, _), out = jax.lax.scan(body, (ts, frozen), iters)
        return ts, out

    def evaluate(actor_vars: PyTree, hp: HParams, lesion_keys: Array,
                 episode_length: int) -> EvalOut:
        """Deterministic policy (BN eval mode, no noise) from each lesion key's reset, for
        ``episode_length`` steps (the evaluation horizon, also where training truncates
        its episodes earlier: ``train_episode_length``)."""
        ev_env = env.with_episode_length(episode_length) if hasattr(
            env, "with_episode_length") and env.episode_length is not None else env
        return evaluate_policy(ev_env, hp.env, lambda s: agent.policy(actor_vars, s.obs),
                               lesion_keys, episode_length, get_min_steps)

    return Trainer(init, chunk, evaluate, agent, cfg)


def replace_config(cfg: TrainConfig, **kw) -> TrainConfig:
    return dataclasses.replace(cfg, **kw)


# =========================================================================== settings -> program
# Building configs, hyperparameters and compiled programs from a flat setting (host side,
# nothing traced); the programs themselves are the pure functions above.


def train_episode_length(settings: dict) -> int:
    """Where training truncates its episodes: ``train_episode_length``, or the evaluation
    horizon ``episode_length`` when it is 0 (the default)."""
    return int(settings.get("train_episode_length", 0) or settings["episode_length"])


def build_env(settings: dict):
    """LaparoscopeEnv from a setting's static env keys; its step limit is the training
    one (:func:`train_episode_length`), evaluation runs ``episode_length`` steps."""
    from lapjax.env.laparoscope import LaparoscopeEnv

    return LaparoscopeEnv(descriptor=settings["descriptor"], reward=settings["reward"],
                          episode_length=train_episode_length(settings))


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
    """The static TrainConfig of a (validated) setting: the table's ``network`` and
    ``config`` keys (:mod:`lapjax.train.settings`), chunks of ``chunk_iters =
    chunk_steps // num_envs`` iterations, ``n_chunks`` of them.  The exact budget (a
    shorter last chunk) is :func:`budget`; ``TrainConfig.total_iters`` is an upper bound."""
    b = budget(settings)
    name = agent_of(settings)
    config = {k: table.value(settings, k) for k in table.keys_to("config")}
    config["run_block"] = run_block(settings)
    return TrainConfig(network=registry.spec(name, table.resolved(settings)), agent=name,
                       chunk_iters=b.chunk_iters, n_chunks=b.n_chunks, **config)


def agent_of(settings: dict) -> str:
    """The setting's agent (``agent``; records written before the key: ``ddpg``)."""
    return table.value(settings, "agent")


#: ``run_block = 0`` (auto): the block of runs vmapped together on each backend.  CPU: 1
#: (bitwise invariance measured, docs/results/batch_invariance.md); accelerators: 16, a
#: placeholder not yet measured on one
AUTO_RUN_BLOCK = {"cpu": 1}
AUTO_RUN_BLOCK_ACCELERATOR = 16


def run_block(settings: dict) -> int:
    """The number of runs computed side by side (:func:`over_runs`): the setting's
    ``run_block``, or with 0 (auto, the default) the backend's :data:`AUTO_RUN_BLOCK`."""
    b = int(settings.get("run_block", 0))
    if b > 0:
        return b
    return AUTO_RUN_BLOCK.get(jax.default_backend(), AUTO_RUN_BLOCK_ACCELERATOR)


def run_table(settings: dict, grid_pts: list[dict]) -> list[dict]:
    """One row per vmapped run: grid point values (innermost: seeds
    ``seed_offset .. seed_offset + S - 1``)."""
    rows = []
    first = settings.get("seed_offset", 0)
    for g, point in enumerate(grid_pts):
        for seed in range(first, first + settings["seeds"]):
            rows.append({"run": len(rows), "grid": g, "seed": seed, **point})
    return rows


def build_hparams(settings: dict, env, runs: list[dict],
                  frozen: list[bool] | None = None) -> HParams:
    """Batched HParams (leading axis = run) from the setting and each run's grid point;
    ``frozen[r]`` marks run ``r`` as diverged (it stays frozen, ``HParams.frozen``)."""
    def val(run, k):
        # a grid key may be absent from settings; a run.json written before a key
        # existed lacks it: the table's default holds
        return run[k] if k in run else table.value(settings, k)

    f32 = lambda k: jnp.asarray([val(r, k) for r in runs], jnp.float32)  # noqa: E731
    name = agent_of(settings)
    upd = registry.hparams(name, {k: f32(k) for k in table.keys_to("update", name)})
    B = len(runs)
    env_p = jax.tree.map(lambda x: jnp.broadcast_to(x, (B,) + jnp.shape(x)), env.params)
    fields = {k[4:] for k in settings if k.startswith("env.")}
    fields |= {k[4:] for r in runs for k in r if isinstance(k, str) and k.startswith("env.")}
    for fld in sorted(fields):
        old = getattr(env_p, fld)
        vals = jnp.asarray([val(r, "env." + fld) for r in runs], old.dtype)
        env_p = env_p.replace(**{fld: jnp.broadcast_to(
            vals.reshape((B,) + (1,) * (old.ndim - 1)), old.shape)})
    return HParams(update=upd, **{k: f32(k) for k in table.keys_to("hparams")},
                   horizon=jnp.full((B,), budget(settings).total_iters, jnp.float32),
                   env=env_p,
                   frozen=jnp.asarray(frozen if frozen is not None else [False] * B, bool))


class Program(NamedTuple):
    """The compiled pieces of a run: jitted vmapped init / chunk / evaluate."""

    trainer: Trainer
    init: Any
    chunk: Any
    evaluate: Any


def over_runs(f, in_axes, block: int):
    """``jax.vmap(f, in_axes)`` over the leading runs axis, computed ``block`` runs at a
    time: the runs are padded (copies of the last one, dropped from the outputs) to a
    multiple of ``block``, split into blocks, and ``lax.map`` runs the same vmapped
    ``block``-wide computation on each block in turn.

    Every run therefore goes through one compiled computation of fixed shape whatever
    the number of runs beside it (alone, in a sweep, on one device or a share of many):
    XLA picks its kernels and summation orders from the shapes, so a ``jax.vmap`` over
    all runs would give a seed other bits in a program of another size.  With
    ``block = 1`` (the CPU default) a run's position in its block is fixed as well.
    """
    vf = jax.vmap(f, in_axes=in_axes)
    mapped = [i for i, ax in enumerate(in_axes) if ax is not None]

    def g(*args):
        n = jax.tree.leaves(args[mapped[0]])[0].shape[0]
        nb = -(-n // block)

        def split(x):
            if nb * block > n:
                x = jnp.concatenate([x, jnp.repeat(x[-1:], nb * block - n, axis=0)], axis=0)
            return x.reshape((nb, block) + x.shape[1:])

        def body(blocks):
            full = list(args)
            for i, b in zip(mapped, blocks):
                full[i] = b
            return vf(*full)

        ys = jax.lax.map(body, tuple(jax.tree.map(split, args[i]) for i in mapped))
        return jax.tree.map(lambda y: y.reshape((nb * block,) + y.shape[2:])[:n], ys)

    return g


def compile_program(cfg: TrainConfig, env) -> Program:
    tr = make_train(cfg, env)
    b = cfg.run_block
    init = jax.jit(over_runs(tr.init, (0, 0), b))
    chunk = jax.jit(over_runs(tr.chunk, (0, 0, None), b), donate_argnums=(0,))
    evaluate = jax.jit(over_runs(tr.evaluate, (0, 0, None, None), b), static_argnums=(3,))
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
                                settings["reward"], train_episode_length(settings))
    return env, cfg, prog


def chunk_program(settings: dict, iters: int):
    """The jitted vmapped chunk of ``iters`` iterations for a setting (the full-length
    one of :func:`program_for`, or the shorter last chunk of an exact budget); cached
    like :func:`program_for`, so each length is compiled once per process."""
    cfg = replace_config(build_config(settings), n_chunks=1, chunk_iters=iters)
    return _cached_program(cfg, settings["descriptor"], settings["reward"],
                           train_episode_length(settings))[1].chunk


def chunk_trainer(settings: dict, iters: int) -> Trainer:
    """The :class:`Trainer` whose ``chunk`` is :func:`chunk_program`'s (same cache), for
    drivers that wrap the unjitted functions themselves (the sharded driver)."""
    cfg = replace_config(build_config(settings), n_chunks=1, chunk_iters=iters)
    return _cached_program(cfg, settings["descriptor"], settings["reward"],
                           train_episode_length(settings))[1].trainer


def updates_at(settings: dict, env_steps: int) -> int:
    """Gradient updates a run of ``settings`` has made after ``env_steps`` env steps
    (a whole number of iterations): the chunk's schedule in closed form -- iteration
    ``i`` (0-based) updates ``updates_per_iter`` times when ``(i + 1) % update_every == 0``
    and ``(i + 1) * num_envs >= warmup_steps``."""
    n, every = settings["num_envs"], settings["update_every"]
    iters = env_steps // n
    first = max(1, -(-settings["warmup_steps"] // n))  # smallest i + 1 past warm-up
    if iters < first:
        return 0
    return (iters // every - (first - 1) // every) * settings["updates_per_iter"]


def policy_params(state: TrainState, settings: dict) -> PyTree:
    """The policy parameters that evaluation, ``lapjax evaluate`` and ``render`` use:
    the online actor (``eval_actor = "online"``, default) or the agent's Polyak-averaged
    copy (``"target"``) where it keeps one (the agent's ``eval_params``)."""
    return registry.module(agent_of(settings)).eval_params(
        state.agent, settings.get("eval_actor", "online"))


def run_keys(runs: list[dict]) -> Array:
    """One PRNG key per run of a run table (``jax.random.PRNGKey(seed)``)."""
    return jax.vmap(jax.random.PRNGKey)(jnp.asarray([r["seed"] for r in runs], jnp.uint32))

