"""Planning by gradient: derivatives of the plan, and the arm's base placed for a cohort.

The planner is pure JAX, so the plan's continuous outputs (:data:`QUANTITIES`: the
incision ``P_i``, the entry angle β, the insertion depth and the feasibility
:func:`margin`) can be differentiated with respect to the patient (gas volume, a_p, b_p,
h) and the lesion position.  The chosen incision is one azimuth sample of the candidate
curve (:func:`lapjax.model.planner.plan`); away from the points where that choice switches,
the derivative is the curve point's at the chosen azimuth, which ``jax.jacfwd`` gives.
tests/test_sensitivity.py checks it against central finite differences of the float64
reference planner (:mod:`lapjax.model.reference`).

Base placement for a cohort (:func:`sample_cohort`, :func:`objective`,
:func:`optimise_base`, :func:`grid_search`): a smooth stand-in for the fraction of the
cohort the base can serve is maximised by gradient ascent over ``base_xy``, and the exact
feasible fraction is reported.  Both in full: docs/CONTRACTS.md, "Sensitivities".
"""

from __future__ import annotations

import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from lapjax.model.abdomen import inside_abdomen, solve_c_p
from lapjax.model.planner import PlannerParams, _azimuths, curve_point, float_dtype, plan

QUANTITIES = ("incision_x", "incision_y", "incision_z", "beta", "depth", "margin")
#: the patient parameters differentiated (PlannerParams fields)
PATIENT = ("gas_volume", "a_p", "b_p", "h")
#: a clinically plausible cohort: abdomen semi-axes and thickness (m), gas (m³)
COHORT_RANGES = {"a_p": (0.13, 0.18), "b_p": (0.12, 0.17), "h": (0.10, 0.14),
                 "gas_volume": (3e-3, 6e-3)}


def _slacks(params: PlannerParams, incision, lesion):
    """(depth above d_min, d7_max above depth, the two Grashof slacks) at ``incision``."""
    depth = jnp.linalg.norm(lesion - incision, axis=-1)
    ground = jnp.linalg.norm(incision[..., :2] - params.base_xy, axis=-1)
    return (depth - params.d_min, params.d7_max - depth,
            params.a2 + params.a3 - (ground + params.a4),
            jnp.abs(ground - params.a4) - jnp.abs(params.a2 - params.a3))


def margin(params: PlannerParams, incision, lesion):
    """Feasibility margin of an incision (m): the smallest slack of the insertion range
    ``d_min <= |P_i − P_l| <= d7_max`` and of the crank condition for the ground length
    ``l = |proj(P_i) − P_b|`` (``l + a4 <= a2 + a3``, ``|l − a4| >= |a2 − a3|``)."""
    return jnp.min(jnp.stack(_slacks(params, incision, lesion)), axis=0)


def outputs(params: PlannerParams, lesion, n_azimuth: int = 720):
    """The plan's continuous outputs, in :data:`QUANTITIES` order, shape (6,), in
    :func:`~lapjax.model.planner.float_dtype` of ``params``."""
    lesion = jnp.asarray(lesion, float_dtype(params))
    p = plan(params, lesion, n_azimuth=n_azimuth)
    return jnp.concatenate([p.incision, p.beta[None], p.depth[None],
                            margin(params, p.incision, lesion)[None]])


INPUTS = PATIENT + ("lesion_x", "lesion_y", "lesion_z")


def jacobians(params: PlannerParams, lesion, n_azimuth: int = 720) -> dict:
    """``{input: (6,) derivative of outputs}`` for each of :data:`INPUTS` (the patient's
    :data:`PATIENT` fields and the lesion's x, y, z; forward mode, one jitted program;
    in :func:`~lapjax.model.planner.float_dtype` of ``params``)."""
    d = _jacobians(params, jnp.asarray(lesion, float_dtype(params)), n_azimuth)
    return dict(zip(INPUTS, d))


@functools.partial(jax.jit, static_argnums=(2,))
def _jacobians(params: PlannerParams, lesion, n_azimuth: int):
    cols = []
    for name in PATIENT:
        f = lambda v, name=name: outputs(params.replace(**{name: v}), lesion, n_azimuth)  # noqa: E731
        cols.append(jax.jacfwd(f)(getattr(params, name)))
    d_lesion = jax.jacfwd(lambda x: outputs(params, x, n_azimuth))(lesion)
    return jnp.stack(cols + [d_lesion[:, k] for k in range(3)])  # (7, 6)


# ------------------------------------------------------------------------ base placement
def candidate_slack(params: PlannerParams, lesion, n_azimuth: int = 720):
    """(n_azimuth,) slack of every candidate incision (m): :func:`margin`, and the base's
    own conditions -- the room's free area ``x > x_min`` and outside the footprint
    (``x²/a_p² + y²/b_p² > 1``, its slack scaled to metres by ``min(a_p, b_p)``)."""
    c_p = solve_c_p(params.a_p, params.b_p, params.h, params.gas_volume)
    pts = jax.vmap(lambda t: curve_point(params, c_p, lesion, t))(_azimuths(n_azimuth))
    x, y = params.base_xy[0], params.base_xy[1]
    foot = (jnp.sqrt((x / params.a_p) ** 2 + (y / params.b_p) ** 2) - 1.0) * jnp.minimum(
        params.a_p, params.b_p)
    base = jnp.minimum(x - params.x_min, foot)
    inside = inside_abdomen(params.a_p, params.b_p, c_p, lesion)
    return jnp.where(inside, jnp.minimum(margin(params, pts, lesion), base), -1.0)


def best_slack(params: PlannerParams, lesion, temperature: float = 1e-3,
               n_azimuth: int = 720):
    """Soft maximum over the candidates of :func:`candidate_slack` (m; ``temperature``
    in metres, the hard maximum as it goes to 0): > 0 when some incision serves."""
    s = candidate_slack(params, lesion, n_azimuth)
    return temperature * jax.nn.logsumexp(s / temperature) - temperature * jnp.log(s.shape[0])


def sample_cohort(key, n: int, base: PlannerParams | None = None):
    """``(params, lesions)``: ``n`` patients drawn uniformly from :data:`COHORT_RANGES`
    (everything else, the mechanism included, from ``base``, default the paper's), each
    with one lesion uniform in the env's lesion box (x, y in ±8 cm, z in 0..8 cm) and
    inside that patient's abdomen (redrawn until it is).  ``params`` is batched (n,)."""
    base = base or PlannerParams.paper()
    k_p, k_l = jax.random.split(key)
    keys = jax.random.split(k_p, len(COHORT_RANGES))
    fields = {name: jax.random.uniform(k, (n,), jnp.float32, lo, hi)
              for k, (name, (lo, hi)) in zip(keys, COHORT_RANGES.items())}
    fields["x_min"] = fields["a_p"]  # bedside: the room is free beyond the patient
    params = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + jnp.shape(x)), base)
    params = params.replace(**fields)
    c_p = jax.vmap(solve_c_p)(params.a_p, params.b_p, params.h, params.gas_volume)
    lo, hi = jnp.array([-0.08, -0.08, 0.0]), jnp.array([0.08, 0.08, 0.08])
    lesions = jnp.zeros((n, 3), jnp.float32)
    todo = jnp.ones((n,), bool)
    for i in range(64):  # each draw is inside with probability > 0.5: 64 rounds suffice
        draw = jax.random.uniform(jax.random.fold_in(k_l, i), (n, 3), jnp.float32, lo, hi)
        ok = jax.vmap(inside_abdomen)(params.a_p, params.b_p, c_p, draw)
        take = todo & ok
        lesions = jnp.where(take[:, None], draw, lesions)
        todo = todo & ~ok
    if bool(jnp.any(todo)):
        raise RuntimeError("sample_cohort: a lesion could not be placed inside its abdomen")
    return params, lesions


def with_base(params: PlannerParams, base_xy) -> PlannerParams:
    """The (batched) cohort with every patient's base at ``base_xy``."""
    return params.replace(base_xy=jnp.broadcast_to(jnp.asarray(base_xy, jnp.float32),
                                                   params.base_xy.shape))


def slacks(base_xy, params: PlannerParams, lesions, temperature: float = 1e-3,
           n_azimuth: int = 720):
    """(n,) :func:`best_slack` of every patient of the cohort with the base at ``base_xy``."""
    p = with_base(params, base_xy)
    return jax.vmap(lambda q, l: best_slack(q, l, temperature, n_azimuth))(p, lesions)


def objective(base_xy, params: PlannerParams, lesions, kind: str = "fraction",
              temperature: float = 1e-3, scale: float = 2e-3, n_azimuth: int = 720):
    """What the base is placed for, from the cohort's :func:`slacks` (``scale`` and
    ``temperature`` in metres): ``"fraction"``, the smooth fraction served, mean of
    ``sigmoid(slack / scale)``; ``"worst"``, the worst patient's slack (a soft minimum
    with ``scale``); ``"mean"``, the mean slack."""
    s = slacks(base_xy, params, lesions, temperature, n_azimuth)
    if kind == "fraction":
        return jnp.mean(jax.nn.sigmoid(s / scale))
    if kind == "worst":
        return -scale * jax.nn.logsumexp(-s / scale) + scale * jnp.log(s.shape[0])
    if kind == "mean":
        return jnp.mean(s)
    raise ValueError(f"kind: got {kind!r}, allowed fraction, worst or mean")


def feasible_fraction(base_xy, params: PlannerParams, lesions, n_azimuth: int = 720):
    """The exact fraction: ``plan(...).feasible`` for every patient with the base at
    ``base_xy``; also returns the per-patient flags."""
    ok = _plan_feasible(with_base(params, base_xy), lesions, n_azimuth)
    return jnp.mean(ok.astype(jnp.float32)), ok


@functools.partial(jax.jit, static_argnums=(2,))
def _plan_feasible(params, lesions, n_azimuth: int):
    return jax.vmap(lambda q, l: plan(q, l, n_azimuth=n_azimuth).feasible)(params, lesions)


def optimise_base(params: PlannerParams, lesions, start, *, steps: int = 150,
                  lr: float = 5e-3, **kw) -> dict:
    """Gradient ascent (optax Adam, ``lr`` in metres) on :func:`objective` from
    ``start``; returns the trajectory (``base``, ``objective`` per step), the best base,
    and ``compile_s`` / ``wall_s`` (the steps after compilation)."""
    import optax

    opt = optax.adam(lr)
    value_grad = jax.jit(jax.value_and_grad(lambda b: objective(b, params, lesions, **kw)))

    @jax.jit
    def step(b, state):
        v, g = value_grad(b)
        upd, state = opt.update(-g, state, b)  # ascent
        return optax.apply_updates(b, upd), state, v

    b = jnp.asarray(start, jnp.float32)
    state = opt.init(b)
    t0 = time.perf_counter()
    jax.block_until_ready(step(b, state))
    compile_s = time.perf_counter() - t0
    traj, vals = [], []
    t0 = time.perf_counter()
    for _ in range(steps):
        new, state, v = step(b, state)
        traj.append(np.asarray(b))
        vals.append(float(v))
        b = new
    traj.append(np.asarray(b))
    vals.append(float(value_grad(b)[0]))
    wall = time.perf_counter() - t0
    best = int(np.argmax(vals))
    return {"base": np.stack(traj), "objective": np.asarray(vals), "best": traj[best],
            "best_objective": vals[best], "compile_s": compile_s, "wall_s": wall}


def grid_search(params: PlannerParams, lesions, xs, ys, **kw) -> dict:
    """:func:`objective` at every ``(x, y)`` of the grid ``xs × ys``; returns the map
    (len(ys), len(xs)), the best base, and ``wall_s`` (after compilation)."""
    f = jax.jit(lambda b: objective(b, params, lesions, **kw))
    jax.block_until_ready(f(jnp.asarray([xs[0], ys[0]], jnp.float32)))
    t0 = time.perf_counter()
    vals = np.array([[float(f(jnp.asarray([x, y], jnp.float32))) for x in xs] for y in ys])
    wall = time.perf_counter() - t0
    iy, ix = np.unravel_index(np.argmax(vals), vals.shape)
    return {"objective": vals, "xs": np.asarray(xs), "ys": np.asarray(ys),
            "best": np.array([xs[ix], ys[iy]]), "best_objective": float(vals[iy, ix]),
            "wall_s": wall}
