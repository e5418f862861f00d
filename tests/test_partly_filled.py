"""Every reward x descriptor x replay (ring, HER with 1- and 3-step returns) on a partly
filled buffer: the sampled batch and the first update are finite, and the n-step returns
equal the rewards the env gave step by step.

Before the ring is full the slots past ``filled`` are all zeros; a zero row's task has
``distance_norm = 0``, so a reward recomputed there may be NaN (``0/0``): the n-step sum
must select the steps it uses, not multiply the others by 0.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lapjax.agents import her
from lapjax.agents.ddpg import DDPG
from lapjax.env import descriptors, rewards
from lapjax.env.laparoscope import LaparoscopeEnv
from lapjax.train import presets
from lapjax.train.program import (
    _hindsight_replay, _transition_replay, build_config, build_hparams, replace_config)

EP, N_ENVS, FILLED = 20, 2, 6
VARIANTS = [("ring", 1), ("her", 1), ("her", 3)]


def _settings(reward, descriptor):
    return presets.apply_overrides(presets.preset("efficient"), {
        "reward": reward, "descriptor": descriptor, "num_envs": N_ENVS, "batch_size": 128,
        "buffer_size": (2 * EP + 1) * N_ENVS * 2, "episode_length": EP, "hidden": (16, 16),
        "warmup_steps": 0, "total_steps": 1000, "chunk_steps": 1000, "eval_every": 1000})


def _record(env, params, key):
    """FILLED steps of every env from a reset under random actions (no episode ends)."""
    state = jax.vmap(env.reset_fn, in_axes=(None, 0))(params, jax.random.split(key, N_ENVS))
    step = jax.jit(jax.vmap(env.step_fn, in_axes=(None, 0, 0)))
    acts = jax.random.uniform(jax.random.fold_in(key, 1), (FILLED, N_ENVS, 3),
                              minval=-1.0, maxval=1.0)
    steps = []
    for t in range(FILLED):
        nxt = step(params, state, acts[t])
        steps.append((state, acts[t], nxt))
        state = nxt
    assert not any(bool(jnp.any(n.done > 0.5)) for _, _, n in steps)
    return steps


def _finite_tree(tree) -> bool:
    return all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(tree)
               if jnp.issubdtype(x.dtype, jnp.floating))


@functools.lru_cache(maxsize=None)
def _update_fn(obs_size, spec):
    """A fresh agent's first update on a batch, jitted once per observation size."""
    agent = DDPG(obs_size, 3, spec)

    @jax.jit
    def first(batch, upd):
        state = agent.init(jax.random.PRNGKey(2), upd)
        return agent.update(state, batch, upd, jax.random.PRNGKey(3), True)

    return first


@pytest.mark.parametrize("descriptor", descriptors.names())
@pytest.mark.parametrize("reward", rewards.names())
def test_partly_filled_buffer(reward, descriptor):
    settings = _settings(reward, descriptor)
    env = LaparoscopeEnv(descriptor=descriptor, reward=reward, episode_length=EP)
    hp = jax.tree.map(lambda x: x[0], build_hparams(settings, env, [{"seed": 0}]))
    upd = hp.update
    steps = _record(env, hp.env, jax.random.PRNGKey(7))
    base = build_config(settings)
    update = _update_fn(env.observation_size, base.network.network)
    for replay_kind, n_step in VARIANTS:
        cfg = replace_config(base, replay=replay_kind, n_step=n_step)
        replay = (_hindsight_replay if replay_kind == "her" else _transition_replay)(cfg, env)
        buf = replay.init(jax.random.PRNGKey(1))
        for state, action, nxt in steps:
            buf = replay.insert(buf, state, action, nxt, jnp.zeros((N_ENVS,), bool),
                                jnp.zeros((), bool))
        buf, batch = jax.jit(replay.sample)(buf, hp, upd.gamma)
        assert _finite_tree(batch), (replay_kind, n_step)
        new, info = update(batch, upd)
        assert np.isfinite(float(info["critic_loss"])) and np.isfinite(float(info["actor_loss"]))
        assert _finite_tree((new.actor, new.critic)), (replay_kind, n_step)
        if replay_kind == "her":
            _check_nstep_returns(env, hp, cfg, buf, steps, n_step, float(upd.gamma))


def _check_nstep_returns(env, hp, cfg, buf, steps, n, gamma):
    """Every stored slot, its own goal: the return is the env's rewards of the stored
    steps ahead (at most ``n``, none past ``filled``), the mask ``gamma^(m-1)``."""
    buffer = her.HERReplay(cfg.buffer_size, cfg.num_envs, her.dummy_row(env, env.params),
                           env.goal_size, cfg.batch_size, env.episode_length)
    slot = jnp.repeat(jnp.arange(FILLED, dtype=jnp.int32), N_ENVS)
    envs = jnp.tile(jnp.arange(N_ENVS, dtype=jnp.int32), FILLED)
    goal = jnp.zeros((slot.shape[0], env.goal_size))  # unused: no row is relabeled
    sample = her.HERSample(rows=None, goal=goal, relabeled=jnp.zeros(slot.shape, bool),
                           slot=slot, env=envs, goal_slot=slot)
    tr = her.nstep_transitions(env, hp.env, buffer, buf, sample, n, jnp.float32(gamma))
    rew = np.asarray([np.asarray(nxt.reward, np.float64) for _, _, nxt in steps])  # (T, envs)
    for i, (t, e) in enumerate(zip(np.asarray(slot), np.asarray(envs))):
        m = min(n, FILLED - t)
        ref = sum(gamma ** k * rew[t + k, e] for k in range(m))
        assert float(tr.reward[i]) == pytest.approx(ref, rel=1e-5, abs=1e-5), (t, e)
        assert float(tr.discount_mask[i]) == pytest.approx(gamma ** (m - 1), rel=1e-6)
        np.testing.assert_allclose(tr.next_obs[i], steps[t + m - 1][2].obs[e], atol=1e-5)
