"""State descriptors by name (paper 4.4): pure functions ``(mech, measurement) -> obs``.

* ``"joints"`` (descriptor one, 3-d): ``q / pi``; it carries no information about the goal.
* ``"paper20"`` (descriptor two, 20-d): the joint variables, the two goal distances and
  the on-target flag, completed to 20 dims with positions and offsets.
* ``"fine"`` (20-d, lapjax's own): cos / sin of the joints, the two goal offsets at three
  scales (``/R``, ``tanh(offset / 2 cm)``, ``tanh(offset / 5 mm)``) and the heading error.
* ``"margin"`` (24-d, lapjax's own): ``fine`` and which side of the 5 mm completion
  tolerance each distance is on.

Register more with :func:`register`; a descriptor is ``fn(mech, m) -> (dim,) array``
and its static ``dim`` (and, optionally, ``bounds(params) -> (low, high)``).
:func:`bounds` gives every feature's finite range (the gymnasium observation space).
Each layout, index by index, and how the bounds follow from the workspace: docs/MODEL.md,
"State descriptors in detail"; how the descriptors compare: docs/results/descriptors.md.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from lapjax.model import kinematics
from lapjax.errors import InputError
from lapjax.env.task import Measurement, MechState


class Descriptor(NamedTuple):
    fn: Callable[[MechState, Measurement], jax.Array]
    dim: int
    doc: str
    bounds: Callable | None = None  # bounds(params: EnvParams) -> (low, high) NumPy (dim,)


_REGISTRY: dict[str, Descriptor] = {}


def register(name: str, fn: Callable[[MechState, Measurement], jax.Array], dim: int, doc: str = "",
             bounds: Callable | None = None) -> None:
    _REGISTRY[name] = Descriptor(fn, int(dim), doc, bounds)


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


# =========================================================================== bounds

class Workspace(NamedTuple):
    """Host-side length bounds of every episode of an env's parameters (metres); see the
    module docstring.  ``base`` is ``P_b`` (2,)."""

    a2: float
    a23: float  # a2 + a3
    reach: float  # R = a2 + a3 + a4
    base: "object"  # np.ndarray (2,)
    wall: float  # max |P_i|: the abdomen's footprint
    lesion: float  # max |P_l|: the lesion box's farthest x-y corner
    scope: float  # max L = |P_l - P_i|
    d_fixed: float  # max |P_f P_i|
    d_tip: float  # max |P_e P_l|


_PAD = 1.01  # widening of the derived (inexact) bounds


def workspace(params) -> Workspace:
    """The :class:`Workspace` of an (unbatched) :class:`lapjax.env.laparoscope.EnvParams`."""
    import numpy as np

    pp = params.planner
    a2, a3, a4 = (float(np.asarray(x)) for x in (pp.a2, pp.a3, pp.a4))
    reach = a2 + a3 + a4
    base = np.asarray(pp.base_xy, np.float64).reshape(2)
    wall = max(float(np.asarray(pp.a_p)), float(np.asarray(pp.b_p)))
    corner = np.maximum(np.abs(np.asarray(params.lesion_low, np.float64)),
                        np.abs(np.asarray(params.lesion_high, np.float64)))[:2]
    lesion = float(np.linalg.norm(corner))
    scope = wall + lesion
    nb = float(np.linalg.norm(base))
    return Workspace(a2=a2, a23=a2 + a3, reach=reach, base=base, wall=wall, lesion=lesion,
                     scope=scope, d_fixed=reach + nb + wall, d_tip=reach + scope + nb + lesion)


def _sym(*pairs):
    """(low, high) float32 of ``(bound, count)`` pairs, each feature in ``[-b, b]``."""
    import numpy as np

    high = np.concatenate([np.full(n, b, np.float64) for b, n in pairs])
    return (-high).astype(np.float32), high.astype(np.float32)


def _joints_bounds(params):
    return _sym((1.0, 3))


def _paper20_bounds(params):
    ws = workspace(params)
    r = ws.reach
    df, de = _PAD * ws.d_fixed / r, _PAD * ws.d_tip / r
    low, high = _sym((1.0, 3), (df, 1), (de, 1), (1.0, 1), (_PAD * ws.a2 / r, 2),
                     (_PAD * ws.a23 / r, 2), (_PAD, 2), (_PAD * (r + ws.scope) / r, 2),
                     (df, 2), (de, 2), (1.0, 2))
    low[3:6] = 0.0  # the two distances and the flag are >= 0
    return low, high


def _fine_bounds(params):
    ws = workspace(params)
    r = ws.reach
    return _sym((1.0, 6), (_PAD * ws.d_fixed / r, 2), (1.0, 2), (_PAD * ws.d_tip / r, 2),
                (1.0, 2), (1.0, 2), (1.0, 4))


def _margin_bounds(params):
    import numpy as np

    low, high = _fine_bounds(params)
    return np.concatenate([low, -np.ones(4, np.float32)]), np.concatenate([high, np.ones(4, np.float32)])


def bounds(name: str, params):
    """``(low, high)`` float32 arrays (dim,) that every observation of descriptor ``name``
    lies in, for an env with these (unbatched) parameters; ``(-inf, inf)`` for a
    descriptor registered without bounds.  Derivation in the module docstring."""
    import numpy as np

    d = get(name)
    if d.bounds is None:
        return np.full(d.dim, -np.inf, np.float32), np.full(d.dim, np.inf, np.float32)
    low, high = d.bounds(params)
    return np.asarray(low, np.float32), np.asarray(high, np.float32)


register("joints", joints, 3, "descriptor one: joint angles / pi", _joints_bounds)
register("paper20", paper20, 20, "descriptor two: joints, distances, flag, positions, offsets",
         _paper20_bounds)
register("fine", fine, 20, "cos/sin joints, goal offsets at three scales, heading error",
         _fine_bounds)
register("margin", margin, 24, "fine + each distance's margin to the 5 mm tolerance",
         _margin_bounds)
