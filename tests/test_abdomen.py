"""Abdomen model vs independent references (numeric integral, finite differences)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from scipy.integrate import quad

from lapjax.model.abdomen import gas_volume, inside_abdomen, solve_c_p, wall_height, wall_value

patients = st.tuples(
    st.floats(0.10, 0.22), st.floats(0.10, 0.22), st.floats(0.03, 0.16), st.floats(5e-4, 6e-3)
)


def _volume_by_integral(a, b, h, c):
    # dome above z = h: cross-section area π a b (1 − z²/c²)
    return quad(lambda z: math.pi * a * b * (1 - z**2 / c**2), h, c)[0]


def test_paper_c_p_matches_numeric_integral():
    c = float(solve_c_p(0.155, 0.145, 0.12, 3e-3))
    assert c > 0.12
    assert abs(_volume_by_integral(0.155, 0.145, 0.12, c) - 3e-3) < 1e-8
    assert abs(c - 0.22696) < 5e-5


@given(patients)
def test_c_p_solves_the_volume_integral(pt):
    a, b, h, v = pt
    c = float(jax.jit(solve_c_p)(a, b, h, v))
    assert c > h
    assert abs(_volume_by_integral(a, b, h, c) - v) / v < 1e-4


def test_c_p_gradient_matches_implicit_function_theorem():
    a, b, h, v = 0.155, 0.145, 0.12, 3e-3
    g = jax.grad(solve_c_p, argnums=3)(a, b, h, v)
    eps = 1e-4
    fd = (solve_c_p(a, b, h, v + eps) - solve_c_p(a, b, h, v - eps)) / (2 * eps)
    c = float(solve_c_p(a, b, h, v))
    ift = 1.0 / (math.pi * a * b * (2 / 3) * (1 - h**3 / c**3))  # dc/dV = 1 / (∂V/∂c)
    assert np.isclose(float(g), ift, rtol=1e-3)
    assert np.isclose(float(fd), ift, rtol=1e-3)


def test_gas_volume_inverts_solver():
    c = solve_c_p(0.16, 0.15, 0.1, 2.5e-3)
    assert np.isclose(float(gas_volume(0.16, 0.15, 0.1, c)), 2.5e-3, rtol=1e-5)


def test_wall_tests():
    c = 0.227
    assert bool(inside_abdomen(0.155, 0.145, c, jnp.array([0.0, 0.0, 0.1])))
    assert not bool(inside_abdomen(0.155, 0.145, c, jnp.array([0.2, 0.0, 0.1])))
    assert not bool(inside_abdomen(0.155, 0.145, c, jnp.array([0.0, 0.0, -0.01])))
    z = wall_height(0.155, 0.145, c, jnp.array([0.05, 0.04]))
    assert np.isclose(float(wall_value(0.155, 0.145, c, jnp.array([0.05, 0.04, z]))), 1.0, atol=1e-6)
    assert float(wall_height(0.155, 0.145, c, jnp.array([1.0, 1.0]))) == 0.0
