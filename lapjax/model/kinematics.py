"""Kinematics of the planar 3-R telecentric positioning mechanism (paper 3.5, 4.1).

The mechanism works in the x-y plane (the projection used by the paper's environment);
with base ``P_b`` (o1), joints ``q = (q1, q2, q3)``, links ``a2, a3, a4``::

    o2 = P_b + a2 u(q1)
    o3 = o2  + a3 u(q1 + q2)
    o4 = o3  + a4 u(q1 + q2 + q3)            fixed point P_f (the telecentric point)
    o5 = o4  + L  u(q1 + q2 + q3)            laparoscope tip projection P_e

with ``u(t) = (cos t, sin t)`` and ``L`` the horizontal incision-lesion distance
(docs/MODEL.md, "The environment").  Joints are unlimited revolute joints; angles are
kept wrapped to ``[-pi, pi)``.  Everything here is a pure function of float32 arrays, safe
under ``jit``/``vmap`` and never NaN: unreachable inverse-kinematics targets come back
with ``reachable=False`` and the closest elbow configuration (``cos q2`` clipped).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


def unit(angle: jax.Array) -> jax.Array:
    """``u(t) = (cos t, sin t)`` stacked on the last axis."""
    return jnp.stack([jnp.cos(angle), jnp.sin(angle)], axis=-1)


def wrap_angle(angle: jax.Array) -> jax.Array:
    """Wrap angles to ``[-pi, pi)``."""
    return (angle + jnp.pi) % (2.0 * jnp.pi) - jnp.pi


@struct.dataclass
class Pose:
    """Forward kinematics of one configuration (all points are (..., 2) arrays)."""

    base: jax.Array  # o1 = P_b
    elbow1: jax.Array  # o2
    elbow2: jax.Array  # o3
    fixed_point: jax.Array  # o4 = P_f
    tip: jax.Array  # o5 = P_e (laparoscope tip projection)
    heading: jax.Array  # q1 + q2 + q3, wrapped (laparoscope direction)


def forward(q: jax.Array, base: jax.Array, links: jax.Array, scope_length: jax.Array) -> Pose:
    """Forward kinematics (paper 4.1).

    Args:
      q: joint angles (..., 3).
      base: base position P_b (..., 2).
      links: link lengths ``(a2, a3, a4)`` (..., 3).
      scope_length: ``L``, horizontal distance fixed point -> tip (...,).
    """
    q = jnp.asarray(q, jnp.float32)
    links = jnp.asarray(links, jnp.float32)
    c = jnp.cumsum(q, axis=-1)
    o2 = base + links[..., 0:1] * unit(c[..., 0])
    o3 = o2 + links[..., 1:2] * unit(c[..., 1])
    o4 = o3 + links[..., 2:3] * unit(c[..., 2])
    o5 = o4 + jnp.asarray(scope_length, jnp.float32)[..., None] * unit(c[..., 2])
    return Pose(base=jnp.asarray(base, jnp.float32), elbow1=o2, elbow2=o3,
                fixed_point=o4, tip=o5, heading=wrap_angle(c[..., 2]))


@struct.dataclass
class IKSolution:
    """Both analytic IK solutions.

    ``q`` is (..., 2, 3): index 0 is the elbow-up branch (``sin q2 >= 0``),
    index 1 elbow-down (``sin q2 <= 0``); angles wrapped to ``[-pi, pi)``.  ``reachable`` is (...,): the wrist o3 lies within
    the annulus ``|a2 - a3| <= |o3 - P_b| <= a2 + a3`` (up to ``atol``).
    """

    q: jax.Array
    reachable: jax.Array


def inverse(
    fixed_point: jax.Array,
    heading: jax.Array,
    base: jax.Array,
    links: jax.Array,
    atol: float = 1e-6,
) -> IKSolution:
    """Analytic inverse kinematics for a target fixed point and laparoscope heading.

    The last link must point along ``heading``, so the wrist is
    ``o3 = P_f - a4 u(heading)``; the first two links are a 2-R chain reaching
    ``o3`` from the base: ``cos q2 = (r^2 - a2^2 - a3^2) / (2 a2 a3)``,
    ``q1 = atan2(d) - atan2(a3 sin q2, a2 + a3 cos q2)``, ``q3 = heading - q1 - q2``.

    ``reachable`` accepts ``|cos q2| <= 1 + atol + 4 eps M^2 / (2 a2 a3)`` (float32
    ``eps``, ``M = |P_f| + |P_b| + a2 + a3 + a4``): the float32 rounding of ``r^2`` in
    absolute coordinates, so a pose that FK produced with a fully stretched or folded
    elbow stays reachable (``cos q2`` is then clipped; the pose error is micrometres).
    """
    links = jnp.asarray(links, jnp.float32)
    a2, a3, a4 = links[..., 0], links[..., 1], links[..., 2]
    heading = jnp.asarray(heading, jnp.float32)
    wrist = fixed_point - a4[..., None] * unit(heading)
    d = wrist - base
    r2 = jnp.sum(d * d, axis=-1)
    cos_q2 = (r2 - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
    mag = (jnp.linalg.norm(fixed_point, axis=-1) + jnp.linalg.norm(base, axis=-1)
           + a2 + a3 + a4)
    rounding = 4.0 * jnp.finfo(jnp.float32).eps * mag * mag / (2.0 * a2 * a3)
    reachable = jnp.abs(cos_q2) <= 1.0 + atol + rounding
    cos_q2 = jnp.clip(cos_q2, -1.0, 1.0)
    q2_up = jnp.arccos(cos_q2)
    sols = []
    for q2 in (q2_up, -q2_up):
        q1 = jnp.arctan2(d[..., 1], d[..., 0]) - jnp.arctan2(a3 * jnp.sin(q2), a2 + a3 * jnp.cos(q2))
        q3 = heading - q1 - q2
        sols.append(wrap_angle(jnp.stack([q1, q2, q3], axis=-1)))
    return IKSolution(q=jnp.stack(sols, axis=-2), reachable=reachable)


def steps_between(q_from: jax.Array, q_to: jax.Array, max_step: jax.Array) -> jax.Array:
    """Control steps to move ``q_from`` exactly to ``q_to`` under ``|dq_i| <= max_step``.

    Each joint moves independently along its shortest way round the circle, so the
    count is ``ceil(max_i |wrap(q_to_i - q_from_i)| / max_step)`` (int32).  A tiny
    relative slack absorbs float32 rounding when a gap is an exact multiple.
    """
    gap = jnp.max(jnp.abs(wrap_angle(q_to - q_from)), axis=-1)
    return jnp.ceil(gap / max_step * (1.0 - 1e-6)).astype(jnp.int32)


def min_steps(
    q0: jax.Array, fixed_point: jax.Array, heading: jax.Array, base: jax.Array,
    links: jax.Array, max_step: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """Minimum control steps any policy needs to put the mechanism *exactly* on target.

    The target set is the two IK configurations; joint motion is bounded per step
    by ``max_step`` on each joint (the env's action scaling), so the minimum over
    both elbow branches of :func:`steps_between` is a true lower bound for reaching
    the exact pose, and the IK baseline achieves it.  It is *not* a lower bound for
    completing the task: completion only needs both distances under 5 mm, and near a
    folded elbow that tolerance region is wide in joint space, so a policy (the IK
    controller included) can finish several steps earlier (measured over 300 random
    episodes: 0 to 6 steps earlier, mostly 0 or 1).  The strict bound for completion
    is :func:`lower_bound_steps`.

    Returns ``(steps, branch)``: int32 step count and the branch index (0/1) it
    uses.  Unreachable targets give the count of the clipped configuration; check
    :func:`inverse`'s ``reachable``.
    """
    sol = inverse(fixed_point, heading, base, links)
    n = steps_between(q0[..., None, :], sol.q, max_step)
    branch = jnp.argmin(n, axis=-1).astype(jnp.int32)
    return jnp.min(n, axis=-1), branch


def lower_bound_steps(
    q0: jax.Array, fixed_point: jax.Array, heading: jax.Array, base: jax.Array,
    links: jax.Array, scope_length: jax.Array, max_step: jax.Array,
    tol_fixed: jax.Array, tol_tip: jax.Array,
) -> jax.Array:
    """A strict lower bound on the control steps *any* policy needs to complete the task.

    Per step every joint turns by at most ``Δ = max_step``. The velocity of a point p of
    the chain is ``Σ_j q̇_j × (p − o_j)``, so per step the fixed point moves at most
    ``v_f = Δ (a2 + 2 a3 + 3 a4)`` and the tip at most ``v_e = v_f + 3 Δ L``; the heading
    turns at most ``3Δ``. Completion needs ``d_f < tol_f`` and ``d_e < tol_e``, which
    also forces the heading within ``φ_tol = 2 asin((tol_f + tol_e) / 2L)`` of the target
    (``|L u(φ) − L u(φ*)| ≤ d_f + d_e``). Hence

        n ≥ max(⌈(d_f0 − tol_f)/v_f⌉, ⌈(d_e0 − tol_e)/v_e⌉, ⌈(|φ0 − φ*| − φ_tol)/(3Δ)⌉, 0).

    Valid for every policy and configuration, but loose (it ignores that the joints
    interact); :func:`min_steps` is the exact-pose count the IK controller achieves.
    """
    pose = forward(q0, base, links, scope_length)
    a2, a3, a4 = links[..., 0], links[..., 1], links[..., 2]
    v_f = max_step * (a2 + 2.0 * a3 + 3.0 * a4)
    v_e = v_f + 3.0 * max_step * scope_length
    tip_target = fixed_point + scope_length[..., None] * unit(heading)
    d_f = jnp.linalg.norm(pose.fixed_point - fixed_point, axis=-1)
    d_e = jnp.linalg.norm(pose.tip - tip_target, axis=-1)
    ratio = jnp.clip((tol_fixed + tol_tip) / (2.0 * jnp.maximum(scope_length, 1e-9)), 0.0, 1.0)
    phi_tol = 2.0 * jnp.arcsin(ratio)
    dphi = jnp.abs(wrap_angle(pose.heading - heading))
    slack = 1.0 - 1e-6  # float32 rounding must not raise the bound above the truth
    n = jnp.maximum(jnp.maximum(jnp.ceil((d_f - tol_fixed) / v_f * slack),
                                jnp.ceil((d_e - tol_tip) / v_e * slack)),
                    jnp.ceil((dphi - phi_tol) / (3.0 * max_step) * slack))
    return jnp.maximum(n, 0.0).astype(jnp.int32)
