"""Reward functions by name (paper 4.3): pure ``fn(params, prev, nxt, success, terminated)``.

``prev``/``nxt`` are :class:`lapjax.env.task.Measurement` before and after the step,
``success`` is the completion flag of this step (on target for ``hold_steps``
consecutive steps), ``terminated`` is ``success`` (true termination; truncation is
not termination).  Weights live in :class:`lapjax.env.laparoscope.EnvParams` (pytree leaves):
``distance_weight``, ``success_bonus``, ``on_target_bonus``, ``shaping_gamma``,
``step_cost``.  Write ``D = (|P_f P_i| + |P_e P_l|) / D_max`` with ``D_max`` the
per-episode bound of :func:`lapjax.env.task.distance_bound`, so ``D`` is in ``[0, 1]``.

* ``"paper"`` (the paper's reading, default): ``-w D`` on every intermediate step
  (normalised to ``[-1, 0]`` for ``w = 1``), ``+success_bonus`` (10) instead on the
  step that completes the task.
* ``"tutorial"`` (the pyglet arm-tutorial reading): ``-w D`` every step,
  ``+on_target_bonus`` (1) on every on-target step, ``+success_bonus`` added on the
  completing step.  Pair with ``hold_steps=50`` for the tutorial's "hold it 50 steps".
* ``"potential"``: potential-based shaping (Ng, Harada & Russell 1999) of the same
  distance, ``Phi(s) = -w D(s)``: ``r = success_bonus * success + gamma Phi(s') - Phi(s)``
  with ``Phi(s') = 0`` on termination; with ``gamma = shaping_gamma`` equal to the
  agent's discount (paper 0.9) it leaves optimal policies unchanged.
* ``"sparse"``: ``success_bonus`` on completion, ``-step_cost`` otherwise (default 0).
* ``"log"`` (lapjax's own, not the paper's): the ``"paper"`` reward with each distance on a
  logarithmic scale, ``-w (l(d_f) + l(d_e)) / (2 l(D_max))`` with
  ``l(d) = log(1 + d / tol)`` and ``tol`` the completion tolerance of that distance, and
  ``+success_bonus`` on the completing step.  It is in ``[-1, 0]`` like ``"paper"``, but a
  millimetre near the tolerance weighs as much as a centimetre far away, so the critic can
  tell 8 mm from 3 mm (under ``"paper"`` the two differ by about 0.005 per step).

Whatever the reward's name, the env subtracts a control-effort term
``action_cost * mean(a^2)`` (``a`` the clipped action in ``[-1, 1]^3``) on every step;
``action_cost = 0`` (default) is the paper.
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
