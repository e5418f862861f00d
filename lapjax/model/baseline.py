"""The kinematic baseline (paper 5.1's yardstick): an analytic-IK controller.

:func:`ik_action` reads the goal pose's two IK solutions from the episode's task,
picks the elbow branch that needs fewer steps from the current joints
(:func:`lapjax.model.kinematics.steps_between`) and moves every joint straight toward it
along its shortest way round, each increment clipped to the per-step limit; re-choosing
the branch every step, it reaches the exact goal pose in
:func:`lapjax.model.kinematics.min_steps` steps, the lower bound of every policy for the
exact pose (why, and the bound for completion that no policy can beat,
:func:`lapjax.model.kinematics.lower_bound_steps`: docs/MODEL.md, "The environment").

:func:`rollout` plays any stateless policy ``policy(params, state) -> action`` for a
fixed number of steps under ``lax.scan`` (no auto-reset; steps after ``done`` are
masked out of the statistics), for the baseline's steps-to-target distribution,
rendering and tests.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import lapjax._brax  # noqa: F401  (first: brax import noise -> stderr)
from brax.envs.base import State
from flax import struct

from lapjax.model import kinematics


def ik_action(params, state: State) -> jax.Array:
    """IK controller action in ``[-1, 1]^3`` for one (unbatched) env state."""
    mech = state.pipeline_state
    targets = mech.task.q_target  # (2, 3)
    n = kinematics.steps_between(mech.q[None, :], targets, params.max_step)
    goal = targets[jnp.argmin(n)]
    gap = kinematics.wrap_angle(goal - mech.q)
    return jnp.clip(gap / params.max_step, -1.0, 1.0)


@struct.dataclass
class RolloutStats:
    """Per-episode outcome of :func:`rollout` (arrays with the batch shape)."""

    success: jax.Array  # bool: completed within the rollout
    steps_to_target: jax.Array  # int32 step index (1-based) of completion; n_steps+1 if never
    episode_return: jax.Array  # summed reward up to and including the done step
    min_steps: jax.Array  # int32 exact-pose steps from the reset state (the IK controller's count)
    lower_bound_steps: jax.Array  # int32 strict bound for completion (kinematics.lower_bound_steps)
    feasible: jax.Array  # bool: the task was feasible


def rollout(env, params, state: State, policy: Callable, n_steps: int, keep_states: bool = False):
    """Play ``policy`` from ``state`` for ``n_steps`` steps (unbatched; vmap for many).

    Returns ``(RolloutStats, states)``; ``states`` is the stacked per-step State
    (after each step) when ``keep_states`` else ``None``.
    """

    def body(carry, _):
        s, done_before, ret, first = carry
        s2 = env.step_fn(params, s, policy(params, s))
        active = ~done_before
        ret = ret + jnp.where(active, s2.reward, 0.0)
        newly = active & (s2.info["success"] > 0)
        first = jnp.where(newly, s2.pipeline_state.t, first)
        done = done_before | (s2.done > 0)
        return (s2, done, ret, first), (s2 if keep_states else None)

    init = (state, jnp.bool_(False), jnp.float32(0.0), jnp.int32(n_steps + 1))
    (_, _, ret, first), states = jax.lax.scan(body, init, None, length=n_steps)
    stats = RolloutStats(
        success=first <= n_steps, steps_to_target=first, episode_return=ret,
        min_steps=state.info["min_steps"].astype(jnp.int32),
        lower_bound_steps=state.info["lower_bound_steps"].astype(jnp.int32),
        feasible=state.info["task_feasible"] > 0,
    )
    return stats, states


def evaluate_ik(env, params, rng: jax.Array, n_episodes: int) -> RolloutStats:
    """Run the IK baseline on ``n_episodes`` random episodes (jitted, vmapped)."""
    n_steps = env.episode_length or 600

    @jax.jit
    def run(keys):
        def one(key):
            s0 = env.reset_fn(params, key)
            return rollout(env, params, s0, ik_action, n_steps)[0]

        return jax.vmap(one)(keys)

    return run(jax.random.split(rng, n_episodes))
