"""The agent protocol that the training loop (:mod:`lapjax.train.program`) drives.

An agent module defines a class with the methods of :class:`Agent` and, at module
level, ``make(obs_size, action_size, spec)``, ``spec_from_settings(settings)`` (its
hashable static choices; ``{}`` gives the defaults), ``HParams`` (its numeric struct: its
``update`` rows of the settings table, ``gamma`` among them) and ``eval_params(state,
which)``; one line in :mod:`lapjax.agents.registry` names the module.  The
loop owns the envs, replay (ring, HER, n-step), warm-up, schedules, divergence freeze
and evaluation; the agent owns its networks, exploration and update.  Every method is a
pure function of pytrees (``jit``/``vmap``/``scan`` go through it).
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol

import jax
import jax.numpy as jnp

Array = jax.Array
PyTree = Any


class Transition(NamedTuple):
    """A batch of transitions; ``discount_mask`` carries the bootstrap factor of the
    target (0 on true termination; ``gamma^(m-1)`` after an m-step return)."""

    obs: Array
    action: Array
    reward: Array
    next_obs: Array
    discount_mask: Array


class ActContext(NamedTuple):
    """What the loop knows when an agent acts (unbatched over envs except ``noise``)."""

    progress: Array  # () fraction of the run's iterations done (the schedules' clock)
    episodes: Array  # () episodes completed by all envs of the run
    noise: Array  # (num_envs, action_size) per-env exploration state, N(0, 1) at reset
    warm: Array | None  # () bool: a warm-up iteration (uniform actions); None: no warm-up


class Schedule(NamedTuple):
    """The run's schedules at an update: scale the learning rates by ``lr_scale``; use
    ``gamma`` (the rising discount) in the TD target."""

    progress: Array
    lr_scale: Array
    gamma: Array


class Agent(Protocol):
    """``hp`` below is the agent's numeric hyperparameter struct (``HParams.update``);
    ``loop_hp`` the loop's whole ``HParams`` (exploration keys live there)."""

    def init(self, key: Array, hp: PyTree) -> PyTree:
        """A fresh agent state."""

    def act(self, state: PyTree, obs: Array, key: Array, loop_hp: PyTree,
            ctx: ActContext) -> tuple[Array, Array, Array]:
        """Behaviour actions in ``[-1, 1]`` for ``obs`` (num_envs, obs_size): returns
        ``(action, noise, epsilon)``, the new exploration state and the epsilon in use
        (0 where the agent has none)."""

    def update(self, state: PyTree, batch: Transition, hp: PyTree, sched: Schedule,
               key: Array, step: Array) -> tuple[PyTree, dict]:
        """One gradient update; ``step`` is the run's update counter (an unbatched
        int32: delayed updates are ``lax.cond`` branches).  ``info`` holds at least the
        scalars ``critic_loss``, ``actor_loss`` and ``q``."""

    def policy(self, params: PyTree, obs: Array) -> Array:
        """The deterministic action evaluation uses."""

    def eval_params(self, state: PyTree, which: str) -> PyTree:
        """The parameters :meth:`policy` takes: ``"online"`` or ``"target"``."""

    def finite(self, state: PyTree, info: dict) -> Array:
        """True when the update's losses and the agent's weights are all finite."""


def all_finite(info: dict, *trees) -> Array:
    """The losses in ``info`` and every float leaf of ``trees`` are finite (one
    reduction: inf or NaN anywhere makes the sum non-finite)."""
    total = sum(jnp.sum(x) for x in jax.tree.leaves(trees)
                if jnp.issubdtype(x.dtype, jnp.floating))
    return jnp.isfinite(info["critic_loss"] + info["actor_loss"]) & jnp.isfinite(total)


def warmup(action: Array, key: Array, warm: Array | None) -> Array:
    """Uniform actions in ``[-1, 1]`` where ``warm`` (the loop's warm-up), else ``action``;
    every agent's :meth:`Agent.act` ends with it (``key``: the key it acted with)."""
    if warm is None:
        return action
    rand = jax.random.uniform(jax.random.fold_in(key, 1), action.shape, minval=-1.0, maxval=1.0)
    return jnp.where(warm, rand, action)


def cosine_scale(progress: Array, final: Array) -> Array:
    """Cosine annealing factor from 1 at ``progress = 0`` to ``final`` at 1 (then held);
    the curve of ``optax.cosine_decay_schedule(1, decay_steps, alpha=final)`` on a traced
    progress fraction, so ``final`` can be a vmapped hyperparameter."""
    p = jnp.clip(progress, 0.0, 1.0)
    return final + (1.0 - final) * 0.5 * (1.0 + jnp.cos(jnp.pi * p))


def linear_scale(progress: Array, final: Array) -> Array:
    """Linear annealing factor from 1 at ``progress = 0`` to ``final`` at 1 (then held)."""
    p = jnp.clip(progress, 0.0, 1.0)
    return 1.0 + p * (final - 1.0)
