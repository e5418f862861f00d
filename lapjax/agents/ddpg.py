"""DDPG (paper 4.2) with a TD3 switch: networks, losses, one update step.

Actor mu(s), critic Q(s, a), target networks mu', Q' with soft updates, the critic
regressed on ``y = r + gamma * m * Q'(s', mu'(s'))`` (``m = 0`` on true termination, else
1: a step-limit end is not a terminal state), the actor by the deterministic policy
gradient.  TD3 (Fujimoto et al. 2018) is a switch (``NetworkSpec.td3``): twin critics,
target-policy smoothing and a delayed actor update every ``policy_delay`` critic updates.
Network options follow the paper (hidden sizes, where the action enters Q, ``init``,
``batch_norm``, L1/L2 weight decay on Q); ``layer_norm`` on the critics is lapjax's own.
Each option, the batch-norm modes and the weight-decay convention: docs/MODEL.md,
"Networks and losses in detail".

Everything here is a pure function of pytrees; numeric hyperparameters arrive as array
leaves (``UpdateHParams``) so a batch of them can be vmapped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from lapjax.agents.base import (  # noqa: F401  (re-exported: tests and old imports)
    ActContext, Schedule, Transition, all_finite, cosine_scale, linear_scale, warmup)

Array = jax.Array
PyTree = Any


# --------------------------------------------------------------------------- networks


@dataclass(frozen=True)
class NetworkSpec:
    """Static (structural) choices of the agent; hashable, not traced."""

    hidden: tuple[int, ...] = (900, 900, 60)
    action_layer: int = 2
    batch_norm: bool = True
    init: str = "paper"  # "paper" | "lecun"
    td3: bool = False
    policy_delay: int = 1  # TD3: actor/target update every `policy_delay` critic updates
    bn_momentum: float = 0.99
    layer_norm: bool = False  # LayerNorm after every critic hidden layer (before ReLU)
    # actor-loss smoothness terms (CAPS, Mysore et al. 2021), weights in UpdateHParams;
    # static so that a learner without them compiles exactly the program it always had
    action_smoothing: bool = False

    def __post_init__(self):
        # validated at the boundary (lapjax.train.settings); these name the settings row
        assert self.init in ("paper", "lecun"), "settings row init"
        assert 0 <= self.action_layer <= len(self.hidden), "settings row action_layer"
        assert self.policy_delay >= 1, "settings row policy_delay"
        assert not (self.action_smoothing and self.batch_norm), \
            "settings row action_smoothing (needs batch_norm = false)"

    @property
    def n_critics(self) -> int:
        return 2 if self.td3 else 1


def _uniform(limit: float):
    def init(key, shape, dtype=jnp.float32):
        return jax.random.uniform(key, shape, dtype, -limit, limit)

    return init


class _Dense(nn.Module):
    """Dense layer with the paper's uniform +-sqrt(6/(in+out)) init of W and b."""

    features: int
    init: str = "paper"
    final: bool = False

    @nn.compact
    def __call__(self, x):
        fan_in = x.shape[-1]
        if self.init == "paper":
            lim = math.sqrt(6.0 / (fan_in + self.features))
            k_init, b_init = _uniform(lim), _uniform(lim)
        elif self.final:
            k_init, b_init = _uniform(3e-3), _uniform(3e-3)
        else:
            k_init, b_init = nn.initializers.lecun_normal(), nn.initializers.zeros
        kernel = self.param("kernel", k_init, (fan_in, self.features), jnp.float32)
        bias = self.param("bias", b_init, (self.features,), jnp.float32)
        return x @ kernel + bias


class Actor(nn.Module):
    """mu(s): BN(state) -> [Dense -> BN -> ReLU]* -> Dense -> tanh."""

    action_size: int
    spec: NetworkSpec

    @nn.compact
    def __call__(self, obs, train: bool = False):
        bn = lambda: nn.BatchNorm(  # noqa: E731
            use_running_average=not train, momentum=self.spec.bn_momentum, epsilon=1e-3
        )
        x = obs
        if self.spec.batch_norm:
            x = bn()(x)
        for h in self.spec.hidden:
            x = _Dense(h, self.spec.init)(x)
            if self.spec.batch_norm:
                x = bn()(x)
            x = nn.relu(x)
        x = _Dense(self.action_size, self.spec.init, final=True)(x)
        return jnp.tanh(x)


class Critic(nn.Module):
    """Q(s, a); the action joins at hidden layer ``spec.action_layer``."""

    spec: NetworkSpec

    @nn.compact
    def __call__(self, obs, action, train: bool = False):
        bn = lambda: nn.BatchNorm(  # noqa: E731
            use_running_average=not train, momentum=self.spec.bn_momentum, epsilon=1e-3
        )
        x = obs
        if self.spec.batch_norm:
            x = bn()(x)
        for i, h in enumerate(self.spec.hidden):
            if i == self.spec.action_layer:
                x = jnp.concatenate([x, action], axis=-1)
            x = _Dense(h, self.spec.init)(x)
            if self.spec.batch_norm and i < self.spec.action_layer:
                x = bn()(x)
            if self.spec.layer_norm:
                x = nn.LayerNorm()(x)
            x = nn.relu(x)
        if self.spec.action_layer == len(self.spec.hidden):
            x = jnp.concatenate([x, action], axis=-1)
        return _Dense(1, self.spec.init, final=True)(x)[..., 0]


class Critics(nn.Module):
    """``n`` independent critics (TD3 twins); output shape (n, batch)."""

    spec: NetworkSpec
    n: int

    @nn.compact
    def __call__(self, obs, action, train: bool = False):
        vm = nn.vmap(
            Critic,
            variable_axes={"params": 0, "batch_stats": 0},
            split_rngs={"params": True},
            in_axes=None,
            out_axes=0,
            axis_size=self.n,
        )
        return vm(self.spec, name="q")(obs, action, train)


# --------------------------------------------------------------------------- state


@struct.dataclass
class UpdateHParams:
    """Numeric hyperparameters of the update (array leaves; vmappable)."""

    actor_lr: Array
    critic_lr: Array
    tau: Array
    gamma: Array
    critic_l1: Array
    critic_l2: Array
    actor_l2: Array
    target_noise: Array  # TD3 target-policy smoothing std
    target_noise_clip: Array
    smooth_temporal: Array  # weight of mean |mu(s) - mu(s')|^2 (action_smoothing only)
    smooth_spatial: Array  # weight of mean |mu(s) - mu(s + sigma * N(0, I))|^2
    smooth_sigma: Array  # std of that observation perturbation


@struct.dataclass
class AgentState:
    """Everything the learner owns (all array leaves)."""

    actor: PyTree  # {"params": ..., "batch_stats": ...?}
    critic: PyTree
    target_actor: PyTree
    target_critic: PyTree
    actor_opt: PyTree
    critic_opt: PyTree


def _adam(lr) -> optax.GradientTransformation:
    """Adam whose learning rate is a traced leaf of its state (optax inject_hyperparams)."""
    return optax.inject_hyperparams(optax.adam)(learning_rate=lr)


def _with_lr(opt_state, lr: Array):
    """The optimiser state with its injected learning rate set to ``lr``.

    ``UpdateHParams`` is the source of truth for the learning rate at every update, so
    a schedule (``lapjax.train.program`` scales ``actor_lr``/``critic_lr`` by the run's
    progress) or a changed setting on resume takes effect without touching the state's
    structure."""
    hyper = dict(opt_state.hyperparams)
    hyper["learning_rate"] = jnp.asarray(lr, hyper["learning_rate"].dtype)
    return opt_state._replace(hyperparams=hyper)


class DDPG:
    """Closure over the static spec: init, act, losses and one update step."""

    def __init__(self, obs_size: int, action_size: int, spec: NetworkSpec):
        self.obs_size, self.action_size, self.spec = obs_size, action_size, spec
        self.actor_net = Actor(action_size, spec)
        self.critic_net = Critics(spec, spec.n_critics)

    # ---- init
    def init(self, key: Array, hp: UpdateHParams) -> AgentState:
        ka, kc = jax.random.split(key)
        obs = jnp.zeros((1, self.obs_size), jnp.float32)
        act = jnp.zeros((1, self.action_size), jnp.float32)
        actor = dict(self.actor_net.init(ka, obs))
        critic = dict(self.critic_net.init(kc, obs, act))
        return AgentState(
            actor=actor,
            critic=critic,
            target_actor=jax.tree.map(jnp.array, actor),
            target_critic=jax.tree.map(jnp.array, critic),
            actor_opt=_adam(hp.actor_lr).init(actor["params"]),
            critic_opt=_adam(hp.critic_lr).init(critic["params"]),
        )

    # ---- acting (eval-mode BN)
    def policy(self, actor_vars: PyTree, obs: Array) -> Array:
        """Deterministic action mu(s) in [-1, 1]; BN in eval mode."""
        return self.actor_net.apply(actor_vars, obs, train=False)

    def _q_eval(self, critic_vars, obs, action):
        return self.critic_net.apply(critic_vars, obs, action, train=False)

    # ---- critic
    def critic_target(self, state: AgentState, batch: Transition, hp: UpdateHParams,
                      key: Array) -> Array:
        """y = r + gamma * m * Q'(s', mu'(s')) (TD3: smoothed action, min of twins)."""
        next_action = self.policy(state.target_actor, batch.next_obs)
        if self.spec.td3:
            noise = jax.random.normal(key, next_action.shape) * hp.target_noise
            noise = jnp.clip(noise, -hp.target_noise_clip, hp.target_noise_clip)
            next_action = jnp.clip(next_action + noise, -1.0, 1.0)
        q_next = self._q_eval(state.target_critic, batch.next_obs, next_action)
        q_next = jnp.min(q_next, axis=0)
        # a terminal row (mask 0) does not bootstrap even if Q' is not finite there: the
        # select is on Q', so the arithmetic (and its bits) is that of the plain product
        y = batch.reward + hp.gamma * batch.discount_mask * jnp.where(
            batch.discount_mask > 0, q_next, 0.0)
        return jax.lax.stop_gradient(y)

    def critic_loss(self, critic_params, critic_rest, batch: Transition, y: Array,
                    hp: UpdateHParams):
        """Mean squared TD error (summed over twins) + L1/L2 on the critic kernels."""
        variables = {"params": critic_params, **critic_rest}
        if self.spec.batch_norm:
            q, updates = self.critic_net.apply(
                variables, batch.obs, batch.action, train=True, mutable=["batch_stats"]
            )
        else:
            q, updates = self.critic_net.apply(variables, batch.obs, batch.action), {}
        td = jnp.sum(jnp.mean((q - y[None]) ** 2, axis=-1))
        kernels = [
            leaf for path, leaf in jax.tree_util.tree_leaves_with_path(critic_params)
            if getattr(path[-1], "key", None) == "kernel"
        ]
        l1 = sum(jnp.sum(jnp.abs(k)) for k in kernels)
        l2 = sum(jnp.sum(k * k) for k in kernels)
        loss = td + hp.critic_l1 * l1 + hp.critic_l2 * l2
        return loss, (dict(updates), td, jnp.mean(q))

    # ---- actor
    def actor_loss(self, actor_params, actor_rest, critic_vars, obs: Array,
                   hp: UpdateHParams, next_obs: Array | None = None, key: Array | None = None):
        """-mean Q_1(s, mu(s)) (deterministic policy gradient) + optional L2 on the actor.

        With ``spec.action_smoothing`` two smoothness penalties are added (CAPS, Mysore et
        al. 2021, "Regularizing action policies for smooth control"): temporal,
        ``smooth_temporal * mean |mu(s) - mu(s')|^2`` over the batch's transitions, and
        spatial, ``smooth_spatial * mean |mu(s) - mu(s~)|^2`` with ``s~ = s + smooth_sigma
        * N(0, I)`` drawn from ``key``.  They target the failure measured on this task: a
        deterministic policy that alternates +a, -a, +a ... between two poses a few
        millimetres either side of the goal and never completes.
        """
        variables = {"params": actor_params, **actor_rest}
        if self.spec.batch_norm:
            action, updates = self.actor_net.apply(
                variables, obs, train=True, mutable=["batch_stats"]
            )
        else:
            action, updates = self.actor_net.apply(variables, obs), {}
        q = self._q_eval(critic_vars, obs, action)[0]
        kernels = [
            leaf for path, leaf in jax.tree_util.tree_leaves_with_path(actor_params)
            if getattr(path[-1], "key", None) == "kernel"
        ]
        l2 = sum(jnp.sum(k * k) for k in kernels)
        loss = -jnp.mean(q) + hp.actor_l2 * l2
        if self.spec.action_smoothing:  # static: without it the program is unchanged
            act = lambda o: self.actor_net.apply(variables, o)  # noqa: E731
            near = obs + hp.smooth_sigma * jax.random.normal(key, obs.shape, obs.dtype)
            loss = loss + (hp.smooth_temporal * jnp.mean(jnp.sum((action - act(next_obs)) ** 2, -1))
                           + hp.smooth_spatial * jnp.mean(jnp.sum((action - act(near)) ** 2, -1)))
        return loss, dict(updates)

    # ---- update pieces
    def update_critic(self, state: AgentState, batch: Transition, hp: UpdateHParams,
                      key: Array):
        y = self.critic_target(state, batch, hp, key)
        params = state.critic["params"]
        rest = {k: v for k, v in state.critic.items() if k != "params"}
        grads, (bn_updates, td, q_mean) = jax.grad(self.critic_loss, has_aux=True)(
            params, rest, batch, y, hp
        )
        opt_state = _with_lr(state.critic_opt, hp.critic_lr)
        updates, opt = _adam(hp.critic_lr).update(grads, opt_state, params)
        critic = {**state.critic, **bn_updates, "params": optax.apply_updates(params, updates)}
        return state.replace(critic=critic, critic_opt=opt), {"critic_loss": td, "q": q_mean}

    def update_actor(self, state: AgentState, batch: Transition, hp: UpdateHParams,
                     key: Array | None = None):
        params = state.actor["params"]
        rest = {k: v for k, v in state.actor.items() if k != "params"}
        (loss, bn_updates), grads = jax.value_and_grad(self.actor_loss, has_aux=True)(
            params, rest, state.critic, batch.obs, hp, batch.next_obs, key
        )
        opt_state = _with_lr(state.actor_opt, hp.actor_lr)
        updates, opt = _adam(hp.actor_lr).update(grads, opt_state, params)
        actor = {**state.actor, **bn_updates, "params": optax.apply_updates(params, updates)}
        return state.replace(actor=actor, actor_opt=opt), loss

    def update_targets(self, state: AgentState, hp: UpdateHParams) -> AgentState:
        return state.replace(
            target_actor=soft_update(state.target_actor, state.actor, hp.tau),
            target_critic=soft_update(state.target_critic, state.critic, hp.tau),
        )

    def update(self, state: AgentState, batch: Transition, hp: UpdateHParams, key: Array,
               do_actor: bool | Array = True):
        """One critic update, then (if ``do_actor``) actor + soft target update.

        ``do_actor`` may be a Python bool or an *unbatched* traced bool (TD3 delay); it
        is applied with ``lax.cond`` so a skipped actor update costs nothing.
        """
        state, info = self.update_critic(state, batch, hp, key)

        # the actor's own key (used only by action_smoothing); the critic's stays ``key``
        actor_key = jax.random.fold_in(key, 1) if self.spec.action_smoothing else None

        def actor_and_targets(s):
            s, actor_loss = self.update_actor(s, batch, hp, actor_key)
            return self.update_targets(s, hp), actor_loss

        def skip(s):
            return s, jnp.zeros((), jnp.float32)

        if isinstance(do_actor, bool):
            state, actor_loss = actor_and_targets(state) if do_actor else skip(state)
        else:
            state, actor_loss = jax.lax.cond(do_actor, actor_and_targets, skip, state)
        return state, {**info, "actor_loss": actor_loss}


def soft_update(target: PyTree, online: PyTree, tau: Array) -> PyTree:
    """theta' <- tau * theta + (1 - tau) * theta' (leafwise; BN statistics included)."""
    return jax.tree.map(lambda t, o: tau * o + (1.0 - tau) * t, target, online)


def linear_epsilon(episode: Array, eps_start: Array, eps_end: Array,
                   decay_episodes: Array) -> Array:
    """epsilon annealed linearly from eps_start to eps_end over the first
    ``decay_episodes`` episodes, then held (paper: 1 -> 0.1 over 100 episodes)."""
    frac = jnp.clip(episode / jnp.maximum(decay_episodes, 1e-9), 0.0, 1.0)
    return eps_start + frac * (eps_end - eps_start)


def explore(action: Array, key: Array, kind: str, eps: Array, noise_std: Array,
            noise: Array | None = None) -> Array:
    """Behaviour action from the deterministic one.

    ``kind="eps"``: with probability eps a uniform action in [-1, 1]^n (paper's
    epsilon-greedy), else mu(s).  ``kind="gaussian"``: clip(mu(s) + noise_std * N(0, 1)).
    ``kind="ou"``: clip(mu(s) + noise_std * noise) with ``noise`` the unit-variance
    temporally correlated process of :func:`ou_step` (required for this kind).
    ``action`` has shape (batch, n).
    """
    if kind == "eps":
        k1, k2 = jax.random.split(key)
        rand = jax.random.uniform(k1, action.shape, minval=-1.0, maxval=1.0)
        take = jax.random.uniform(k2, action.shape[:-1] + (1,)) < eps
        return jnp.where(take, rand, action)
    if kind == "gaussian":
        return jnp.clip(action + noise_std * jax.random.normal(key, action.shape), -1.0, 1.0)
    if kind == "ou":
        if noise is None:
            raise ValueError("exploration 'ou' needs the noise process state")
        return jnp.clip(action + noise_std * noise, -1.0, 1.0)
    raise ValueError(f"exploration: got {kind!r}, allowed 'eps', 'gaussian' or 'ou'")


def ou_step(noise: Array, key: Array, theta: Array) -> Array:
    """One step of unit-variance Ornstein-Uhlenbeck (AR(1)) exploration noise.

    ``x' = (1 - theta) x + sqrt(1 - (1 - theta)^2) eps``, eps ~ N(0, 1): if x ~ N(0, 1)
    then x' ~ N(0, 1) (stationary), and corr(x_t, x_{t+k}) = (1 - theta)^k, i.e. a
    correlation time of about 1 / theta steps.  ``theta = 1`` is white Gaussian noise.
    DDPG's original exploration (Lillicrap et al. 2016, theta = 0.15); the std is
    ``noise_std`` in :func:`explore`, so it keeps its meaning across kinds.
    """
    a = 1.0 - theta
    return a * noise + jnp.sqrt(jnp.maximum(1.0 - a * a, 0.0)) * jax.random.normal(key, noise.shape)


# --------------------------------------------------------------------------- the agent


@dataclass(frozen=True)
class DDPGSpec:
    """The DDPG/TD3 agent's static choices: its networks and its behaviour noise."""

    network: NetworkSpec = NetworkSpec()
    exploration: str = "eps"  # "eps" | "gaussian" | "ou"

    @property
    def hidden(self) -> tuple[int, ...]:
        return self.network.hidden


class DDPGAgent:
    """DDPG/TD3 behind the agent protocol (:mod:`lapjax.agents.base`): the actor's
    action with eps-greedy, Gaussian or OU noise, and :meth:`DDPG.update` with the TD3
    policy delay taken from the update counter."""

    HParams = UpdateHParams

    def __init__(self, obs_size: int, action_size: int, spec: DDPGSpec):
        self.spec, self.core = spec, DDPG(obs_size, action_size, spec.network)
        self.uses_noise = spec.exploration == "ou"  # per-env noise state, redrawn at reset

    def init(self, key: Array, hp: UpdateHParams) -> AgentState:
        return self.core.init(key, hp)

    def act(self, state: AgentState, obs: Array, key: Array, loop_hp, ctx: ActContext):
        mu = self.core.policy(state.actor, obs)
        eps = linear_epsilon(ctx.episodes.astype(jnp.float32), loop_hp.eps_start,
                             loop_hp.eps_end, loop_hp.eps_decay_episodes)
        noise_std = loop_hp.noise_std * linear_scale(ctx.progress, loop_hp.noise_final)
        noise = ctx.noise
        if self.spec.exploration == "ou":
            key, k_ou = jax.random.split(key)
            noise = ou_step(noise, k_ou, loop_hp.ou_theta)
        action = explore(mu, key, self.spec.exploration, eps, noise_std, noise)
        return warmup(action, key, ctx.warm), noise, eps

    def update(self, state: AgentState, batch: Transition, hp: UpdateHParams,
               sched: Schedule, key: Array, step: Array):
        upd = hp.replace(actor_lr=hp.actor_lr * sched.lr_scale,
                         critic_lr=hp.critic_lr * sched.lr_scale, gamma=sched.gamma)
        delay = self.spec.network.policy_delay
        do_actor = True if delay == 1 else (step % delay) == 0
        return self.core.update(state, batch, upd, key, do_actor)

    def policy(self, params: PyTree, obs: Array) -> Array:
        return self.core.policy(params, obs)

    @staticmethod
    def eval_params(state: AgentState, which: str) -> PyTree:
        """The online actor, or its Polyak-averaged target copy (``"target"``)."""
        return state.target_actor if which == "target" else state.actor

    def finite(self, state: AgentState, info: dict) -> Array:
        return all_finite(info, state.actor, state.critic)


def make(obs_size: int, action_size: int, spec: DDPGSpec) -> DDPGAgent:
    return DDPGAgent(obs_size, action_size, spec)


HParams = UpdateHParams
eval_params = DDPGAgent.eval_params
_NETWORK_KEYS = ("hidden", "action_layer", "batch_norm", "init", "td3", "policy_delay",
                 "layer_norm", "action_smoothing")


def spec_from_settings(settings: dict) -> DDPGSpec:
    """The spec of a resolved setting (``lapjax.train.settings.resolved``); ``{}``: the
    defaults.  ``agent = td3`` is DDPG with ``td3`` on."""
    net = {k: settings[k] for k in _NETWORK_KEYS if k in settings}
    if settings.get("agent") == "td3":
        net["td3"] = True
    if "hidden" in net:
        net["hidden"] = tuple(net["hidden"])
    return DDPGSpec(NetworkSpec(**net), settings.get("exploration", "eps"))
