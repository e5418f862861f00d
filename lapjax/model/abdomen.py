"""Pneumoperitoneum model: the insufflated abdominal wall as an ellipsoid (paper Sect. 3.2).

Frame ``o_p-x_p y_p z_p``: x mediolateral, y superior–inferior, z anteroposterior
(up, out of the patient). The abdominal wall is the upper half of

    x²/a_p² + y²/b_p² + z²/c_p² = 1                                   (paper Eq. 1)

with ``a_p, b_p`` from the chest width and length and ``c_p`` solved from the gas
volume V that fills the dome above the body thickness ``h`` (paper Eq. 2):

    V = π a_p b_p (2/3 c_p − h + h³ / (3 c_p²)).

All functions are pure, float32 by default, and safe under ``jit``/``vmap``/``grad``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

_NEWTON_ITERS = 40


def gas_volume(a_p, b_p, h, c_p):
    """Gas volume of the dome above z = h for a wall with semi-axis c_p (paper Eq. 2)."""
    return jnp.pi * a_p * b_p * (2.0 / 3.0 * c_p - h + h**3 / (3.0 * c_p**2))


def solve_c_p(a_p, b_p, h, volume):
    """Solve paper Eq. 2 for the ellipsoid's vertical semi-axis ``c_p > h``.

    Write ``f(c) = 2c/3 − h + h³/(3c²) − V/(π a_p b_p)``. On c > h, ``f`` is strictly
    increasing (f' = 2/3 (1 − h³/c³) > 0) and convex (f'' = 2h³/c⁴ > 0) with f(h) = 0,
    so the root is unique; and since ``f(c) ≥ 2c/3 − h − V'`` the start
    ``c₀ = 1.5 (h + V')`` lies at or above it. Newton's method from the right of a
    convex increasing function decreases monotonically onto the root, so a fixed
    number of iterations is enough and never leaves c > h.

    The derivative is by the implicit function theorem: one last Newton step is taken
    on a ``stop_gradient`` of the converged root, whose gradient with respect to the
    inputs is exactly ``−∂f/∂θ / f'(c)``.
    """
    a_p, b_p, h, volume = (jnp.asarray(v, jnp.result_type(float)) for v in (a_p, b_p, h, volume))
    v_red = volume / (jnp.pi * a_p * b_p)

    def f(c):
        return 2.0 / 3.0 * c - h + h**3 / (3.0 * c**2) - v_red

    def fprime(c):
        return 2.0 / 3.0 * (1.0 - h**3 / c**3)

    def newton(_, c):
        c_new = c - f(c) / fprime(c)
        # guard the float32 end game: the iterate can touch the root from below by one ulp
        return jnp.maximum(c_new, h * (1.0 + 1e-6))

    c0 = 1.5 * (h + v_red)
    c = jax.lax.fori_loop(0, _NEWTON_ITERS, newton, jax.lax.stop_gradient(c0))
    c = jax.lax.stop_gradient(c)
    return c - f(c) / fprime(c)


def wall_value(a_p, b_p, c_p, point):
    """``x²/a_p² + y²/b_p² + z²/c_p²`` of ``point (..., 3)``: < 1 inside, = 1 on the wall."""
    point = jnp.asarray(point)
    return (point[..., 0] / a_p) ** 2 + (point[..., 1] / b_p) ** 2 + (point[..., 2] / c_p) ** 2


def inside_abdomen(a_p, b_p, c_p, point):
    """True where ``point`` is strictly inside the insufflated abdomen (ellipsoid, z ≥ 0)."""
    point = jnp.asarray(point)
    return (wall_value(a_p, b_p, c_p, point) < 1.0) & (point[..., 2] >= 0.0)


def safe_sqrt(x):
    """``sqrt(max(x, 0))`` with a finite (zero) gradient where ``x ≤ 0``."""
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def wall_height(a_p, b_p, c_p, xy):
    """z of the wall above ``xy (..., 2)``; 0 outside the footprint (finite, never NaN)."""
    xy = jnp.asarray(xy)
    s = 1.0 - (xy[..., 0] / a_p) ** 2 - (xy[..., 1] / b_p) ** 2
    return c_p * safe_sqrt(s)
