"""Float64 NumPy/SciPy reference of the planner, written the straightforward way.

One lesion at a time: c_p by Brent's method on paper Eq. 2, every curve point by
root finding in r along its azimuth (no closed form), m5/m6 by Brent on r(θ) = r5,
the ellipse by ``numpy.linalg.solve`` per lesion, then the same admissibility and
selection rules as :func:`lapjax.model.planner.plan` (documented there). It is the
independent reference of the tests and the baseline of ``lapjax bench planner``;
it shares no code with the JAX planner.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

TIE_TOL = 1e-4


@dataclass
class RefPlan:
    c_p: float
    incision: np.ndarray
    axis: np.ndarray
    beta: float
    depth: float
    theta: float
    feasible: bool
    ellipse: np.ndarray
    fit_points: np.ndarray
    fit_residuals: np.ndarray
    l_max: float
    n_admissible: int


def params_dict(params) -> dict:
    """PlannerParams -> dict of float64 NumPy values."""
    return {k: np.asarray(getattr(params, k), np.float64) for k in params.__dataclass_fields__}


def c_p_ref(a_p, b_p, h, volume):
    v = volume / (math.pi * a_p * b_p)
    f = lambda c: 2 / 3 * c - h + h**3 / (3 * c**2) - v  # noqa: E731
    hi = h * 2 + 1.0
    return brentq(f, h * (1 + 1e-12), hi, xtol=1e-15, rtol=1e-15)


def _wall(p, c_p, pt):
    return (pt[0] / p["a_p"]) ** 2 + (pt[1] / p["b_p"]) ** 2 + (pt[2] / c_p) ** 2 - 1.0


def curve_point_ref(p, c_p, lesion, theta):
    """Cone point at azimuth θ found by root finding of the wall equation in r."""
    k = math.tan(float(p["alpha"]))
    d = np.array([math.cos(theta), math.sin(theta), k])
    g = lambda r: _wall(p, c_p, lesion + r * d)  # noqa: E731
    if g(0.0) >= 0:
        return lesion.copy(), 0.0
    hi = 1.0
    while g(hi) < 0:
        hi *= 2
    r = brentq(g, 0.0, hi, xtol=1e-15, rtol=1e-15)
    return lesion + r * d, r


def crank_ref(a2, a3, a4, l):
    return l > 0 and l + a4 <= a2 + a3 and abs(l - a4) >= abs(a2 - a3)


def l_max_ref(a2, a3, a4):
    d = abs(a2 - a3)
    upper = a2 + a3 - a4
    if a4 + d <= upper:
        return upper
    lo_up = min(a4 - d, upper)
    return lo_up if lo_up > 0 else 0.0


def plan_ref(params, lesion, n_azimuth: int = 720) -> RefPlan:
    p = params_dict(params)
    lesion = np.asarray(lesion, np.float64)
    c_p = c_p_ref(p["a_p"], p["b_p"], p["h"], p["gas_volume"])
    k = math.tan(float(p["alpha"]))

    # six points
    m = [curve_point_ref(p, c_p, lesion, t)[0] for t in (0.0, math.pi, 0.5 * math.pi, 1.5 * math.pi)]
    r5 = (p["z5"] - lesion[2]) / k
    grid = np.arange(256) * 2 * math.pi / 256
    rg = np.array([curve_point_ref(p, c_p, lesion, t)[1] for t in grid]) - r5
    cross = [i for i in range(256) if (rg[i] < 0) != (rg[(i + 1) % 256] < 0)]
    verify = len(cross) == 2 and r5 > 0
    for i in (cross[:1] + cross[-1:]) if verify else []:
        t = brentq(lambda t: curve_point_ref(p, c_p, lesion, t)[1] - r5, grid[i], grid[i] + 2 * math.pi / 256)
        m.append(curve_point_ref(p, c_p, lesion, t)[0])
    while len(m) < 6:
        m.append(np.full(3, np.nan))
    m = np.array(m)
    uv = m[:4, :2] - lesion[:2]
    M = np.stack([uv[:, 0] ** 2, uv[:, 1] ** 2, uv[:, 0], uv[:, 1]], axis=1)
    p1, p2, p3, p4 = np.linalg.solve(M, np.ones(4))
    g = 1 + p3**2 / (4 * p1) + p4**2 / (4 * p2)
    ellipse = np.array([lesion[0] - p3 / (2 * p1), lesion[1] - p4 / (2 * p2), math.sqrt(g / p1), math.sqrt(g / p2)])
    res = ((m[4:, 0] - ellipse[0]) / ellipse[2]) ** 2 + ((m[4:, 1] - ellipse[1]) / ellipse[3]) ** 2 - 1
    lmax = l_max_ref(p["a2"], p["a3"], p["a4"])

    # candidates and selection
    normal = p["normal"] / np.linalg.norm(p["normal"])
    theta = np.arange(n_azimuth) * 2 * math.pi / n_azimuth
    pts = np.array([curve_point_ref(p, c_p, lesion, t)[0] for t in theta])
    off = lesion - pts
    depth = np.linalg.norm(off, axis=1)
    axis = off / np.maximum(depth, 1e-300)[:, None]
    beta = np.arccos(np.clip(np.abs(axis @ normal), 0, 1))
    ground = np.linalg.norm(pts[:, :2] - p["base_xy"], axis=1)
    adm = np.array([p["d_min"] <= depth[i] <= p["d7_max"] and depth[i] > 0 and crank_ref(p["a2"], p["a3"], p["a4"], ground[i])
                    for i in range(n_azimuth)])
    base_ok = (((p["base_xy"][0] - ellipse[0]) / (ellipse[2] + lmax)) ** 2
               + ((p["base_xy"][1] - ellipse[1]) / (ellipse[3] + lmax)) ** 2 <= 1) and p["base_xy"][0] > p["x_min"] \
        and (p["base_xy"][0] / p["a_p"]) ** 2 + (p["base_xy"][1] / p["b_p"]) ** 2 > 1
    inside = _wall(p, c_p, lesion) < 0 and lesion[2] >= 0
    if adm.any():
        tie = adm & (beta <= beta[adm].min() + TIE_TOL)
        md = np.array([np.cos(theta[tie]).mean(), np.sin(theta[tie]).mean()])
        if np.linalg.norm(md) > 1e-3:
            mt = math.atan2(md[1], md[0])
            key = np.floor(np.abs(np.angle(np.exp(1j * (theta - mt)))) / (0.5 * np.pi / n_azimuth) + 0.5)
        else:
            key = ground.copy()
        key[~tie] = np.inf
        i = int(np.argmin(key))
    else:
        i = int(np.argmin(ground))
    return RefPlan(
        c_p=c_p, incision=pts[i], axis=axis[i], beta=float(beta[i]), depth=float(depth[i]), theta=float(theta[i]),
        feasible=bool(inside and base_ok and adm.any()), ellipse=ellipse, fit_points=m,
        fit_residuals=res if verify else np.zeros(2), l_max=lmax, n_admissible=int(adm.sum()),
    )
