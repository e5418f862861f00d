"""State descriptors by name (paper 4.4): pure functions ``(mech, measurement) -> obs``.

* ``"joints"`` (descriptor one, 3-d): ``q / pi`` (joint angles wrapped to
  ``[-pi, pi)``, scaled to ``[-1, 1)``).  It carries no information about the goal,
  which is why the paper's agent never learns with it.
* ``"paper20"`` (descriptor two, 20-d): the joint variables, the two goal distances
  and the on-target flag (what the paper names), completed to 20 dims with positions
  and offsets as in the pyglet arm tutorial the paper's environment descends from.
  Lengths are divided by the mechanism reach ``R = a2 + a3 + a4``; positions are
  relative to the base ``P_b``.  Layout:

  ====== ===================================================================
  index  content
  ====== ===================================================================
  0-2    q1, q2, q3 / pi
  3      |P_f P_i| / R          (fixed point -> incision distance)
  4      |P_e P_l| / R          (tip -> lesion distance)
  5      on-target flag (1.0 when both distances are under their tolerances)
  6-7    (o2 - P_b) / R         (end of link a2)
  8-9    (o3 - P_b) / R         (end of link a3)
  10-11  (P_f - P_b) / R        (fixed point o4)
  12-13  (P_e - P_b) / R        (laparoscope tip o5)
  14-15  (P_i - P_f) / R        (offset fixed point -> incision)
  16-17  (P_l - P_e) / R        (offset tip -> lesion)
  18-19  cos, sin of the target heading (direction incision -> lesion)
  ====== ===================================================================

* ``"fine"`` (20-d, lapjax's own, not the paper's): a descriptor built for precise
  positioning. Joint angles as ``cos q, sin q`` (no jump at ±π), the two goal offsets at
  three scales — coarse ``/R``, ``tanh(offset / 2 cm)`` and ``tanh(offset / 5 mm)``, so
  millimetre errors at the 5 mm tolerance are O(1) inputs instead of O(0.01) — and the
  heading error as ``sin, cos(φ − φ*)``. Layout: 0-2 cos q, 3-5 sin q,
  6-7 (P_i − P_f)/R, 8-9 tanh((P_i − P_f)/0.02), 10-11 (P_l − P_e)/R,
  12-13 tanh((P_l − P_e)/0.02), 14-15 sin, cos of (heading − target heading),
  16-17 tanh((P_i − P_f)/0.005), 18-19 tanh((P_l − P_e)/0.005). Like ``paper20`` it uses
  only task-space quantities (no inverse kinematics). Measured on the ``fast`` preset
  (same seed, 400k env steps): 24% evaluation success with ``paper20``, 78% with the
  first 16-d version of this descriptor, 91% with the 20-d one.

* ``"margin"`` (24-d, lapjax's own): ``fine`` followed by, for ``d = |P_f P_i|`` then
  ``|P_e P_l|``, 20-21 ``tanh((d − 5 mm) / 0.5 mm)`` and 22-23 ``tanh(log(d / 5 mm))``:
  which side of the completion tolerance each distance is on, resolved to a fraction of
  a millimetre. Learned ``fine`` policies were seen to stall with one distance just
  over 5 mm; these inputs make that edge sharp for the critic. The tolerance in the
  features is the task default (5 mm, docs/MODEL.md §6), not ``EnvParams.tol_*``. Measured (TD3
  128x128 of the first ``fast`` preset, seed 0, 800k env steps): 93.2 % evaluation
  success against 94.1 % with ``fine``, so the preset keeps ``fine``.

Register more with :func:`register`; a descriptor is ``fn(mech, m) -> (dim,) array``
and its static ``dim``.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from lapjax import kinematics
from lapjax.errors import InputError
from lapjax.task import Measurement, MechState


class Descriptor(NamedTuple):
    fn: Callable[[MechState, Measurement], jax.Array]
    dim: int
    doc: str


_REGISTRY: dict[str, Descriptor] = {}


def register(name: str, fn: Callable[[MechState, Measurement], jax.Array], dim: int, doc: str = "") -> None:
    _REGISTRY[name] = Descriptor(fn, int(dim), doc)


def get(name: str) -> Descriptor:
    if name not in _REGISTRY:
        raise InputError(f"descriptor: got {name!r}, allowed {sorted(_REGISTRY)}")
    return _REGISTRY[name]


def names() -> list[str]:
    return sorted(_REGISTRY)


def joints(mech: MechState, m: Measurement) -> jax.Array:
    """Descriptor one: ``q / pi``."""
    return (mech.q / jnp.pi).astype(jnp.float32)


def paper20(mech: MechState, m: Measurement) -> jax.Array:
    """Descriptor two (20-d); layout in the module docstring."""
    task = mech.task
    reach = jnp.sum(task.links)
    pose = m.pose
    rel = lambda p: (p - task.base) / reach  # noqa: E731
    return jnp.concatenate([
        mech.q / jnp.pi,
        jnp.stack([m.d_fixed / reach, m.d_tip / reach, m.on_target.astype(jnp.float32)]),
        rel(pose.elbow1), rel(pose.elbow2), rel(pose.fixed_point), rel(pose.tip),
        (task.incision - pose.fixed_point) / reach,
        (task.lesion - pose.tip) / reach,
        kinematics.unit(task.target_heading),
    ]).astype(jnp.float32)


_FINE_SCALE = 0.02  # m
_TOL_SCALE = 0.005  # m, the completion tolerance


def fine(mech: MechState, m: Measurement) -> jax.Array:
    """Precise-positioning descriptor (20-d); layout in the module docstring."""
    task = mech.task
    reach = jnp.sum(task.links)
    pose = m.pose
    off_f = task.incision - pose.fixed_point
    off_e = task.lesion - pose.tip
    dh = pose.heading - task.target_heading
    return jnp.concatenate([
        jnp.cos(mech.q), jnp.sin(mech.q),
        off_f / reach, jnp.tanh(off_f / _FINE_SCALE),
        off_e / reach, jnp.tanh(off_e / _FINE_SCALE),
        jnp.stack([jnp.sin(dh), jnp.cos(dh)]),
        jnp.tanh(off_f / _TOL_SCALE), jnp.tanh(off_e / _TOL_SCALE),
    ]).astype(jnp.float32)


_EDGE_SCALE = 0.0005  # m: margin features resolve 0.5 mm at the tolerance edge


def margin(mech: MechState, m: Measurement) -> jax.Array:
    """``fine`` plus four tolerance-margin features (24-d); see the module docstring."""
    d = jnp.stack([m.d_fixed, m.d_tip])
    return jnp.concatenate([
        fine(mech, m),
        jnp.tanh((d - _TOL_SCALE) / _EDGE_SCALE),
        jnp.tanh(jnp.log(jnp.maximum(d, 1e-6) / _TOL_SCALE)),
    ]).astype(jnp.float32)


register("joints", joints, 3, "descriptor one: joint angles / pi")
register("paper20", paper20, 20, "descriptor two: joints, distances, flag, positions, offsets")
register("fine", fine, 20, "cos/sin joints, goal offsets at three scales, heading error")
register("margin", margin, 24, "fine + each distance's margin to the 5 mm tolerance")
