"""Soft Actor-Critic (Haarnoja et al. 2018, learned temperature) as a lapjax agent.

A tanh-Gaussian actor ``a = tanh(u)``, ``u = mean + std * eps`` (``log_std`` hard-clipped
to [-20, 2]), ``n_critics`` critics Q_i(s, a) with target networks Q'_i (Polyak ``tau``),
and a temperature ``alpha = exp(log_alpha)`` tuned towards the target entropy ``-|A|``.
Losses (pure functions below, shared with CrossQ):
critic ``sum_i mean (Q_i(s, a) - y)^2`` with ``y = r + gamma m (min_i Q'_i(s', a') -
alpha log pi(a'|s'))``, ``a' ~ pi(s')`` (``m = 0`` rows select ``r``: no bootstrap);
actor ``mean(alpha log pi(a|s) - min_i Q_i(s, a))``; temperature
``mean(-log_alpha * sg(log pi(a|s) + target_entropy))`` (gradient in ``log_alpha``).
One update: critic step, actor step (on the new critic), temperature step (on the actor
step's log pi), then the target update; learning rates ``hp.*_lr * sched.lr_scale`` and
discount ``sched.gamma``.  There is no target actor: ``eval_params`` gives the actor for
``"online"`` and ``"target"`` alike.  Exploration is the policy's own sampling
(uniform actions in the loop's warm-up, :func:`lapjax.agents.base.warmup`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from lapjax.agents.base import ActContext, Schedule, Transition, all_finite, warmup
from lapjax.agents.ddpg import _adam, _with_lr, soft_update

Array = jax.Array
PyTree = Any

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
_LOG2 = math.log(2.0)


# --------------------------------------------------------------------------- spec, hparams


@dataclass(frozen=True)
class SACSpec:
    """Static (structural) choices; hashable, not traced."""

    hidden: tuple[int, ...] = (256, 256)
    layer_norm: bool = False  # LayerNorm after every critic hidden layer (before ReLU)
    n_critics: int = 2


@struct.dataclass
class SACHParams:
    """Numeric hyperparameters (array leaves; a leading run axis may be vmapped)."""

    actor_lr: Array
    critic_lr: Array
    alpha_lr: Array
    tau: Array
    gamma: Array  # the configured discount; the update uses the scheduled ``sched.gamma``
    init_alpha: Array  # temperature at init: log_alpha starts at log(init_alpha)


@struct.dataclass
class SACState:
    """Everything the learner owns (all array leaves)."""

    actor: PyTree  # {"params": ...}
    critic: PyTree
    target_critic: PyTree
    log_alpha: Array  # () float32
    actor_opt: PyTree
    critic_opt: PyTree
    alpha_opt: PyTree


# --------------------------------------------------------------------------- networks


class TanhGaussianActor(nn.Module):
    """obs -> (mean, log_std) of the pre-tanh Gaussian; ``log_std`` clipped to
    [LOG_STD_MIN, LOG_STD_MAX] (a hard clip: no gradient beyond the bounds)."""

    action_size: int
    hidden: tuple[int, ...] = (256, 256)

    @nn.compact
    def __call__(self, obs):
        x = obs
        for h in self.hidden:
            x = nn.relu(nn.Dense(h)(x))
        out = nn.Dense(2 * self.action_size)(x)
        mean, log_std = jnp.split(out, 2, axis=-1)
        return mean, jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)


class Critic(nn.Module):
    """Q(s, a) on the concatenated (s, a): [Dense -> LayerNorm? -> ReLU]* -> Dense(1)."""

    hidden: tuple[int, ...]
    layer_norm: bool = False

    @nn.compact
    def __call__(self, obs, action):
        x = jnp.concatenate([obs, action], axis=-1)
        for h in self.hidden:
            x = nn.Dense(h)(x)
            if self.layer_norm:
                x = nn.LayerNorm()(x)
            x = nn.relu(x)
        return nn.Dense(1)(x)[..., 0]


class Critics(nn.Module):
    """``n`` independent critics; output shape (n, batch)."""

    hidden: tuple[int, ...]
    layer_norm: bool
    n: int

    @nn.compact
    def __call__(self, obs, action):
        vm = nn.vmap(Critic, variable_axes={"params": 0}, split_rngs={"params": True},
                     in_axes=None, out_axes=0, axis_size=self.n)
        return vm(self.hidden, self.layer_norm, name="q")(obs, action)


# --------------------------------------------------------------------------- tanh Gaussian


def _log_prob(eps: Array, u: Array, log_std: Array) -> Array:
    """log pi(tanh(u)) from the standardised ``eps = (u - mean) / std``, summed over the
    last axis.  ``log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))`` (stable for any u)."""
    gauss = -0.5 * eps * eps - log_std - _HALF_LOG_2PI
    log_det = 2.0 * (_LOG2 - u - jax.nn.softplus(-2.0 * u))
    return jnp.sum(gauss - log_det, axis=-1)


def tanh_gaussian_log_prob(u: Array, mean: Array, log_std: Array) -> Array:
    """log density of ``a = tanh(u)`` where ``u ~ N(mean, exp(log_std)^2)``, evaluated at
    the pre-tanh ``u`` (shape (..., n) -> (...)), with the change-of-variables term
    ``- sum log(1 - tanh(u)^2)``."""
    return _log_prob((u - mean) * jnp.exp(-log_std), u, log_std)


def sample_tanh_gaussian(mean: Array, log_std: Array, key: Array) -> tuple[Array, Array]:
    """Reparameterised ``a = tanh(mean + std * eps)``, ``eps ~ N(0, I)``: returns
    ``(action, log_prob)``; the log-probability uses ``eps`` itself (exact even where
    ``std`` is far below the float32 spacing of ``mean``)."""
    eps = jax.random.normal(key, mean.shape, mean.dtype)
    u = mean + jnp.exp(log_std) * eps
    return jnp.tanh(u), _log_prob(eps, u, log_std)


# --------------------------------------------------------------------------- pure losses


def soft_td_target(reward: Array, discount_mask: Array, gamma: Array, next_q: Array,
                   next_log_prob: Array, alpha: Array) -> Array:
    """``y = r + gamma m (min_i Q'_i(s', a') - alpha log pi(a'|s'))``; ``next_q`` (n, B).
    Rows with ``m = 0`` are ``r`` by selection, so a non-finite Q' there stays out."""
    soft_v = jnp.min(next_q, axis=0) - alpha * next_log_prob
    boot = jnp.where(discount_mask > 0, gamma * discount_mask * soft_v, 0.0)
    return jax.lax.stop_gradient(reward + boot)


def critic_loss_from_q(q: Array, y: Array) -> Array:
    """Sum over critics of the mean squared TD error; ``q`` (n, B), ``y`` (B,)."""
    return jnp.sum(jnp.mean((q - y[None]) ** 2, axis=-1))


def actor_loss_from_q(log_prob: Array, q: Array, alpha: Array) -> Array:
    """``mean(alpha log pi(a|s) - min_i Q_i(s, a))``; ``q`` (n, B) at the sampled a."""
    return jnp.mean(alpha * log_prob - jnp.min(q, axis=0))


def temperature_loss(log_alpha: Array, log_prob: Array, target_entropy: float) -> Array:
    """``mean(-log_alpha * sg(log pi + target_entropy))``: d/d log_alpha =
    ``-mean(log pi) - target_entropy`` = entropy - target, so alpha falls while the
    policy's entropy is above the target and rises below it."""
    return jnp.mean(-log_alpha * jax.lax.stop_gradient(log_prob + target_entropy))


# --------------------------------------------------------------------------- agent


class SAC:
    """Closure over the static spec: the base.py agent protocol."""

    HParams = SACHParams

    def __init__(self, obs_size: int, action_size: int, spec: SACSpec):
        self.obs_size, self.action_size, self.spec = obs_size, action_size, spec
        self.actor_net = TanhGaussianActor(action_size, tuple(spec.hidden))
        self.critic_net = Critics(tuple(spec.hidden), spec.layer_norm, spec.n_critics)
        self.target_entropy = -float(action_size)

    # ---- init
    def init(self, key: Array, hp: SACHParams) -> SACState:
        ka, kc = jax.random.split(key)
        obs = jnp.zeros((1, self.obs_size), jnp.float32)
        act = jnp.zeros((1, self.action_size), jnp.float32)
        actor = dict(self.actor_net.init(ka, obs))
        critic = dict(self.critic_net.init(kc, obs, act))
        log_alpha = jnp.log(jnp.asarray(hp.init_alpha, jnp.float32))
        return SACState(
            actor=actor, critic=critic, target_critic=jax.tree.map(jnp.array, critic),
            log_alpha=log_alpha,
            actor_opt=_adam(hp.actor_lr).init(actor["params"]),
            critic_opt=_adam(hp.critic_lr).init(critic["params"]),
            alpha_opt=_adam(hp.alpha_lr).init(log_alpha),
        )

    # ---- acting
    def sample(self, actor_vars: PyTree, obs: Array, key: Array) -> tuple[Array, Array]:
        mean, log_std = self.actor_net.apply(actor_vars, obs)
        return sample_tanh_gaussian(mean, log_std, key)

    def act(self, state: SACState, obs: Array, key: Array, loop_hp: PyTree,
            ctx: ActContext) -> tuple[Array, Array, Array]:
        """A sample of pi(.|s) (uniform in the loop's warm-up); the loop's eps/noise
        settings do not apply to SAC, ``ctx.noise`` passes through unchanged."""
        action, _ = self.sample(state.actor, obs, key)
        return warmup(action, key, ctx.warm), ctx.noise, jnp.zeros((), jnp.float32)

    def policy(self, params: PyTree, obs: Array) -> Array:
        """The deterministic action ``tanh(mean)``."""
        mean, _ = self.actor_net.apply(params, obs)
        return jnp.tanh(mean)

    @staticmethod
    def eval_params(state: SACState, which: str) -> PyTree:
        """The actor for both ``"online"`` and ``"target"`` (SAC has no target actor)."""
        return state.actor

    def finite(self, state: SACState, info: dict) -> Array:
        return all_finite(info, state.actor, state.critic, state.log_alpha)

    # ---- losses on the agent's networks
    def critic_target(self, state: SACState, batch: Transition, gamma: Array,
                      key: Array) -> Array:
        """The soft TD target with ``a' ~ pi(s')`` from the current actor."""
        next_action, next_log_prob = self.sample(state.actor, batch.next_obs, key)
        next_q = self.critic_net.apply(state.target_critic, batch.next_obs, next_action)
        return soft_td_target(batch.reward, batch.discount_mask, gamma, next_q,
                              next_log_prob, jnp.exp(state.log_alpha))

    def critic_loss(self, critic_params: PyTree, batch: Transition, y: Array):
        """(loss, mean Q of the batch over critics)."""
        q = self.critic_net.apply({"params": critic_params}, batch.obs, batch.action)
        return critic_loss_from_q(q, y), jnp.mean(q)

    def actor_loss(self, actor_params: PyTree, critic_vars: PyTree, log_alpha: Array,
                   obs: Array, key: Array):
        """(loss, log pi(a|s) of the reparameterised sample a ~ pi(s))."""
        action, log_prob = self.sample({"params": actor_params}, obs, key)
        q = self.critic_net.apply(critic_vars, obs, action)
        return actor_loss_from_q(log_prob, q, jnp.exp(log_alpha)), log_prob

    # ---- one update
    def update(self, state: SACState, batch: Transition, hp: SACHParams, sched: Schedule,
               key: Array, step: Array) -> tuple[SACState, dict]:
        """Critic, actor and temperature steps, then the Polyak target update; ``step``
        is unused (no delayed updates)."""
        k_target, k_actor = jax.random.split(key)
        alpha = jnp.exp(state.log_alpha)

        y = self.critic_target(state, batch, sched.gamma, k_target)
        c_params = state.critic["params"]
        (c_loss, q_mean), grads = jax.value_and_grad(self.critic_loss, has_aux=True)(
            c_params, batch, y)
        lr = hp.critic_lr * sched.lr_scale
        upd, critic_opt = _adam(lr).update(grads, _with_lr(state.critic_opt, lr), c_params)
        critic = {**state.critic, "params": optax.apply_updates(c_params, upd)}

        a_params = state.actor["params"]
        (a_loss, log_prob), grads = jax.value_and_grad(self.actor_loss, has_aux=True)(
            a_params, critic, state.log_alpha, batch.obs, k_actor)
        lr = hp.actor_lr * sched.lr_scale
        upd, actor_opt = _adam(lr).update(grads, _with_lr(state.actor_opt, lr), a_params)
        actor = {**state.actor, "params": optax.apply_updates(a_params, upd)}

        grad = jax.grad(temperature_loss)(state.log_alpha, log_prob, self.target_entropy)
        lr = hp.alpha_lr * sched.lr_scale
        upd, alpha_opt = _adam(lr).update(grad, _with_lr(state.alpha_opt, lr), state.log_alpha)
        log_alpha = optax.apply_updates(state.log_alpha, upd)

        state = state.replace(
            actor=actor, critic=critic, log_alpha=log_alpha, actor_opt=actor_opt,
            critic_opt=critic_opt, alpha_opt=alpha_opt,
            target_critic=soft_update(state.target_critic, critic, hp.tau))
        info = {"critic_loss": c_loss, "actor_loss": a_loss, "q": q_mean, "alpha": alpha,
                "entropy": -jnp.mean(log_prob)}
        return state, info


# --------------------------------------------------------------------------- builders

HParams = SACHParams  # the registry's name for the numeric hyperparameter struct


eval_params = SAC.eval_params  # without an agent object (the loop's ``policy_params``)


def spec_from_settings(settings: Mapping) -> SACSpec:
    """The spec from the settings rows ``hidden`` and ``layer_norm``; ``{}``: the defaults."""
    return SACSpec(hidden=tuple(int(h) for h in settings.get("hidden", SACSpec.hidden)),
                   layer_norm=bool(settings.get("layer_norm", False)))


def make(obs_size: int, action_size: int, spec: SACSpec | Mapping) -> SAC:
    """The agent; ``spec`` may also be the settings dict (read by spec_from_settings)."""
    if isinstance(spec, Mapping):
        spec = spec_from_settings(spec)
    return SAC(obs_size, action_size, spec)
