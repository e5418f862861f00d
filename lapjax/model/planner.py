"""Preoperative planner of the laparoscope arm (paper Sects. 3.3-3.6, docs/MODEL.md sections 1-5).

Given a patient (pneumoperitoneum ellipsoid), a lesion ``P_l`` with its target-plane
normal **a**, the remote-centre inclination α, the 3-R positioning mechanism's links
(a2, a3, a4) and its base ``P_b``, :func:`plan` returns the incision ``P_i`` on the
abdominal wall, the laparoscope axis, the angle β to **a**, the insertion depth and a
``feasible`` flag with a :class:`Reason` code. Everything is a pure function of arrays:
``jax.jit(jax.vmap(plan, in_axes=(None, 0)))`` plans any number of lesions and
``in_axes=(0, 0)`` any number of patients; infeasible cases return flags and finite
placeholders, never NaN. User input is checked at the Python boundary by
:func:`validate`, which raises :class:`lapjax.errors.InputError`.

How each ambiguity of the paper is resolved (the cone, the candidate curve, the ellipse
fit, the crank condition, the base range, the optimum incision and its tie-break, the
distance principle): docs/MODEL.md, "The planner in detail".  Reason codes: :class:`Reason`.
"""

from __future__ import annotations

import enum
import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from lapjax.model.abdomen import inside_abdomen, safe_sqrt, solve_c_p
from lapjax.errors import InputError

_TIE_TOL = 1e-4  # rad; β values within this of the minimum are ties
_GRID_M56 = 256  # θ grid to bracket the z = z5 crossings (m5, m6)
_BISECT_ITERS = 30


class Reason(enum.IntEnum):
    """Why a plan is infeasible (``Plan.reason``); ``OK`` when feasible."""

    OK = 0
    LESION_OUTSIDE = 1  # lesion not strictly inside the abdomen (ellipsoid, z ≥ 0)
    BASE_OUTSIDE_RANGE = 2  # base not in the allowable range (paper Eq. 11 ∩ room)
    OUT_OF_INSERTION_RANGE = 3  # no candidate incision with d_min ≤ |P_i − P_l| ≤ d7_max
    OUT_OF_BASE_REACH = 4  # candidates exist, but none satisfies the crank condition from the base


@struct.dataclass
class PlannerParams:
    """Patient, laparoscope and mechanism parameters (SI units). Every field is an
    array leaf, so a batch of patients is a ``vmap`` axis.

    a_p, b_p, h, gas_volume: abdomen semi-axes, thickness and insufflated volume (Eq. 2).
    alpha: laparoscope inclination fixed by the remote-centre mechanism, in (0, π/2).
    a2, a3, a4: link lengths o1o2, o2o3, o3o4 of the 3-R positioning mechanism.
    d7_max: insertion (prismatic) joint range.  d_min: smallest laparoscope-to-target
    distance (paper Sect. 3.3: d ∈ [0.075, 0.150] m); the tip must stay inside the body, so an
    incision closer to the lesion than d_min is not a candidate.
    normal: lesion target-plane normal **a** (normalised inside :func:`plan`).
    base_xy, base_z: base position P_b (z_b is set by the room; it enters no planning
    quantity because the mechanism is planar in x–y).  x_min: room free area x > x_min,
    an absolute coordinate (``create`` defaults it to a_p, the bedside); the base must
    also stand outside the patient's footprint, which :func:`plan` checks itself.
    z5: height of the verification plane for the ellipse fit.
    """

    a_p: jax.Array
    b_p: jax.Array
    h: jax.Array
    gas_volume: jax.Array
    alpha: jax.Array
    a2: jax.Array
    a3: jax.Array
    a4: jax.Array
    d7_max: jax.Array
    d_min: jax.Array
    normal: jax.Array
    base_xy: jax.Array
    base_z: jax.Array
    x_min: jax.Array
    z5: jax.Array

    @classmethod
    def paper(cls) -> "PlannerParams":
        """The paper's worked example (docs/MODEL.md, section 5), converted to metres."""
        return cls.create()

    @classmethod
    def create(
        cls,
        *,
        a_p=0.155,
        b_p=0.145,
        h=0.12,
        gas_volume=3e-3,
        alpha=math.radians(45.0),
        a2=0.22,
        a3=0.22,
        a4=0.15,
        d7_max=0.32,
        d_min=0.075,
        normal=(0.0, 0.0, 1.0),
        base_xy=(0.23, -0.02),
        base_z=0.30,
        x_min=None,
        z5=0.15,
    ) -> "PlannerParams":
        """Build params as float32 arrays; ``x_min`` defaults to ``a_p`` (bedside)."""
        f = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
        n = np.asarray(normal, np.float64)
        n = n / max(np.linalg.norm(n), 1e-30)
        return cls(
            a_p=f(a_p), b_p=f(b_p), h=f(h), gas_volume=f(gas_volume), alpha=f(alpha),
            a2=f(a2), a3=f(a3), a4=f(a4), d7_max=f(d7_max), d_min=f(d_min), normal=f(n),
            base_xy=f(base_xy), base_z=f(base_z), x_min=f(a_p if x_min is None else x_min),
            z5=f(z5),
        )


@struct.dataclass
class Plan:
    """Output of :func:`plan` (metres, radians). Finite everywhere, even when infeasible."""

    lesion: jax.Array  # (3,) P_l
    incision: jax.Array  # (3,) P_i on the wall
    base: jax.Array  # (3,) P_b
    axis: jax.Array  # (3,) unit laparoscope axis, incision -> lesion
    beta: jax.Array  # angle between the axis line and the normal **a**
    depth: jax.Array  # |P_i − P_l|, must be ≤ d7_max
    horizontal_distance: jax.Array  # |proj(P_i) − proj(P_l)| (the env's laparoscope length L)
    theta: jax.Array  # azimuth of the incision around the lesion
    feasible: jax.Array  # bool
    reason: jax.Array  # int32, a Reason
    c_p: jax.Array  # solved vertical semi-axis (Eq. 2)
    ellipse: jax.Array  # (4,) fitted projection ellipse (x_c, y_c, a_c, b_c)
    fit_ok: jax.Array  # bool: the 4-point system gave a real ellipse
    fit_points: jax.Array  # (6, 3) m1..m6 on the wall
    fit_residuals: jax.Array  # (2,) algebraic residuals of m5, m6 (0 when verify_ok is False)
    verify_ok: jax.Array  # bool: m5 and m6 exist (the plane z = z5 cuts the curve twice)
    l_max: jax.Array  # largest ground length with o3o4 a crank
    base_in_range: jax.Array  # bool: base in the allowable range, outside the footprint, fit ok
    n_admissible: jax.Array  # int32: admissible azimuth samples


# ----------------------------------------------------------------------------- geometry


def _safe_norm(x, axis=-1):
    """Euclidean norm whose gradient stays finite at 0 (infeasible placeholders are 0)."""
    return safe_sqrt(jnp.sum(x * x, axis=axis))


def cone_slope(alpha):
    """k with ``z − z_l = k r`` on the cone of aperture π − 2α: k = tan α."""
    return jnp.tan(alpha)


def curve_radius(params: PlannerParams, c_p, lesion, theta):
    """Horizontal distance r(θ) ≥ 0 from the lesion to the cone–wall intersection.

    Positive root of ``A r² + B r + C = 0`` from substituting the cone point in the
    ellipsoid; C < 0 for a lesion inside, so exactly one root is positive. Written in the
    cancellation-free form ``r = 2(−C) / (B + √(B² − 4AC))``. For a lesion outside the
    wall the value is finite but meaningless (the plan flags LESION_OUTSIDE).
    """
    k = cone_slope(params.alpha)
    c, s = jnp.cos(theta), jnp.sin(theta)
    a2, b2, c2 = params.a_p**2, params.b_p**2, c_p**2
    xl, yl, zl = lesion[0], lesion[1], lesion[2]
    A = c**2 / a2 + s**2 / b2 + k**2 / c2
    B = 2.0 * (xl * c / a2 + yl * s / b2 + zl * k / c2)
    C = xl**2 / a2 + yl**2 / b2 + zl**2 / c2 - 1.0
    disc = safe_sqrt(B**2 - 4.0 * A * C)
    r = jnp.where(B >= 0, 2.0 * (-C) / (B + disc + 1e-30), (-B + disc) / (2.0 * A))
    return jnp.clip(r, 0.0, None)


def curve_point(params: PlannerParams, c_p, lesion, theta):
    """Point (3,) of the candidate curve at azimuth θ (closed form)."""
    r = curve_radius(params, c_p, lesion, theta)
    k = cone_slope(params.alpha)
    return jnp.stack(
        [lesion[0] + r * jnp.cos(theta), lesion[1] + r * jnp.sin(theta), lesion[2] + k * r], -1
    )


def candidate_curve(params: PlannerParams, lesion, n: int = 720):
    """The whole candidate curve on ``n`` azimuths: ``(theta (n,), points (n,3), in_range (n,))``.

    ``in_range`` marks points with insertion depth ≤ d7_max (the candidate incisions).
    Computed in :func:`float_dtype` of ``params``.
    """
    dtype = float_dtype(params)
    lesion = jnp.asarray(lesion, dtype)
    c_p = solve_c_p(params.a_p, params.b_p, params.h, params.gas_volume).astype(dtype)
    theta = _azimuths(n, dtype)
    pts = jax.vmap(lambda t: curve_point(params, c_p, lesion, t))(theta)
    depth = jnp.linalg.norm(pts - lesion, axis=-1)
    return theta, pts, depth <= params.d7_max


def _azimuths(n: int, dtype=jnp.float32):
    return jnp.arange(n, dtype=dtype) * (2.0 * jnp.pi / n)


def float_dtype(params: PlannerParams):
    """Floating dtype the plan is computed in: the parameters' promoted dtype, at least
    float32 (float32 for :meth:`PlannerParams.create`, float64 for float64 fields under
    ``jax_enable_x64``)."""
    return jnp.result_type(jnp.float32, *jax.tree.leaves(params))


# ----------------------------------------------------------------------------- ellipse fit


def fit_ellipse(points_xy, origin):
    """Axis-aligned ellipse through four points (paper's m1..m4) by a 4×4 linear solve.

    Solves ``p1 u² + p2 v² + p3 u + p4 v = 1`` with ``(u, v) = point − origin`` (origin
    inside the ellipse, so the normalisation constant is positive) and returns
    ``(ellipse (4,) = (x_c, y_c, a_c, b_c), ok)``. ``ok`` is False (and the ellipse a
    finite placeholder) when the four points do not determine a real ellipse.
    """
    uv = points_xy - origin
    M = jnp.stack([uv[:, 0] ** 2, uv[:, 1] ** 2, uv[:, 0], uv[:, 1]], axis=1)
    det = jnp.linalg.det(M)
    scale = jnp.max(jnp.abs(M)) ** 4 + 1e-30
    well_posed = jnp.abs(det) > 1e-9 * scale
    M_safe = jnp.where(well_posed, M, jnp.eye(4, dtype=M.dtype))
    p = jnp.linalg.solve(M_safe, jnp.ones(4, M.dtype))
    p1, p2, p3, p4 = p
    p1s = jnp.where(p1 > 0, p1, 1.0)
    p2s = jnp.where(p2 > 0, p2, 1.0)
    g = 1.0 + p3**2 / (4.0 * p1s) + p4**2 / (4.0 * p2s)
    ok = well_posed & (p1 > 0) & (p2 > 0) & (g > 0)
    gs = jnp.where(ok, g, 1.0)
    a_c = jnp.sqrt(gs / p1s)
    b_c = jnp.sqrt(gs / p2s)
    x_c = origin[0] - p3 / (2.0 * p1s)
    y_c = origin[1] - p4 / (2.0 * p2s)
    ellipse = jnp.where(ok, jnp.stack([x_c, y_c, a_c, b_c]), jnp.stack([origin[0], origin[1], 1.0, 1.0]))
    return ellipse, ok


def ellipse_residual(ellipse, xy):
    """Algebraic residual ``(x−x_c)²/a_c² + (y−y_c)²/b_c² − 1`` of points ``xy (..., 2)``."""
    x_c, y_c, a_c, b_c = ellipse
    return ((xy[..., 0] - x_c) / a_c) ** 2 + ((xy[..., 1] - y_c) / b_c) ** 2 - 1.0


def _z5_crossings(params: PlannerParams, c_p, lesion):
    """Azimuths (2,) where the curve crosses z = z5, and whether both exist."""
    k = cone_slope(params.alpha)
    r5 = (params.z5 - lesion[2]) / k
    theta = _azimuths(_GRID_M56, r5.dtype)
    g = lambda t: curve_radius(params, c_p, lesion, t) - r5  # noqa: E731
    gv = jax.vmap(g)(theta)
    gn = jnp.roll(gv, -1)
    change = (gv < 0) != (gn < 0)  # crossing inside [θ_i, θ_{i+1}] (circularly)
    n_change = jnp.sum(change)
    idx = jnp.arange(_GRID_M56)
    first = jnp.argmax(change)
    last = _GRID_M56 - 1 - jnp.argmax(change[::-1])
    dt = 2.0 * jnp.pi / _GRID_M56

    def refine(i):
        lo = theta[i]
        hi = lo + dt
        glo = g(lo)

        def body(_, lh):
            lo, hi, glo = lh
            mid = 0.5 * (lo + hi)
            gm = g(mid)
            same = (gm < 0) == (glo < 0)
            return (jnp.where(same, mid, lo), jnp.where(same, hi, mid), jnp.where(same, gm, glo))

        lo, hi, _ = jax.lax.fori_loop(0, _BISECT_ITERS, body, (lo, hi, glo))
        return 0.5 * (lo + hi)

    del idx
    thetas = jnp.stack([refine(first), refine(last)])
    return thetas, (n_change == 2) & (r5 > 0)


# ----------------------------------------------------------------------------- crank / base


def crank_ok(a2, a3, a4, l):
    """True iff o3o4 is a crank of the four-bar o1-o2-o3-o4 with ground ``l`` (Eqs. 8–10).

    Exact (Grashof) form: the dyad (a2, a3) closes for every crank angle, i.e.
    ``l + a4 ≤ a2 + a3`` and ``|l − a4| ≥ |a2 − a3|``, with l > 0.
    """
    return (l > 0) & (l + a4 <= a2 + a3) & (jnp.abs(l - a4) >= jnp.abs(a2 - a3))


def l_max(a2, a3, a4):
    """Largest ground length l with o3o4 a crank; 0 when no l works.

    The admissible set is ``[a4 + |a2−a3|, a2 + a3 − a4] ∪ (0, min(a4 − |a2−a3|, a2 + a3 − a4)]``;
    for the paper's links it is ``(0, a2 + a3 − a4] = (0, 0.29]`` m.
    """
    d = jnp.abs(a2 - a3)
    upper = a2 + a3 - a4
    high_ok = a4 + d <= upper
    low_upper = jnp.minimum(a4 - d, upper)
    return jnp.where(high_ok, upper, jnp.where(low_upper > 0, low_upper, 0.0))


def in_base_range(params: PlannerParams, ellipse, lmax, base_xy):
    """Membership of ``base_xy (..., 2)`` in the allowable base range (paper Eq. 11 ∩ room)."""
    x_c, y_c, a_c, b_c = ellipse
    grown = ((base_xy[..., 0] - x_c) / (a_c + lmax)) ** 2 + ((base_xy[..., 1] - y_c) / (b_c + lmax)) ** 2
    return (grown <= 1.0) & (base_xy[..., 0] > params.x_min)


# ----------------------------------------------------------------------------- plan


def _ellipse_ray(ellipse, origin, theta):
    """Point of the ellipse along the ray from ``origin`` (inside) at azimuth θ."""
    x_c, y_c, a_c, b_c = ellipse
    c, s = jnp.cos(theta), jnp.sin(theta)
    ox, oy = (origin[0] - x_c) / a_c, (origin[1] - y_c) / b_c
    dx, dy = c / a_c, s / b_c
    A = dx**2 + dy**2
    B = 2.0 * (ox * dx + oy * dy)
    C = ox**2 + oy**2 - 1.0
    disc = safe_sqrt(B**2 - 4.0 * A * C)
    t = jnp.clip((-B + disc) / (2.0 * A), 0.0, None)
    return jnp.stack([origin[0] + t * c, origin[1] + t * s], -1)


def plan(params: PlannerParams, lesion, *, n_azimuth: int = 720, curve: str = "exact") -> Plan:
    """Optimum incision and entry angle for one lesion ``(3,)`` (paper Sect. 3.6).

    ``n_azimuth`` (static) samples the candidate curve; ``curve`` (static) is ``"exact"``
    or ``"ellipse"`` (plan on the paper's fitted projection ellipse). Pure and jittable;
    vmap over lesions and/or params. The lesion is cast to, and the plan computed in,
    :func:`float_dtype` of ``params``.
    """
    if curve not in ("exact", "ellipse"):
        raise InputError(f"curve: got {curve!r}, allowed 'exact' or 'ellipse'")
    dtype = float_dtype(params)
    lesion = jnp.asarray(lesion, dtype)
    c_p = solve_c_p(params.a_p, params.b_p, params.h, params.gas_volume).astype(dtype)
    lesion_inside = inside_abdomen(params.a_p, params.b_p, c_p, lesion)

    # six points and the paper's ellipse fit
    theta4 = jnp.array([0.0, jnp.pi, 0.5 * jnp.pi, 1.5 * jnp.pi], dtype)
    theta56, verify_ok = _z5_crossings(params, c_p, lesion)
    pts6 = jax.vmap(lambda t: curve_point(params, c_p, lesion, t))(jnp.concatenate([theta4, theta56]))
    ellipse, fit_ok = fit_ellipse(pts6[:4, :2], lesion[:2])
    residuals = jnp.where(verify_ok, ellipse_residual(ellipse, pts6[4:, :2]), 0.0)
    lmax = l_max(params.a2, params.a3, params.a4)
    footprint = (params.base_xy[0] / params.a_p) ** 2 + (params.base_xy[1] / params.b_p) ** 2
    base_ok = in_base_range(params, ellipse, lmax, params.base_xy) & fit_ok & (footprint > 1.0)

    # candidate incisions on the azimuth grid
    theta = _azimuths(n_azimuth, dtype)
    if curve == "exact":
        pts = jax.vmap(lambda t: curve_point(params, c_p, lesion, t))(theta)
    else:
        xy = jax.vmap(lambda t: _ellipse_ray(ellipse, lesion[:2], t))(theta)
        rho = jnp.linalg.norm(xy - lesion[:2], axis=-1)
        pts = jnp.concatenate([xy, (lesion[2] + cone_slope(params.alpha) * rho)[:, None]], axis=1)
    offset = lesion - pts
    depth = _safe_norm(offset)
    axis = offset / jnp.maximum(depth, 1e-12)[:, None]
    normal = params.normal / jnp.maximum(_safe_norm(params.normal), 1e-12)
    # β = angle between the line and **a**; atan2 form: accurate near 0 and a finite gradient
    sin_b, cos_b = _safe_norm(jnp.cross(axis, normal)), jnp.abs(axis @ normal)
    defined = depth > 0  # a zero-length placeholder axis has no angle: atan2(0, 0) → 0 with zero gradient
    beta = jnp.where(defined, jnp.arctan2(sin_b, jnp.where(defined, cos_b, 1.0)), 0.0)
    ground = _safe_norm(pts[:, :2] - params.base_xy)
    in_range = (depth <= params.d7_max) & (depth >= params.d_min) & (depth > 0)
    reach = crank_ok(params.a2, params.a3, params.a4, ground)
    admissible = in_range & reach & lesion_inside

    # minimum β, deterministic tie-break (middle of the tie arc)
    beta_min = jnp.min(jnp.where(admissible, beta, jnp.inf))
    tie = admissible & (beta <= beta_min + _TIE_TOL)
    n_tie = jnp.sum(tie)
    cs = jnp.stack([jnp.cos(theta), jnp.sin(theta)], -1)
    mean_dir = jnp.sum(jnp.where(tie[:, None], cs, 0.0), axis=0) / jnp.maximum(n_tie, 1)
    has_dir = jnp.linalg.norm(mean_dir) > 1e-3
    mean_theta = jnp.arctan2(mean_dir[1], mean_dir[0])
    ang = jnp.abs(jnp.angle(jnp.exp(1j * (theta - mean_theta))))
    # An arc with an even number of samples has its middle exactly between two samples;
    # quantise the distance to quarter samples (offset by half a bin) so rounding noise
    # cannot pick differently under jit, vmap or another backend: argmin then takes the
    # lower index of the two.
    ang = jnp.floor(ang / (0.25 * 2.0 * jnp.pi / n_azimuth) + 0.5)
    key = jnp.where(has_dir, ang, ground)
    # infeasible placeholder: the candidate nearest the base (finite, deterministic)
    any_adm = jnp.any(admissible)
    key = jnp.where(any_adm, jnp.where(tie, key, jnp.inf), ground)
    i = jnp.argmin(key)

    feasible = lesion_inside & base_ok & any_adm
    reason = jnp.select(
        [~lesion_inside, ~base_ok, ~jnp.any(in_range), ~any_adm],
        [Reason.LESION_OUTSIDE, Reason.BASE_OUTSIDE_RANGE, Reason.OUT_OF_INSERTION_RANGE, Reason.OUT_OF_BASE_REACH],
        Reason.OK,
    ).astype(jnp.int32)
    safe_axis = jnp.where(depth[i] > 0, axis[i], jnp.array([0.0, 0.0, -1.0], dtype))
    return Plan(
        lesion=lesion,
        incision=pts[i],
        base=jnp.concatenate([params.base_xy, params.base_z[None]]),
        axis=safe_axis,
        beta=beta[i],
        depth=depth[i],
        horizontal_distance=_safe_norm(pts[i, :2] - lesion[:2]),
        theta=theta[i],
        feasible=feasible,
        reason=reason,
        c_p=c_p,
        ellipse=ellipse,
        fit_ok=fit_ok,
        fit_points=pts6,
        fit_residuals=residuals,
        verify_ok=verify_ok,
        l_max=lmax,
        base_in_range=base_ok,
        n_admissible=jnp.sum(admissible).astype(jnp.int32),
    )


# ----------------------------------------------------------------------------- validation


# Physically sensible ranges of the user-set sizes (docs/INPUTS.md): (low, high, unit).
# A human abdomen and a bedside arm: every length in [1 cm, 1 m], the insufflated gas
# in [0.1 L, 20 L] (clinical pneumoperitoneum is 3-6 L), the base and the room's free
# area within 5 m of the patient's centre.  ``validate`` and ``lapjax plan`` enforce them.
BOUNDS: dict[str, tuple[float, float, str]] = {
    "a_p": (0.01, 1.0, "m"), "b_p": (0.01, 1.0, "m"), "h": (0.01, 1.0, "m"),
    "gas_volume": (1e-4, 0.02, "m³"), "a2": (0.01, 1.0, "m"), "a3": (0.01, 1.0, "m"),
    "a4": (0.01, 1.0, "m"), "d7_max": (0.01, 1.0, "m"), "d_min": (0.01, 1.0, "m"),
    "z5": (0.01, 1.0, "m"), "base_xy": (-5.0, 5.0, "m"), "x_min": (-5.0, 5.0, "m"),
}


def validate(params: PlannerParams, lesion=None) -> None:
    """Check user input at the Python boundary; raise :class:`InputError` naming the value.

    Works on a single (unbatched) ``PlannerParams``. Checks: finite values, sizes within
    :data:`BOUNDS` (lengths 0.01..1 m, gas volume 1e-4..0.02 m³, base and x_min within
    ±5 m), α in (0°, 90°), d_min < d7_max, a non-zero normal, links with a crank, base
    outside the body and in the room's free area, and (if given) a finite lesion strictly
    inside the abdomen with the verification plane above it and below the dome's top
    (lesion z < z5 < c_p).
    """
    g = {k: np.asarray(getattr(params, k), np.float64) for k in params.__dataclass_fields__}
    for k, v in g.items():
        if not np.all(np.isfinite(v)):
            raise InputError(f"{k}: got {v.tolist()}, allowed finite values")
    names = {"a_p": "patient half-width a_p", "b_p": "patient half-length b_p", "h": "thickness h",
             "gas_volume": "gas volume", "a2": "link a2", "a3": "link a3", "a4": "link a4",
             "d7_max": "insertion range d7_max", "d_min": "viewing distance d_min",
             "z5": "verification plane z5", "base_xy": "base P_b (x, y)",
             "x_min": "room free area x_min"}
    for k, (lo, hi, unit) in BOUNDS.items():
        for x in np.atleast_1d(g[k]):
            if not lo - 1e-6 * abs(lo) <= x <= hi + 1e-6 * abs(hi):  # float32-stored bounds pass
                raise InputError(f"{names[k]}: got {float(x):g} {unit}, allowed {lo:g}..{hi:g} {unit}")
    if g["d_min"] >= g["d7_max"]:
        raise InputError(f"insertion range d7_max: got {float(g['d7_max']):g} m, allowed > the "
                         f"viewing distance d_min = {float(g['d_min']):g} m")
    if not 0.0 < g["alpha"] < math.pi / 2:
        raise InputError(f"alpha: got {math.degrees(float(g['alpha'])):g} deg, allowed (0, 90) deg")
    if np.linalg.norm(g["normal"]) < 1e-9:
        raise InputError("lesion-plane normal: got the zero vector, allowed a non-zero vector")
    if float(l_max(g["a2"], g["a3"], g["a4"])) <= 0:
        raise InputError(
            f"links a2, a3, a4: got {g['a2']:g}, {g['a3']:g}, {g['a4']:g} m, allowed links with a "
            "crank: l + a4 <= a2 + a3 and |l - a4| >= |a2 - a3| for some ground length l > 0 "
            "(no ground length makes o3o4 a crank)"
        )
    bx, by = g["base_xy"]
    if (bx / g["a_p"]) ** 2 + (by / g["b_p"]) ** 2 <= 1.0:
        raise InputError(f"base P_b (x, y): got ({bx:g}, {by:g}) m, allowed outside the patient's "
                         "footprint, x²/a_p² + y²/b_p² > 1 (it is inside the patient's footprint)")
    if bx <= g["x_min"]:
        raise InputError(f"base x: got {bx:g} m, allowed x > x_min = {g['x_min']:g} m (the room's "
                         "free area)")
    if lesion is not None:
        les = np.asarray(lesion, np.float64)
        if les.shape != (3,):
            raise InputError(f"lesion: got shape {les.shape}, allowed 3 coordinates (x, y, z)")
        if not np.all(np.isfinite(les)):
            raise InputError(f"lesion: got {les.tolist()}, allowed finite coordinates")
        c_p = float(solve_c_p(g["a_p"], g["b_p"], g["h"], g["gas_volume"]))
        wv = (les[0] / g["a_p"]) ** 2 + (les[1] / g["b_p"]) ** 2 + (les[2] / c_p) ** 2
        if wv >= 1.0 or les[2] < 0:
            raise InputError(
                f"lesion: got {tuple(round(float(v), 6) for v in les)} m, allowed z >= 0 and "
                f"x²/a_p² + y²/b_p² + z²/c_p² < 1 with c_p = {c_p:.4f} m (the point is outside "
                "the abdomen)"
            )
        if not les[2] < g["z5"] < c_p:
            raise InputError(
                f"verification plane z5: got {float(g['z5']):g} m, allowed between the lesion's "
                f"z = {les[2]:g} m and the top of the abdomen c_p = {c_p:.4f} m")


def plan_many(params: PlannerParams, lesions, *, chunk: int = 4096, n_azimuth: int = 720,
              curve: str = "exact") -> Plan:
    """:func:`plan` of a batch of lesions ``(N, 3)`` at the best per-lesion rate.

    ``vmap(plan)`` over N lesions materialises ``(N, n_azimuth)`` intermediates; past a
    few thousand lesions they outgrow the caches and the per-lesion rate falls
    (``lapjax bench planner`` shows it).  This plans ``chunk`` lesions at a time under
    ``vmap`` and loops over the chunks with ``lax.map`` (the last chunk padded with a
    copy of the first lesion and the padding dropped), so the working set stays the
    size of one chunk.  Same results as ``vmap(plan)`` (it is the same function per
    lesion); jittable. The lesions are cast to :func:`float_dtype` of ``params``.
    """
    lesions = jnp.asarray(lesions, float_dtype(params))
    n = lesions.shape[0]
    if n <= chunk:
        return jax.vmap(lambda l: plan(params, l, n_azimuth=n_azimuth, curve=curve))(lesions)
    k = -(-n // chunk)
    pad = k * chunk - n
    padded = jnp.concatenate([lesions, jnp.broadcast_to(lesions[:1], (pad, 3))]) if pad else lesions
    one = jax.vmap(lambda l: plan(params, l, n_azimuth=n_azimuth, curve=curve))
    out = jax.lax.map(one, padded.reshape(k, chunk, 3))
    return jax.tree.map(lambda x: x.reshape((k * chunk,) + x.shape[2:])[:n], out)
