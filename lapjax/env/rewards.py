"""Reward functions by name (paper 4.3): pure ``fn(params, prev, nxt, success, terminated)``.

``prev``/``nxt`` are :class:`lapjax.env.task.Measurement` before and after the step,
``success`` is the completion flag of this step, ``terminated`` is ``success`` (true
termination; truncation is not termination).  Weights live in
:class:`lapjax.env.laparoscope.EnvParams` (pytree leaves).  The rewards: ``"paper"`` (the
paper's reading, default), ``"tutorial"`` (the pyglet arm-tutorial reading),
``"potential"`` (potential-based shaping of the same distance), ``"sparse"`` and ``"log"``
(lapjax's own: the paper reward with each distance on a log scale of its tolerance).
Whatever the reward, the env subtracts ``action_cost * mean(a^2)`` on every step
(``action_cost = 0``, the default, is the paper).

Each reward's formula, and why ``"log"`` exists: docs/MODEL.md, "Rewards in detail".
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp

from lapjax.errors import InputError
from lapjax.env.task import Measurement

RewardFn = Callable[[Any, Measurement, Measurement, jax.Array, jax.Array], jax.Array]
_REGISTRY: dict[str, RewardFn] = {}


def register(name: str, fn: RewardFn) -> None:
    _REGISTRY[name] = fn


def get(name: str) -> RewardFn:
    if name not in _REGISTRY:
        raise InputError(f"reward: got {name!r}, allowed {sorted(_REGISTRY)}")
    return _REGISTRY[name]


def names() -> list[str]:
    return sorted(_REGISTRY)


def normalised_distance(m: Measurement) -> jax.Array:
    """``D = (d_f + d_e) / D_max`` clipped to ``[0, 1]``."""
    return jnp.clip((m.d_fixed + m.d_tip) / m.distance_norm, 0.0, 1.0)


def paper(params, prev: Measurement, nxt: Measurement, success, terminated) -> jax.Array:
    return jnp.where(success, params.success_bonus, -params.distance_weight * normalised_distance(nxt))


def tutorial(params, prev: Measurement, nxt: Measurement, success, terminated) -> jax.Array:
    return (-params.distance_weight * normalised_distance(nxt)
            + params.on_target_bonus * nxt.on_target.astype(jnp.float32)
            + params.success_bonus * success.astype(jnp.float32))


def potential(params, prev: Measurement, nxt: Measurement, success, terminated) -> jax.Array:
    phi_prev = -params.distance_weight * normalised_distance(prev)
    phi_next = jnp.where(terminated, 0.0, -params.distance_weight * normalised_distance(nxt))
    return params.success_bonus * success.astype(jnp.float32) + params.shaping_gamma * phi_next - phi_prev


def sparse(params, prev: Measurement, nxt: Measurement, success, terminated) -> jax.Array:
    return jnp.where(success, params.success_bonus, -params.step_cost)


def log_distance(params, prev: Measurement, nxt: Measurement, success, terminated) -> jax.Array:
    l_f = jnp.log1p(nxt.d_fixed / params.tol_fixed_point)
    l_e = jnp.log1p(nxt.d_tip / params.tol_tip)
    scale = jnp.log1p(nxt.distance_norm / jnp.minimum(params.tol_fixed_point, params.tol_tip))
    shaped = jnp.clip((l_f + l_e) / (2.0 * scale), 0.0, 1.0)
    return jnp.where(success, params.success_bonus, -params.distance_weight * shaped)


register("paper", paper)
register("tutorial", tutorial)
register("potential", potential)
register("sparse", sparse)
register("log", log_distance)
