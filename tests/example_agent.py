"""A minimal agent for the protocol (tests only): DDPG without a target actor.

The whole of what an agent module provides: ``HParams``, ``spec_from_settings``,
``make``, ``eval_params`` and the five methods of :class:`lapjax.agents.base.Agent`.
"""

from dataclasses import dataclass

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from lapjax.agents.base import all_finite, warmup


@struct.dataclass
class HParams:
    actor_lr: jax.Array
    critic_lr: jax.Array
    tau: jax.Array
    gamma: jax.Array


@dataclass(frozen=True)
class Spec:
    hidden: int = 64


class _MLP(nn.Module):
    out: int
    hidden: int

    @nn.compact
    def __call__(self, x):
        for _ in range(2):
            x = nn.relu(nn.Dense(self.hidden)(x))
        return nn.Dense(self.out)(x)


def _adam_step(params, opt, grads, lr):
    """Adam with a traced learning rate: optax's unit-rate step (the descent direction)
    scaled by ``lr``."""
    updates, opt = optax.adam(1.0).update(grads, opt, params)
    return jax.tree.map(lambda p, u: p + lr * u, params, updates), opt


class Agent:
    def __init__(self, obs_size, action_size, spec):
        self.obs, self.act_n = obs_size, action_size
        self.pi, self.q = _MLP(action_size, spec.hidden), _MLP(1, spec.hidden)

    def init(self, key, hp):
        ka, kq = jax.random.split(key)
        pi = self.pi.init(ka, jnp.zeros((1, self.obs)))
        q = self.q.init(kq, jnp.zeros((1, self.obs + self.act_n)))
        return {"pi": pi, "q": q, "q_targ": q, "pi_opt": optax.adam(1.0).init(pi),
                "q_opt": optax.adam(1.0).init(q)}

    def policy(self, params, obs):
        return jnp.tanh(self.pi.apply(params, obs))

    def act(self, state, obs, key, loop_hp, ctx):
        noise = loop_hp.noise_std * jax.random.normal(key, (obs.shape[0], self.act_n))
        a = self.policy(state["pi"], obs) + noise
        return warmup(jnp.clip(a, -1.0, 1.0), key, ctx.warm), ctx.noise, jnp.float32(0.0)

    def _qv(self, q, obs, a):
        return self.q.apply(q, jnp.concatenate([obs, a], -1))[..., 0]

    def update(self, s, b, hp, sched, key, step):
        nxt = self._qv(s["q_targ"], b.next_obs, self.policy(s["pi"], b.next_obs))
        boot = jnp.where(b.discount_mask > 0, sched.gamma * b.discount_mask * nxt, 0.0)
        y = jax.lax.stop_gradient(b.reward + boot)
        q_loss, g = jax.value_and_grad(
            lambda q: jnp.mean((self._qv(q, b.obs, b.action) - y) ** 2))(s["q"])
        q, q_opt = _adam_step(s["q"], s["q_opt"], g, hp.critic_lr * sched.lr_scale)
        pi_loss, g = jax.value_and_grad(
            lambda p: -jnp.mean(self._qv(q, b.obs, self.policy(p, b.obs))))(s["pi"])
        pi, pi_opt = _adam_step(s["pi"], s["pi_opt"], g, hp.actor_lr * sched.lr_scale)
        q_targ = jax.tree.map(lambda t, o: (1 - hp.tau) * t + hp.tau * o, s["q_targ"], q)
        return ({"pi": pi, "q": q, "q_targ": q_targ, "pi_opt": pi_opt, "q_opt": q_opt},
                {"critic_loss": q_loss, "actor_loss": pi_loss, "q": jnp.mean(y)})

    def finite(self, state, info):
        return all_finite(info, state["pi"], state["q"])


def eval_params(state, which):
    return state["pi"]


def spec_from_settings(settings):
    return Spec()


def make(obs_size, action_size, spec):
    return Agent(obs_size, action_size, spec)
