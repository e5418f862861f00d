"""Planner vs independent references: geometry properties, float64 re-derivations,
brute-force crank checks, the SciPy reference planner, and batching invariance."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from lapjax.model.abdomen import solve_c_p, wall_value
from lapjax.errors import InputError
from lapjax.model.planner import (
    PlannerParams,
    Reason,
    candidate_curve,
    crank_ok,
    curve_point,
    fit_ellipse,
    l_max,
    plan,
    validate,
)
from lapjax.model.reference import plan_ref

PAPER_LESION = jnp.array([0.035, 0.02, 0.03])
jplan = jax.jit(plan)
jcurve = jax.jit(candidate_curve, static_argnums=2)


@st.composite
def patient_and_lesion(draw):
    a_p = draw(st.floats(0.12, 0.20))
    b_p = draw(st.floats(0.12, 0.20))
    h = draw(st.floats(0.06, 0.14))
    vol = draw(st.floats(1.5e-3, 5e-3))
    alpha = math.radians(draw(st.floats(25.0, 65.0)))
    c_p = float(solve_c_p(a_p, b_p, h, vol))
    # lesion in the lower part of the abdomen, well inside the wall
    u = draw(st.floats(-0.5, 0.5))
    v = draw(st.floats(-0.5, 0.5))
    w = draw(st.floats(0.0, 0.3))
    params = PlannerParams.create(a_p=a_p, b_p=b_p, h=h, gas_volume=vol, alpha=alpha, base_xy=(a_p + 0.08, 0.0))
    return params, jnp.array([u * a_p, v * b_p, w * c_p], jnp.float32)


@given(patient_and_lesion())
def test_curve_points_lie_on_wall_and_cone(pl):
    params, lesion = pl
    c_p = solve_c_p(params.a_p, params.b_p, params.h, params.gas_volume)
    theta, pts, _ = jcurve(params, lesion, 64)
    pts64 = np.asarray(pts, np.float64)
    les = np.asarray(lesion, np.float64)
    a, b, c = (float(x) for x in (params.a_p, params.b_p, c_p))
    wall = (pts64[:, 0] / a) ** 2 + (pts64[:, 1] / b) ** 2 + (pts64[:, 2] / c) ** 2
    np.testing.assert_allclose(wall, 1.0, atol=1e-6)
    # cone of aperture π − 2α: every axis at inclination α to the horizontal
    rho = np.hypot(pts64[:, 0] - les[0], pts64[:, 1] - les[1])
    dz = pts64[:, 2] - les[2]
    np.testing.assert_allclose(dz, rho * math.tan(float(params.alpha)), atol=1e-6)
    assert np.all(dz > 0)  # upper nappe
    az = np.arctan2(pts64[:, 1] - les[1], pts64[:, 0] - les[0]) % (2 * np.pi)
    np.testing.assert_allclose(np.angle(np.exp(1j * (az - np.asarray(theta)))), 0.0, atol=1e-4)


def test_paper_cone_form_agrees_only_at_45_degrees():
    # the paper's printed equation (z−z_l)² = ρ²/tan²α agrees with the aperture π − 2α at α = 45° only
    for deg in (45.0, 30.0):
        params = PlannerParams.create(alpha=math.radians(deg))
        c_p = solve_c_p(params.a_p, params.b_p, params.h, params.gas_volume)
        pt = np.asarray(curve_point(params, c_p, PAPER_LESION, 0.3), np.float64)
        rho = np.hypot(*(pt[:2] - np.asarray(PAPER_LESION[:2])))
        dz = pt[2] - float(PAPER_LESION[2])
        paper_form = abs(dz**2 - rho**2 / math.tan(math.radians(deg)) ** 2)
        assert (paper_form < 1e-6) == (deg == 45.0)


def test_ellipse_fit_passes_through_its_four_points_and_residuals_match_float64():
    res = jplan(PlannerParams.paper(), PAPER_LESION)
    m = np.asarray(res.fit_points, np.float64)
    # float64 re-derivation of the 4x4 system in absolute coordinates
    M = np.stack([m[:4, 0] ** 2, m[:4, 1] ** 2, m[:4, 0], m[:4, 1], np.ones(4)], axis=1)
    # conic through 4 points with axis-aligned form: null space of the 4x5 system
    coef = np.linalg.svd(M)[2][-1]
    A, B, C, D, E = coef / coef[0]
    xc, yc = -C / (2 * A), -D / (2 * B)
    G = A * xc**2 + B * yc**2 - E
    ref = np.array([xc, yc, math.sqrt(G / A), math.sqrt(G / B)])
    np.testing.assert_allclose(np.asarray(res.ellipse), ref, atol=2e-6)
    x_c, y_c, a_c, b_c = ref
    on = ((m[:4, 0] - x_c) / a_c) ** 2 + ((m[:4, 1] - y_c) / b_c) ** 2
    np.testing.assert_allclose(on, 1.0, atol=1e-9)
    ref_res = ((m[4:, 0] - x_c) / a_c) ** 2 + ((m[4:, 1] - y_c) / b_c) ** 2 - 1
    np.testing.assert_allclose(np.asarray(res.fit_residuals), ref_res, atol=1e-5)
    # m1..m4 lie on the planes y = y_l, x = x_l; m5, m6 on z = z5
    np.testing.assert_allclose(m[:2, 1], 0.02, atol=1e-6)
    np.testing.assert_allclose(m[2:4, 0], 0.035, atol=1e-6)
    np.testing.assert_allclose(m[4:, 2], 0.15, atol=1e-5)
    assert bool(res.fit_ok) and bool(res.verify_ok)


def test_fit_ellipse_recovers_known_ellipse():
    x_c, y_c, a_c, b_c = 0.01, -0.02, 0.12, 0.09
    origin = jnp.array([0.03, 0.0])
    t = np.array([0.3, 1.9, 3.5, 5.0])
    pts = jnp.array(np.stack([x_c + a_c * np.cos(t), y_c + b_c * np.sin(t)], 1), jnp.float32)
    ell, ok = fit_ellipse(pts, origin)
    assert bool(ok)
    np.testing.assert_allclose(np.asarray(ell), [x_c, y_c, a_c, b_c], atol=1e-5)


def _brute_force_crank(a2, a3, a4, l, n=4000):
    """o3o4 turns a full revolution iff the dyad (a2, a3) closes at every crank angle."""
    phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
    o1 = np.array([-l, 0.0])  # o4 at the origin
    o3 = np.stack([a4 * np.cos(phi), a4 * np.sin(phi)], 1)
    d = np.linalg.norm(o3 - o1, axis=1)
    return bool(np.all((d <= a2 + a3) & (d >= abs(a2 - a3))))


def _grashof_crank(a2, a3, a4, l, tol=0.0):
    """Textbook Grashof: s + L ≤ p + q and the shortest link is the crank a4 or the ground l."""
    links = sorted([a2, a3, a4, l])
    s, L = links[0], links[-1]
    return (s + L <= links[1] + links[2] + tol) and min(a2, a3, a4, l) >= min(a4, l) - tol


@given(st.lists(st.floats(0.05, 0.4), min_size=4, max_size=4))
def test_crank_test_agrees_with_brute_force_and_grashof(links):
    a2, a3, a4, l = links
    margins = [abs(l + a4 - a2 - a3), abs(abs(l - a4) - abs(a2 - a3))]
    if min(margins) < 1e-3:  # stay off the change-point boundary where a grid check is ambiguous
        return
    ours = bool(crank_ok(jnp.float32(a2), jnp.float32(a3), jnp.float32(a4), jnp.float32(l)))
    assert ours == _brute_force_crank(a2, a3, a4, l)
    assert ours == _grashof_crank(a2, a3, a4, l)


@given(st.lists(st.floats(0.05, 0.4), min_size=3, max_size=3))
def test_l_max_is_the_largest_crank_ground_length(links):
    a2, a3, a4 = links
    lm = float(l_max(a2, a3, a4))
    grid = np.linspace(1e-4, 1.0, 20001)
    ok = np.array([_grashof_crank(a2, a3, a4, l) for l in grid])
    assert not np.any(ok & (grid > lm + 1e-6))  # nothing larger is a crank
    if lm > 0:
        assert _grashof_crank(a2, a3, a4, lm, tol=1e-6)  # and l_max itself is (up to float32)
    else:
        assert not ok.any()


def test_paper_links_l_max_and_paper_cases():
    a2 = a3 = 0.22
    a4 = 0.15
    assert np.isclose(float(l_max(a2, a3, a4)), a2 + a3 - a4)
    # the paper's three cases (Eqs. 8-10) for a2 = a3 cover (0, a2 + a3 − a4]
    for l in np.linspace(0.001, 0.4, 400):
        case1 = a2 <= l <= a2 + a3 - a4
        case2 = 0 < l <= min(a4, a3 + a4 - a2)
        case3 = max(a4, a2 + a4 - a3) < l < a2
        assert bool(crank_ok(a2, a3, a4, jnp.float32(l))) == (case1 or case2 or case3)


def test_paper_example_reproduces_the_planning_quantities():
    res = jplan(PlannerParams.paper(), PAPER_LESION)
    ref = plan_ref(PlannerParams.paper(), np.asarray(PAPER_LESION, np.float64))
    assert bool(res.feasible) and int(res.reason) == Reason.OK
    assert abs(float(res.c_p) - ref.c_p) < 1e-6
    np.testing.assert_allclose(np.asarray(res.ellipse), ref.ellipse, atol=1e-5)
    np.testing.assert_allclose(np.asarray(res.fit_residuals), ref.fit_residuals, atol=1e-5)
    # the admissible arc's ends can differ by one azimuth sample between float32 and float64,
    # which moves the arc's middle by at most one sample (0.5°)
    assert abs(int(res.n_admissible) - ref.n_admissible) <= 2
    assert abs(np.angle(np.exp(1j * (float(res.theta) - ref.theta)))) <= 2 * np.pi / 720 + 1e-6
    np.testing.assert_allclose(np.asarray(res.incision), ref.incision, atol=1.5e-3)
    assert abs(float(res.l_max) - 0.29) < 1e-6
    # geometry of the answer: on the wall, depth within d7, β = π/2 − α for a vertical normal
    assert abs(float(wall_value(0.155, 0.145, res.c_p, res.incision)) - 1) < 1e-5
    assert float(res.depth) <= 0.32
    assert abs(float(res.beta) - math.pi / 4) < 1e-5
    np.testing.assert_allclose(
        np.asarray(res.axis), (np.asarray(PAPER_LESION) - np.asarray(res.incision)) / float(res.depth), atol=1e-6
    )
    assert abs(float(jnp.linalg.norm(res.incision[:2] - res.base[:2]))) <= 0.29


@given(patient_and_lesion(), st.floats(-0.6, 0.6), st.floats(-0.6, 0.6))
def test_plan_matches_scipy_reference(pl, nx, ny):
    params, lesion = pl
    n = np.array([nx, ny, 1.0])
    params = params.replace(normal=jnp.asarray(n / np.linalg.norm(n), jnp.float32))
    res = jplan(params, lesion)
    ref = plan_ref(params, np.asarray(lesion, np.float64))
    assert bool(res.feasible) == ref.feasible
    assert abs(int(res.n_admissible) - ref.n_admissible) <= 2
    assert abs(float(res.c_p) - ref.c_p) < 1e-6
    if ref.feasible:
        # β is the optimum up to float32 ties; the incision agrees when the choice is unambiguous
        assert abs(float(res.beta) - ref.beta) < 2e-4
        if abs(float(res.theta) - ref.theta) < 1e-6:
            np.testing.assert_allclose(np.asarray(res.incision), ref.incision, atol=2e-5)


def test_vmap_and_jit_equal_unbatched_calls():
    key = jax.random.PRNGKey(3)
    lesions = jax.random.uniform(key, (16, 3), minval=jnp.array([-0.08, -0.08, 0.0]), maxval=jnp.array([0.08, 0.08, 0.08]))
    params = PlannerParams.paper()
    batched = jax.jit(jax.vmap(plan, in_axes=(None, 0)))(params, lesions)
    for i in range(4):
        one = plan(params, lesions[i])
        for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(batched)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b)[i], rtol=1e-5, atol=1e-6)
    # vmap over params: patients differ
    sizes = jnp.array([0.14, 0.155, 0.17])
    pb = jax.vmap(lambda a: PlannerParams.paper().replace(a_p=a))(sizes)
    per_patient = jax.jit(jax.vmap(plan, in_axes=(0, None)))(pb, PAPER_LESION)
    for i, a in enumerate(np.asarray(sizes)):
        one = jplan(PlannerParams.paper().replace(a_p=jnp.float32(a)), PAPER_LESION)
        np.testing.assert_allclose(np.asarray(per_patient.incision[i]), np.asarray(one.incision), atol=1e-6)
        np.testing.assert_allclose(np.asarray(per_patient.c_p[i]), np.asarray(one.c_p), rtol=1e-6)


def test_many_lesions_finite_including_infeasible():
    key = jax.random.PRNGKey(0)
    # a box larger than the abdomen: many lesions are outside or unreachable
    lesions = jax.random.uniform(key, (20000, 3), minval=-0.3, maxval=0.3)
    out = jax.jit(jax.vmap(plan, in_axes=(None, 0)))(PlannerParams.paper(), lesions)
    for leaf in jax.tree.leaves(out):
        assert bool(jnp.all(jnp.isfinite(leaf)))
    feas = np.asarray(out.feasible)
    reason = np.asarray(out.reason)
    assert 0 < feas.sum() < len(feas)
    assert np.all((reason == 0) == feas)
    assert np.all(reason[~feas] > 0)
    assert set(np.unique(reason)) >= {Reason.OK, Reason.LESION_OUTSIDE}


def test_infeasible_cases_are_flagged():
    p = PlannerParams.paper()
    outside = jplan(p, jnp.array([0.3, 0.0, 0.05]))
    assert not bool(outside.feasible) and int(outside.reason) == Reason.LESION_OUTSIDE
    short = jplan(p.replace(d7_max=jnp.float32(0.05)), PAPER_LESION)
    assert not bool(short.feasible) and int(short.reason) == Reason.OUT_OF_INSERTION_RANGE
    far = jplan(p.replace(base_xy=jnp.array([0.5, -0.02], jnp.float32)), PAPER_LESION)
    assert not bool(far.feasible) and int(far.reason) == Reason.BASE_OUTSIDE_RANGE
    # the base is in the (fitted-ellipse) range but the crank cannot reach any in-range incision
    tight = jplan(p.replace(d7_max=jnp.float32(0.135), base_xy=jnp.array([0.16, -0.30], jnp.float32)), PAPER_LESION)
    assert not bool(tight.feasible) and int(tight.reason) == Reason.OUT_OF_BASE_REACH


def test_ellipse_curve_mode_plans_near_exact():
    p = PlannerParams.paper()
    exact = jplan(p, PAPER_LESION)
    ell = jax.jit(lambda p, l: plan(p, l, curve="ellipse"))(p, PAPER_LESION)
    assert bool(ell.feasible)
    assert float(jnp.linalg.norm(ell.incision - exact.incision)) < 0.01  # fit error is mm-scale


def test_plan_is_differentiable_in_patient_parameters():
    g = jax.grad(lambda v: plan(PlannerParams.paper().replace(gas_volume=v), PAPER_LESION).incision[2])(
        jnp.float32(3e-3)
    )
    assert bool(jnp.isfinite(g)) and float(g) > 0  # more gas lifts the wall


@pytest.mark.parametrize(
    "change, lesion, match",
    [
        ({"alpha": 0.0}, PAPER_LESION, "alpha"),
        ({"alpha": math.pi / 2}, PAPER_LESION, "alpha"),
        ({"a_p": -0.1}, PAPER_LESION, "a_p"),
        ({"gas_volume": 0.0}, PAPER_LESION, "gas volume"),
        ({"a2": 0.05, "a3": 0.3, "a4": 0.2}, PAPER_LESION, "crank"),
        ({"base_xy": (0.05, 0.0)}, PAPER_LESION, "inside the patient"),
        ({}, (0.3, 0.0, 0.05), "outside the abdomen"),
        ({}, (float("nan"), 0.0, 0.05), "finite"),
    ],
)
def test_validate_rejects_bad_input(change, lesion, match):
    p = PlannerParams.create(**change)
    with pytest.raises(InputError, match=match):
        validate(p, lesion)


def test_validate_accepts_paper():
    validate(PlannerParams.paper(), PAPER_LESION)


def test_gradients_stay_finite_with_infeasible_lesions_in_the_batch():
    les = jnp.array([[0.035, 0.02, 0.03], [0.3, 0.0, 0.05], [0.0, 0.0, -0.02]])

    def total_depth(v):
        out = jax.vmap(plan, in_axes=(None, 0))(PlannerParams.paper().replace(gas_volume=v), les)
        return jnp.sum(out.depth) + jnp.sum(out.beta) + jnp.sum(out.horizontal_distance)

    g = jax.grad(total_depth)(jnp.float32(3e-3))
    assert bool(jnp.isfinite(g))


def test_normal_is_normalised_inside_plan():
    raw = jplan(PlannerParams.paper().replace(normal=jnp.array([0.3, 0.0, 0.5], jnp.float32)), PAPER_LESION)
    unit = jplan(PlannerParams.create(normal=(0.3, 0.0, 0.5)), PAPER_LESION)
    assert abs(float(raw.beta) - float(unit.beta)) < 1e-6
    ax = np.asarray(unit.axis, np.float64)
    n = np.array([0.3, 0.0, 0.5]) / np.linalg.norm([0.3, 0.0, 0.5])
    assert abs(float(unit.beta) - math.acos(abs(ax @ n))) < 1e-5


def test_base_inside_the_footprint_is_infeasible_even_inside_jit():
    # replace() leaves x_min at the old a_p; the footprint test still rejects the base
    res = jplan(PlannerParams.paper().replace(a_p=jnp.float32(0.25)), PAPER_LESION)
    assert not bool(res.feasible) and int(res.reason) == Reason.BASE_OUTSIDE_RANGE


def test_viewing_distance_bounds_the_depth_from_below():
    # lesion just under the wall: every incision is closer than d_min = 0.075 m
    les = jnp.array([0.0, 0.0, 0.19])
    near = jplan(PlannerParams.paper(), les)
    assert not bool(near.feasible) and int(near.reason) == Reason.OUT_OF_INSERTION_RANGE
    ok = jplan(PlannerParams.paper().replace(d_min=jnp.float32(0.0)), les)
    assert bool(ok.feasible) and float(ok.depth) < 0.075
    key = jax.random.PRNGKey(5)
    lesions = jax.random.uniform(key, (2000, 3), minval=jnp.array([-0.08, -0.08, 0.0]), maxval=jnp.array([0.08, 0.08, 0.08]))
    out = jax.jit(jax.vmap(plan, in_axes=(None, 0)))(PlannerParams.paper(), lesions)
    d = np.asarray(out.depth)[np.asarray(out.feasible)]
    assert d.min() >= 0.075 - 1e-6 and d.max() <= 0.32 + 1e-6


def test_plan_many_equals_vmap_plan_for_ragged_chunks():
    from lapjax.model.planner import plan_many

    params = PlannerParams.paper()
    les = jax.random.uniform(jax.random.PRNGKey(5), (23, 3), minval=jnp.array([-0.08, -0.08, 0.0]),
                             maxval=jnp.array([0.08, 0.08, 0.08]))
    ref = jax.jit(jax.vmap(plan, in_axes=(None, 0)))(params, les)
    got = jax.jit(lambda p, l: plan_many(p, l, chunk=7))(params, les)
    for a, b in zip(jax.tree.leaves(ref), jax.tree.leaves(got)):
        assert a.shape == b.shape
        np.testing.assert_allclose(np.asarray(a, np.float64), np.asarray(b, np.float64), atol=1e-6)
