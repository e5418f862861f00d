"""Planning by gradient (lapjax/model/sensitivity.py): jax.jacfwd of the plan against
float64 central differences of the independent reference planner, the margin against
the planner's admissibility, and base placement that improves what it optimises."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lapjax.bench import planning_study
from lapjax.model import sensitivity as S
from lapjax.model.planner import PlannerParams, plan
from lapjax.model.reference import plan_ref

POINTS = [
    (PlannerParams.paper(), (0.035, 0.02, 0.03)),
    (PlannerParams.paper(), (-0.05, 0.04, 0.01)),
    (PlannerParams.create(gas_volume=5e-3, a_p=0.17, h=0.13), (0.02, -0.06, 0.05)),
    # a tilted target plane: beta depends on the inputs
    (PlannerParams.create(normal=(0.3, -0.2, 1.0)), (0.01, 0.03, 0.02)),
]


@pytest.mark.parametrize("params, lesion", POINTS)
def test_autodiff_matches_float64_finite_differences(params, lesion):
    jac = S.jacobians(params, lesion)
    assert list(jac) == list(S.INPUTS)
    # the chosen azimuth must not switch within the difference step for the check to hold
    base_theta = plan_ref(params, np.asarray(lesion, np.float64)).theta
    for name, d in jac.items():
        fd = planning_study._reference_derivative(params, lesion, name, plan_ref)
        d = np.asarray(d)
        assert np.all(np.isfinite(d)), name
        err = np.abs(d - fd) / np.maximum(np.abs(fd), 1e-2)
        assert err.max() < 5e-3, (name, d, fd)
    assert abs(float(plan(params, jnp.asarray(lesion)).theta) - base_theta) < 1e-5


def test_the_derivatives_are_not_trivially_zero():
    jac = S.jacobians(*POINTS[0])
    assert abs(float(jac["gas_volume"][4])) > 1.0  # depth grows with the gas (m per m³)
    assert abs(float(jac["lesion_y"][1])) > 0.5  # the incision follows the lesion in y
    # beta depends only on the chosen azimuth, alpha and the normal (every candidate axis
    # has inclination alpha), so its derivatives are 0 here; the FD check agrees
    assert max(abs(float(jac[k][3])) for k in jac) < 1e-5


def test_margin_sign_is_the_planners_admissibility():
    """A candidate incision is admissible (insertion range and crank condition) exactly
    where its margin is >= 0: the number of non-negative margins is n_admissible."""
    params = PlannerParams.paper()
    lesions = jax.random.uniform(jax.random.PRNGKey(3), (24, 3), minval=jnp.array(
        [-0.08, -0.08, 0.0]), maxval=jnp.array([0.08, 0.08, 0.08]))
    far = params.replace(base_xy=jnp.array([0.40, 0.10], jnp.float32))  # some infeasible
    from lapjax.model.abdomen import solve_c_p
    from lapjax.model.planner import _azimuths, curve_point

    @jax.jit
    def both(p, les):
        c_p = solve_c_p(p.a_p, p.b_p, p.h, p.gas_volume)
        pts = jax.vmap(lambda t: curve_point(p, c_p, les, t))(_azimuths(720))
        inside = S.candidate_slack(p, les)[0] > -1.0
        return jnp.sum(S.margin(p, pts, les) >= 0), plan(p, les).n_admissible, inside

    checked = 0
    for p in (params, far):
        counts, admissible, inside = jax.vmap(both, in_axes=(None, 0))(p, lesions)
        for c, a, i in zip(np.asarray(counts), np.asarray(admissible), np.asarray(inside)):
            if i:  # a lesion outside the abdomen has no candidates
                assert c == a
                checked += 1
    assert checked > 20


def test_wilson_interval_matches_scipy():
    from scipy.stats import binomtest

    for k, n in ((0, 50), (17, 40), (1024, 1024), (977, 1024)):
        ci = binomtest(k, n).proportion_ci(method="wilson")
        assert planning_study.wilson(k, n) == pytest.approx((ci.low, ci.high), abs=1e-9)


def test_gradient_placement_serves_more_of_a_short_arm_cohort():
    """With the shorter arm the paper's base leaves some patients unserved; gradient
    ascent on the smooth fraction raises it, and the exact fraction does not fall."""
    links, kind = planning_study.SCENARIOS["short_arm"]
    params, lesions = S.sample_cohort(jax.random.PRNGKey(0), 128, PlannerParams.create(**links))
    start = jnp.asarray(planning_study.PAPER_BASE, jnp.float32)
    before, _ = S.feasible_fraction(start, params, lesions)
    assert float(before) < 1.0
    opt = S.optimise_base(params, lesions, start, steps=20, kind=kind)
    assert opt["best_objective"] > opt["objective"][0] + 1e-3
    after, _ = S.feasible_fraction(jnp.asarray(opt["best"]), params, lesions)
    assert float(after) >= float(before)


def test_cohort_lesions_are_inside_their_abdomen():
    from lapjax.model.abdomen import inside_abdomen, solve_c_p

    params, lesions = S.sample_cohort(jax.random.PRNGKey(1), 256)
    c_p = jax.vmap(solve_c_p)(params.a_p, params.b_p, params.h, params.gas_volume)
    assert bool(jnp.all(jax.vmap(inside_abdomen)(params.a_p, params.b_p, c_p, lesions)))
    for name, (lo, hi) in S.COHORT_RANGES.items():
        v = np.asarray(getattr(params, name))
        assert v.min() >= lo and v.max() <= hi and v.std() > 0


def _as_float64(params):
    return jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), params)


@pytest.mark.parametrize("params, lesion", [POINTS[1], POINTS[3]])
def test_float64_derivatives_match_float64_finite_differences_tightly(params, lesion):
    """With float64 parameters (jax_enable_x64) the plan is a float64 function of the
    lesion: the depth's own central differences and its gradient, and every derivative
    of :func:`S.jacobians`, agree with the reference's float64 central differences to
    1e-6 relative."""
    les = np.asarray(lesion, np.float64)
    with jax.enable_x64(True):
        p64 = _as_float64(params)
        depth = jax.jit(lambda x: plan(p64, x).depth)
        h = 1e-6
        own_fd = np.array([(float(depth(les + h * e)) - float(depth(les - h * e))) / (2 * h)
                           for e in np.eye(3)])
        grad = np.asarray(jax.grad(depth)(jnp.asarray(les)))
        jac = S.jacobians(p64, les)
    ref = {name: planning_study._reference_derivative(p64, les, name, plan_ref) for name in jac}
    ref_depth = np.array([ref[f"lesion_{c}"][4] for c in "xyz"])
    np.testing.assert_allclose(own_fd, ref_depth, rtol=1e-6, atol=0)
    np.testing.assert_allclose(grad, ref_depth, rtol=1e-6, atol=0)
    for name, d in jac.items():
        assert d.dtype == np.float64, name
        err = np.abs(np.asarray(d) - ref[name]) / np.maximum(np.abs(ref[name]), 1e-2)
        assert err.max() < 1e-6, (name, np.asarray(d), ref[name])


def test_float32_parameters_plan_in_float32():
    """float32 parameters give a float32 plan and float32 derivatives, by default and
    under jax_enable_x64 with a float64 lesion."""
    params, lesion = POINTS[0]
    for p in (plan(params, lesion), plan(params, np.asarray(lesion, np.float64))):
        assert p.lesion.dtype == p.incision.dtype == p.depth.dtype == jnp.float32
    assert all(d.dtype == jnp.float32 for d in S.jacobians(params, lesion).values())
    with jax.enable_x64(True):
        p = plan(params, np.asarray(lesion, np.float64))
        assert p.lesion.dtype == p.incision.dtype == p.depth.dtype == jnp.float32
        assert all(d.dtype == jnp.float32
                   for d in S.jacobians(params, np.asarray(lesion, np.float64)).values())
