"""Kinematics vs float64 NumPy re-derivations and FK∘IK / IK∘FK round trips."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st

from lapjax.model import kinematics

LINKS = np.array([0.22, 0.22, 0.15])
angles = st.floats(-3.14159, 3.14159, allow_nan=False)
coords = st.floats(-0.5, 0.5, allow_nan=False)
lengths = st.floats(0.05, 0.4, allow_nan=False)

_fk = jax.jit(kinematics.forward)
_ik = jax.jit(kinematics.inverse)


def _ref_fk(q, base, links, L):
    """float64 complex-number chain: z_{k+1} = z_k + a_k exp(i sum q)."""
    b = complex(base[0], base[1])
    phases = np.cumsum(np.asarray(q, np.float64))
    pts = [b]
    for a, ph in zip(links, phases):
        pts.append(pts[-1] + a * np.exp(1j * ph))
    pts.append(pts[-1] + L * np.exp(1j * phases[-1]))
    return np.array([[p.real, p.imag] for p in pts]), phases[-1]


def _angle_diff(a, b):
    return np.abs(np.angle(np.exp(1j * (np.asarray(a, np.float64) - np.asarray(b, np.float64)))))


@settings(max_examples=60, deadline=None)
@given(st.tuples(angles, angles, angles), st.tuples(coords, coords), st.tuples(lengths, lengths, lengths),
       st.floats(0.0, 0.2))
def test_forward_matches_float64(q, base, links, L):
    pose = _fk(jnp.array(q), jnp.array(base), jnp.array(links), jnp.float32(L))
    ref, heading = _ref_fk(q, base, links, L)
    got = np.stack([pose.base, pose.elbow1, pose.elbow2, pose.fixed_point, pose.tip])
    np.testing.assert_allclose(got, ref, atol=5e-6)
    assert _angle_diff(pose.heading, heading) < 1e-5
    assert -np.pi <= float(pose.heading) < np.pi


@settings(max_examples=80, deadline=None)
@given(st.tuples(angles, angles, angles), st.tuples(coords, coords), st.tuples(lengths, lengths, lengths))
# found by hypothesis: a fully stretched elbow (q2 = 0) far from the origin, where float32
# rounding of r^2 put cos q2 at 1 + 2e-6
@example(q=(0.01, 0.0, 0.25), base=(0.5, 0.0), links=(0.26282632876872375, 0.12486903596263371, 0.25))
def test_ik_of_fk_round_trip(q, base, links):
    """IK of an FK pose: both branches reproduce the pose (float64 FK), one is q itself."""
    ref, heading = _ref_fk(q, base, links, 0.0)
    sol = _ik(jnp.array(ref[3], jnp.float32), jnp.float32(heading), jnp.array(base), jnp.array(links))
    assert bool(sol.reachable)
    qs = np.asarray(sol.q, np.float64)
    assert np.all(np.isfinite(qs))
    assert np.sin(qs[0, 1]) >= -1e-6 and np.sin(qs[1, 1]) <= 1e-6  # elbow up / down
    for branch in qs:
        got, h = _ref_fk(branch, base, links, 0.0)
        # float32 arccos near a stretched/folded elbow loses ~sqrt(eps) in angle
        np.testing.assert_allclose(got[3], ref[3], atol=2e-4 * sum(links))
        assert _angle_diff(h, heading) < 1e-4
    err = [np.max(_angle_diff(branch, q)) for branch in qs]
    reach = np.hypot(*(ref[2] - np.asarray(base)))
    if abs(np.sin(q[1])) > 1e-2 and reach > 1e-3:  # away from singular (stretched/folded) poses
        assert min(err) < 1e-3


@settings(max_examples=60, deadline=None)
@given(st.tuples(coords, coords), angles)
def test_fk_of_ik_round_trip(target, heading):
    """A target pose: reachable iff the wrist lies in the 2-R annulus (float64), then FK hits it."""
    base = np.array([0.1, -0.05])
    t = np.asarray(target, np.float64)
    wrist = t - LINKS[2] * np.array([np.cos(heading), np.sin(heading)])
    r = np.linalg.norm(wrist - base)
    sol = _ik(jnp.array(t, jnp.float32), jnp.float32(heading), jnp.array(base, jnp.float32), jnp.array(LINKS))
    assert np.all(np.isfinite(np.asarray(sol.q)))
    inside = abs(LINKS[0] - LINKS[1]) <= r <= LINKS[0] + LINKS[1]
    if abs(r - (LINKS[0] + LINKS[1])) > 1e-4:  # skip the float32 boundary shell
        assert bool(sol.reachable) == inside
    if inside and r < LINKS[0] + LINKS[1] - 1e-4:
        for branch in np.asarray(sol.q, np.float64):
            got, h = _ref_fk(branch, base, LINKS, 0.0)
            np.testing.assert_allclose(got[3], t, atol=5e-5)
            assert _angle_diff(h, heading) < 1e-4


def test_unreachable_is_flagged_and_finite():
    sol = _ik(jnp.array([2.0, 0.0]), jnp.float32(0.3), jnp.zeros(2), jnp.array(LINKS))
    assert not bool(sol.reachable)
    assert np.all(np.isfinite(np.asarray(sol.q)))


def test_wrap_angle():
    x = jnp.array([-np.pi, np.pi, 3 * np.pi + 0.1, -0.2, 7.0])
    got = np.asarray(kinematics.wrap_angle(x), np.float64)
    ref = np.angle(np.exp(1j * np.asarray(x, np.float64)))
    pi32 = float(np.float32(np.pi))  # the float32 pi sits just above the float64 one
    assert np.all((got >= -pi32) & (got < pi32))
    assert np.all(_angle_diff(got, ref) < 1e-6)


@settings(max_examples=40, deadline=None)
@given(st.tuples(angles, angles, angles), st.tuples(angles, angles, angles), st.floats(0.01, 0.2))
def test_steps_between_is_the_brute_force_minimum(q0, q1, step):
    """Smallest k such that every joint's circular gap is within k * step (float64 brute force)."""
    gap = _angle_diff(q1, q0)
    k = 0
    while np.any(gap > k * step * (1 + 1e-5)):
        k += 1
    got = int(kinematics.steps_between(jnp.array(q0), jnp.array(q1), jnp.float32(step)))
    assert abs(got - k) <= (1 if np.any(np.abs(gap / step - np.round(gap / step)) < 1e-4) else 0)


def test_min_steps_picks_the_nearer_branch():
    base = np.array([0.0, 0.0])
    q_true = np.array([0.4, 1.0, -0.7])
    ref, heading = _ref_fk(q_true, base, LINKS, 0.0)
    sol = _ik(jnp.array(ref[3], jnp.float32), jnp.float32(heading), jnp.array(base), jnp.array(LINKS))
    q0 = jnp.array(q_true + np.array([0.3, -0.1, 0.05]))
    n, branch = kinematics.min_steps(q0, jnp.array(ref[3], jnp.float32), jnp.float32(heading),
                                     jnp.array(base), jnp.array(LINKS), jnp.float32(0.05))
    per_branch = [int(np.ceil(np.max(_angle_diff(b, q0)) / 0.05 - 1e-6)) for b in np.asarray(sol.q)]
    assert int(n) == min(per_branch) == 6
    assert int(branch) == int(np.argmin(per_branch))
