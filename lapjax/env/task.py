"""The per-episode positioning task and the mechanism state the env carries.

Shared by :mod:`lapjax.env.laparoscope`, :mod:`lapjax.env.descriptors` and :mod:`lapjax.env.rewards` so
that descriptors and rewards stay pure functions of small dataclasses.

Goal of an episode (paper 4.1): put the fixed point ``P_f`` (o4) on the projected
incision ``P_i`` and the laparoscope tip ``P_e`` on the projected lesion ``P_l``,
i.e. ``|P_f P_i| + |P_e P_l| = 0``.  Since ``L = |P_i P_l|`` (projected), this is the
mechanism pose with o4 on the incision and heading along incision -> lesion.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from lapjax.model import kinematics


@struct.dataclass
class Task:
    """One planned episode: planner output projected on the x-y plane."""

    lesion3: jax.Array  # (3,) P_l
    incision3: jax.Array  # (3,) P_i on the wall
    base: jax.Array  # (2,) P_b
    lesion: jax.Array  # (2,) projected P_l
    incision: jax.Array  # (2,) projected P_i
    scope_length: jax.Array  # L = |proj(P_i) - proj(P_l)|
    target_heading: jax.Array  # heading of incision -> lesion (rad)
    links: jax.Array  # (3,) a2, a3, a4
    distance_norm: jax.Array  # upper bound of d_f + d_e over all poses (reward normaliser)
    q_target: jax.Array  # (2, 3) both IK solutions of the goal pose
    feasible: jax.Array  # bool: planner feasible and IK reachable


@struct.dataclass
class MechState:
    """The env's ``pipeline_state``: everything brax's AutoResetWrapper must reset."""

    q: jax.Array  # (3,) joint angles, wrapped to [-pi, pi)
    t: jax.Array  # int32 control steps taken this episode
    hold: jax.Array  # int32 consecutive on-target steps
    task: Task


@struct.dataclass
class Measurement:
    """Kinematic quantities of a mechanism state that descriptors and rewards use."""

    pose: kinematics.Pose
    d_fixed: jax.Array  # |P_f P_i|
    d_tip: jax.Array  # |P_e P_l|
    on_target: jax.Array  # bool: both distances under their tolerances
    distance_norm: jax.Array


def distance_bound(base, incision, links, scope_length):
    """An upper bound of ``d_f + d_e`` valid for every configuration.

    ``d_f <= R + |P_b P_i|`` with ``R = a2 + a3 + a4`` and
    ``d_e <= d_f + 2 L`` (triangle inequality through ``P_i``), so
    ``d_f + d_e <= 2 (R + |P_b P_i| + L)``.
    """
    reach = jnp.sum(links, axis=-1)
    return 2.0 * (reach + jnp.linalg.norm(incision - base, axis=-1) + scope_length)


def measure(mech: MechState, tol_fixed, tol_tip) -> Measurement:
    task = mech.task
    pose = kinematics.forward(mech.q, task.base, task.links, task.scope_length)
    d_fixed = jnp.linalg.norm(pose.fixed_point - task.incision, axis=-1)
    d_tip = jnp.linalg.norm(pose.tip - task.lesion, axis=-1)
    on_target = (d_fixed < tol_fixed) & (d_tip < tol_tip)
    return Measurement(pose=pose, d_fixed=d_fixed, d_tip=d_tip, on_target=on_target,
                       distance_norm=task.distance_norm)
