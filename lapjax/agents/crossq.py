"""CrossQ (Bhatt et al., ICLR 2024): SAC without target networks, batch renormalisation
in the critic and one joint critic pass over (s, a) and (s', a').

Critic ``Q_i`` (twins): BatchRenorm(s, a) -> [Dense -> BatchRenorm -> ReLU]* -> Dense.
Its update runs it once, in train mode, over the concatenation of (s, a) and (s', a'),
a' ~ pi(s'), so both halves share one set of batch statistics (those it keeps), then
splits the output: ``y = sg(r + gamma m (min_i Q_i(s', a') - alpha log pi(a'|s')))``,
loss ``sum_i mean (Q_i(s, a) - y)^2``.  The actor (SAC's tanh-Gaussian) minimises
``mean(alpha log pi(a|s) - min_i Q_i(s, a))`` with the critic in eval mode (running
statistics); alpha is tuned towards the entropy -|A|.  The losses are :mod:`.sac`'s.
Actor and temperature update every ``policy_delay`` critic updates; Adam ``b1 = 0.5``
(actor, critic).  BatchRenorm (Ioffe 2017) is plain batch norm for its first
``warmup_steps`` train-mode calls; ``epsilon = 1e-3``, as in sbx and lapjax's DDPG.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from lapjax.agents.base import ActContext, Schedule, Transition, all_finite, warmup
from lapjax.agents.sac import (TanhGaussianActor, actor_loss_from_q, critic_loss_from_q,
                               sample_tanh_gaussian, soft_td_target, temperature_loss)

Array = jax.Array
PyTree = Any


# --------------------------------------------------------------------------- BatchRenorm


class BatchRenorm(nn.Module):
    """Batch renormalisation over all but the last axis (Ioffe 2017, "Batch
    Renormalization").

    Train mode: ``x_hat = (x - mu_B) / sigma_B * r + d`` with ``sigma_B = sqrt(var_B +
    eps)``, ``sigma = sqrt(var + eps)`` from the running statistics, ``r = clip(sigma_B /
    sigma, 1/r_max, r_max)`` and ``d = clip((mu_B - mu) / sigma, -d_max, d_max)`` held
    constant in the gradient (which flows through mu_B and sigma_B).  While the step
    counter is below ``warmup_steps``, ``r = 1`` and ``d = 0`` (batch norm).  Every
    train-mode call (not initialisation) moves the running mean and the (biased) variance
    by ``momentum`` towards the batch's and adds 1 to the counter.  Eval mode
    (``use_running_average``) normalises with the running statistics.  Output
    ``scale * x_hat + bias`` (no bias with ``use_bias = False``)."""

    use_running_average: bool | None = None
    momentum: float = 0.99
    epsilon: float = 1e-3
    r_max: float = 3.0
    d_max: float = 5.0
    warmup_steps: int = 100_000
    use_bias: bool = True

    @nn.compact
    def __call__(self, x, use_running_average: bool | None = None):
        eval_mode = nn.merge_param("use_running_average", self.use_running_average,
                                   use_running_average)
        f = x.shape[-1]
        ra_mean = self.variable("batch_stats", "mean", lambda: jnp.zeros((f,), jnp.float32))
        ra_var = self.variable("batch_stats", "var", lambda: jnp.ones((f,), jnp.float32))
        steps = self.variable("batch_stats", "steps", lambda: jnp.zeros((), jnp.int32))
        scale = self.param("scale", nn.initializers.ones, (f,), jnp.float32)
        bias = (self.param("bias", nn.initializers.zeros, (f,), jnp.float32)
                if self.use_bias else 0.0)

        sigma = jnp.sqrt(ra_var.value + self.epsilon)
        if eval_mode:
            x_hat = (x - ra_mean.value) / sigma
        else:
            axes = tuple(range(x.ndim - 1))
            mu_b = jnp.mean(x, axis=axes)
            var_b = jnp.mean(jnp.square(x - mu_b), axis=axes)
            sigma_b = jnp.sqrt(var_b + self.epsilon)
            r = jnp.clip(sigma_b / sigma, 1.0 / self.r_max, self.r_max)
            d = jnp.clip((mu_b - ra_mean.value) / sigma, -self.d_max, self.d_max)
            renorm = steps.value >= self.warmup_steps
            r = jax.lax.stop_gradient(jnp.where(renorm, r, 1.0))
            d = jax.lax.stop_gradient(jnp.where(renorm, d, 0.0))
            x_hat = (x - mu_b) / sigma_b * r + d
            if not self.is_initializing():
                m = self.momentum
                ra_mean.value = m * ra_mean.value + (1.0 - m) * jax.lax.stop_gradient(mu_b)
                ra_var.value = m * ra_var.value + (1.0 - m) * jax.lax.stop_gradient(var_b)
                steps.value = steps.value + 1
        return x_hat * scale + bias


# --------------------------------------------------------------------------- networks


@dataclass(frozen=True)
class CrossQSpec:
    """Static (structural) choices of the agent; hashable, not traced."""

    hidden: tuple[int, ...] = (256, 256)
    policy_delay: int = 3
    renorm_warmup: int = 100_000
    bn_momentum: float = 0.99
    n_critics: int = 2
    adam_b1: float = 0.5


class Critic(nn.Module):
    """Q(s, a): BatchRenorm on the (s, a) input and after every hidden Dense (pre-ReLU).
    Neither the input BatchRenorm nor the hidden Dense layers have a bias: the next
    BatchRenorm removes a per-feature shift from the gradient (d is a constant) while,
    after its warm-up, the shift still moves the output through d."""

    hidden: tuple[int, ...]
    momentum: float
    warmup_steps: int

    @nn.compact
    def __call__(self, obs, action, train: bool = False):
        brn = lambda **kw: BatchRenorm(use_running_average=not train,  # noqa: E731
                                       momentum=self.momentum,
                                       warmup_steps=self.warmup_steps, **kw)
        x = brn(use_bias=False)(jnp.concatenate([obs, action], axis=-1))
        for h in self.hidden:
            x = nn.relu(brn()(nn.Dense(h, use_bias=False)(x)))
        return nn.Dense(1)(x)[..., 0]


class Critics(nn.Module):
    """``n`` independent critics (own weights and statistics); output (n, batch)."""

    spec: CrossQSpec

    @nn.compact
    def __call__(self, obs, action, train: bool = False):
        vm = nn.vmap(
            Critic,
            variable_axes={"params": 0, "batch_stats": 0},
            split_rngs={"params": True},
            in_axes=None,
            out_axes=0,
            axis_size=self.spec.n_critics,
        )
        return vm(self.spec.hidden, self.spec.bn_momentum, self.spec.renorm_warmup,
                  name="q")(obs, action, train)


# --------------------------------------------------------------------------- state


@struct.dataclass
class CrossQHParams:
    """Numeric hyperparameters (array leaves; vmappable).  The TD target uses the
    schedule's ``gamma``; ``gamma`` here is the settings row it starts from."""

    actor_lr: Array
    critic_lr: Array
    alpha_lr: Array
    gamma: Array
    init_alpha: Array


@struct.dataclass
class CrossQState:
    actor: PyTree  # {"params": ...}
    critic: PyTree  # {"params": ..., "batch_stats": ...}
    log_alpha: Array  # () log temperature
    actor_opt: PyTree
    critic_opt: PyTree
    alpha_opt: PyTree


def _adam(lr, b1: float) -> optax.GradientTransformation:
    """Adam whose learning rate is a traced leaf of its state (inject_hyperparams)."""
    return optax.inject_hyperparams(optax.adam, static_args=("b1",))(learning_rate=lr, b1=b1)


def _with_lr(opt_state, lr: Array):
    """The optimiser state with its injected learning rate set to ``lr``."""
    hyper = dict(opt_state.hyperparams)
    hyper["learning_rate"] = jnp.asarray(lr, hyper["learning_rate"].dtype)
    return opt_state._replace(hyperparams=hyper)


_ALPHA_B1 = 0.9  # the temperature's Adam keeps the default b1, as sbx's CrossQ does


class CrossQ:
    """Closure over the static spec: init, act, losses and one update step."""

    def __init__(self, obs_size: int, action_size: int, spec: CrossQSpec):
        self.obs_size, self.action_size, self.spec = obs_size, action_size, spec
        self.actor_net = TanhGaussianActor(action_size, tuple(spec.hidden))
        self.critic_net = Critics(spec)
        self.target_entropy = -float(action_size)

    # ---- init
    def init(self, key: Array, hp: CrossQHParams) -> CrossQState:
        ka, kc = jax.random.split(key)
        obs = jnp.zeros((1, self.obs_size), jnp.float32)
        act = jnp.zeros((1, self.action_size), jnp.float32)
        actor = dict(self.actor_net.init(ka, obs))
        critic = dict(self.critic_net.init(kc, obs, act))
        log_alpha = jnp.log(jnp.asarray(hp.init_alpha, jnp.float32))
        b1 = self.spec.adam_b1
        return CrossQState(
            actor=actor, critic=critic, log_alpha=log_alpha,
            actor_opt=_adam(hp.actor_lr, b1).init(actor["params"]),
            critic_opt=_adam(hp.critic_lr, b1).init(critic["params"]),
            alpha_opt=_adam(hp.alpha_lr, _ALPHA_B1).init(log_alpha),
        )

    # ---- acting
    def sample(self, actor_vars: PyTree, obs: Array, key: Array) -> tuple[Array, Array]:
        """``a ~ pi(.|s)`` in (-1, 1) and its log-probability (tanh-corrected)."""
        mean, log_std = self.actor_net.apply(actor_vars, obs)
        return sample_tanh_gaussian(mean, log_std, key)

    def act(self, state: CrossQState, obs: Array, key: Array, loop_hp: PyTree,
            ctx: ActContext):
        """A sample of pi(.|s) (uniform in the loop's warm-up); no exploration state."""
        action, _ = self.sample(state.actor, obs, key)
        return warmup(action, key, ctx.warm), ctx.noise, jnp.zeros((), jnp.float32)

    def policy(self, actor_vars: PyTree, obs: Array) -> Array:
        """The deterministic action tanh(mean)."""
        mean, _ = self.actor_net.apply(actor_vars, obs)
        return jnp.tanh(mean)

    def eval_params(self, state: CrossQState, which: str) -> PyTree:
        """The actor (no target networks: ``"target"`` is the online actor too)."""
        return state.actor

    def finite(self, state: CrossQState, info: dict) -> Array:
        return all_finite(info, state.actor, state.critic, state.log_alpha)

    # ---- critic
    def joint_q(self, critic_vars: PyTree, obs, action, next_obs, next_action):
        """One train-mode pass over the concatenated (s, a) and (s', a'): returns
        ``(Q(s, a), Q(s', a'), new batch_stats collection)``, each Q of shape (n, B)."""
        q, updates = self.critic_net.apply(
            critic_vars, jnp.concatenate([obs, next_obs], axis=0),
            jnp.concatenate([action, next_action], axis=0), train=True,
            mutable=["batch_stats"])
        b = obs.shape[0]
        return q[:, :b], q[:, b:], dict(updates)

    def critic_loss(self, critic_params, critic_rest, batch: Transition, next_action,
                    next_log_prob, alpha, gamma):
        """``sum_i mean (Q_i(s, a) - y)^2``, y from the same pass (stopped gradient)."""
        q, q_next, updates = self.joint_q({"params": critic_params, **critic_rest},
                                          batch.obs, batch.action, batch.next_obs,
                                          next_action)
        # a terminal row (mask 0) selects r: a non-finite soft value there stays out
        y = soft_td_target(batch.reward, batch.discount_mask, gamma, q_next, next_log_prob,
                           alpha)
        loss = critic_loss_from_q(q, y)
        return loss, (updates, jnp.mean(q))

    def update_critic(self, state: CrossQState, batch: Transition, lr, gamma, key):
        next_action, next_log_prob = self.sample(state.actor, batch.next_obs, key)
        alpha = jnp.exp(state.log_alpha)
        params = state.critic["params"]
        rest = {k: v for k, v in state.critic.items() if k != "params"}
        (loss, (bn, q_mean)), grads = jax.value_and_grad(self.critic_loss, has_aux=True)(
            params, rest, batch, jax.lax.stop_gradient(next_action),
            jax.lax.stop_gradient(next_log_prob), alpha, gamma)
        opt = _adam(lr, self.spec.adam_b1)
        updates, opt_state = opt.update(grads, _with_lr(state.critic_opt, lr), params)
        critic = {**state.critic, **bn, "params": optax.apply_updates(params, updates)}
        return (state.replace(critic=critic, critic_opt=opt_state),
                {"critic_loss": loss, "q": q_mean, "alpha": alpha})

    # ---- actor and temperature
    def actor_loss(self, actor_params, critic_vars, obs, alpha, key):
        """``mean(alpha * log pi(a|s) - min_i Q_i(s, a))``, a reparameterised, the
        critic in eval mode; aux: log pi(a|s) of the sample (the temperature's input)."""
        action, log_prob = self.sample({"params": actor_params}, obs, key)
        q = self.critic_net.apply(critic_vars, obs, action, train=False)
        return actor_loss_from_q(log_prob, q, alpha), log_prob

    def update_actor(self, state: CrossQState, batch: Transition, actor_lr, alpha_lr, key):
        params = state.actor["params"]
        alpha = jnp.exp(state.log_alpha)
        (loss, log_prob), grads = jax.value_and_grad(self.actor_loss, has_aux=True)(
            params, state.critic, batch.obs, alpha, key)
        opt = _adam(actor_lr, self.spec.adam_b1)
        updates, actor_opt = opt.update(grads, _with_lr(state.actor_opt, actor_lr), params)
        actor = {**state.actor, "params": optax.apply_updates(params, updates)}

        a_grad = jax.grad(temperature_loss)(state.log_alpha, log_prob, self.target_entropy)
        a_opt = _adam(alpha_lr, _ALPHA_B1)
        a_upd, alpha_opt = a_opt.update(a_grad, _with_lr(state.alpha_opt, alpha_lr),
                                        state.log_alpha)
        log_alpha = optax.apply_updates(state.log_alpha, a_upd)
        return state.replace(actor=actor, actor_opt=actor_opt, log_alpha=log_alpha,
                             alpha_opt=alpha_opt), loss

    # ---- one update
    def update(self, state: CrossQState, batch: Transition, hp: CrossQHParams,
               sched: Schedule, key: Array, step: Array):
        """One critic update; the actor and temperature too when ``step`` is a multiple
        of ``policy_delay`` (``step`` unbatched, so ``lax.cond`` skips the work)."""
        kc, ka = jax.random.split(key)
        scale = sched.lr_scale
        state, info = self.update_critic(state, batch, hp.critic_lr * scale, sched.gamma, kc)

        def actor_step(s):
            return self.update_actor(s, batch, hp.actor_lr * scale, hp.alpha_lr * scale, ka)

        def skip(s):
            return s, jnp.zeros((), jnp.float32)

        if self.spec.policy_delay == 1:
            state, actor_loss = actor_step(state)
        else:
            state, actor_loss = jax.lax.cond(step % self.spec.policy_delay == 0,
                                             actor_step, skip, state)
        return state, {**info, "actor_loss": actor_loss}


HParams = CrossQHParams  # the registry's name for the struct


def spec_from_settings(settings: Mapping) -> CrossQSpec:
    """The spec from the settings rows ``hidden``, ``policy_delay`` and
    ``crossq_renorm_warmup``."""
    return CrossQSpec(hidden=tuple(int(h) for h in settings.get("hidden", (256, 256))),
                      policy_delay=int(settings.get("policy_delay", 3)),
                      renorm_warmup=int(settings.get("crossq_renorm_warmup", 100_000)))


def eval_params(state: CrossQState, which: str) -> PyTree:
    """:meth:`CrossQ.eval_params` without an agent object (the loop's ``policy_params``)."""
    return state.actor


def make(obs_size: int, action_size: int, spec: CrossQSpec | Mapping) -> CrossQ:
    """The agent; ``spec`` may also be the settings dict (read by spec_from_settings)."""
    if isinstance(spec, Mapping):
        spec = spec_from_settings(spec)
    return CrossQ(obs_size, action_size, spec)
