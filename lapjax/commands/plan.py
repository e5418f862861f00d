"""``lapjax plan``: preoperative plan of one lesion, as a report, JSON and/or a figure."""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from lapjax import jsonout
from lapjax.errors import InputError

PRESETS = ("paper",)
PAPER_LESION = (0.035, 0.02, 0.03)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", choices=PRESETS, default="paper", help="parameter preset (default: paper)")
    p.add_argument("--lesion", nargs=3, type=float, metavar=("X", "Y", "Z"), help="lesion P_l in metres")
    p.add_argument("--alpha-deg", type=float, help="laparoscope inclination α in degrees, in (0, 90)")
    p.add_argument("--base", nargs=2, type=float, metavar=("X", "Y"), help="base P_b (x, y) in metres")
    p.add_argument("--a-p", type=float, help="abdomen semi-axis a_p (half chest width), m")
    p.add_argument("--b-p", type=float, help="abdomen semi-axis b_p (half chest length), m")
    p.add_argument("--h", type=float, help="body thickness h, m")
    p.add_argument("--gas-volume", type=float, help="insufflated gas volume V, m³ (paper: 3e-3)")
    p.add_argument("--a2", type=float, help="link o1o2, m")
    p.add_argument("--a3", type=float, help="link o2o3, m")
    p.add_argument("--a4", type=float, help="link o3o4, m")
    p.add_argument("--d7-max", type=float, help="insertion joint range, m")
    p.add_argument("--normal", nargs=3, type=float, metavar=("NX", "NY", "NZ"), help="lesion-plane normal **a**")
    p.add_argument("--x-min", type=float, help="room free area x > x_min (default a_p)")
    p.add_argument("--z5", type=float, help="verification plane height for the ellipse fit, m")
    p.add_argument("--curve", choices=("exact", "ellipse"), default="exact", help="plan on the exact curve or the fitted ellipse")
    p.add_argument("--n-azimuth", type=int, default=720, help="azimuth samples of the candidate curve")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="FILE.png", help="draw the plan")


_LABELS = {"a_p": "patient half-width a_p", "b_p": "patient half-length b_p",
           "h": "body thickness h", "gas_volume": "insufflated gas volume",
           "a2": "link o1o2", "a3": "link o2o3", "a4": "link o3o4",
           "d7_max": "insertion joint range", "x_min": "room free area x > x_min",
           "z5": "verification plane height", "base": "base P_b (x, y)"}


def _check_range(name: str, values) -> None:
    """A raw CLI value against :data:`lapjax.model.planner.BOUNDS`, before float32 conversion
    (so ``--a-p 1e40`` is reported as 1e+40, not inf); the message names the flag."""
    from lapjax.model.planner import BOUNDS

    lo, hi, unit = BOUNDS["base_xy" if name == "base" else name]
    for v in values:
        if not (math.isfinite(v) and lo <= v <= hi):
            raise InputError(f"--{name.replace('_', '-')}: got {v:g} {unit}, allowed "
                             f"{lo:g}..{hi:g} {unit} ({_LABELS[name]})")


def params_from_args(args: argparse.Namespace):
    """PlannerParams from the preset plus overrides; validated (raises InputError)."""
    from lapjax.model.planner import PlannerParams

    over = {}
    for name in ("a_p", "b_p", "h", "gas_volume", "a2", "a3", "a4", "d7_max", "x_min", "z5"):
        v = getattr(args, name, None)
        if v is not None:
            _check_range(name, [v])
            over[name] = v
    if args.alpha_deg is not None:
        if not math.isfinite(args.alpha_deg) or not 0.0 < args.alpha_deg < 90.0:
            raise InputError(f"--alpha-deg: got {args.alpha_deg:g}, allowed (0, 90) degrees")
        over["alpha"] = math.radians(args.alpha_deg)
    if args.base is not None:
        _check_range("base", args.base)
        over["base_xy"] = tuple(args.base)
    if args.normal is not None:
        if not all(math.isfinite(v) for v in args.normal) or not any(args.normal):
            raise InputError(f"--normal: got {' '.join(f'{v:g}' for v in args.normal)}, "
                             "allowed a finite non-zero vector")
        over["normal"] = tuple(args.normal)
    if "x_min" not in over and "a_p" in over:
        over["x_min"] = over["a_p"]
    if not 16 <= args.n_azimuth <= 100_000:
        raise InputError(f"--n-azimuth: got {args.n_azimuth}, allowed 16..100000")
    return PlannerParams.create(**over)


def plan_to_dict(res, params) -> dict:
    """JSON-ready dict of a single Plan (metres, radians)."""
    from lapjax.model.planner import Reason

    f = lambda x: [float(v) for v in np.asarray(x).ravel()]  # noqa: E731
    x_c, y_c, a_c, b_c = f(res.ellipse)
    lm = float(res.l_max)
    return {
        "c_p": float(res.c_p),
        "ellipse": {"x_c": x_c, "y_c": y_c, "a_c": a_c, "b_c": b_c},
        "fit_points": np.asarray(res.fit_points, float).tolist(),
        "fit_residuals": f(res.fit_residuals),
        "l_max": lm,
        "base_range": {"x_c": x_c, "y_c": y_c, "a": a_c + lm, "b": b_c + lm, "x_min": float(params.x_min)},
        "base": f(res.base),
        "lesion": f(res.lesion),
        "incision": f(res.incision),
        "axis": f(res.axis),
        "beta": float(res.beta),
        "beta_deg": math.degrees(float(res.beta)),
        "depth": float(res.depth),
        "horizontal_distance": float(res.horizontal_distance),
        "theta": float(res.theta),
        "n_admissible": int(res.n_admissible),
        "feasible": bool(res.feasible),
        "reason": int(res.reason),
        "reason_name": Reason(int(res.reason)).name,
    }


def _centred(name: str, c: float) -> str:
    """``(x-0.0130)`` or, for a negative centre, ``(x+0.0203)`` (never ``x--``)."""
    return f"({name}-{c:.4f})" if c >= 0 else f"({name}+{-c:.4f})"


def report(d: dict) -> str:
    v = lambda xs: "(" + ", ".join(f"{x:.4f}" for x in xs) + ")"  # noqa: E731
    e, br = d["ellipse"], d["base_range"]
    lines = [
        f"pneumoperitoneum   c_p = {d['c_p']:.4f} m",
        f"projection ellipse {_centred('x', e['x_c'])}²/{e['a_c']:.4f}² + {_centred('y', e['y_c'])}²/{e['b_c']:.4f}² = 1"
        f"   (m5, m6 residuals {d['fit_residuals'][0]:+.2e}, {d['fit_residuals'][1]:+.2e})",
        f"crank              l_max = {d['l_max']:.4f} m",
        f"base range         {_centred('x', br['x_c'])}²/{br['a']:.4f}² + {_centred('y', br['y_c'])}²/{br['b']:.4f}² <= 1, x > {br['x_min']:.4f}",
        f"base               {v(d['base'])} m",
        f"lesion             {v(d['lesion'])} m",
        f"incision           {v(d['incision'])} m   (azimuth {math.degrees(d['theta']):.1f}°, {d['n_admissible']} admissible samples)",
        f"axis               {v(d['axis'])}   beta = {d['beta_deg']:.2f}°",
        f"insertion depth    {d['depth']:.4f} m",
        f"feasible           {d['feasible']}   ({d['reason_name']})",
    ]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    import jax

    from lapjax.model.planner import plan, validate

    if args.plot:  # before any output: a bad path must not follow a printed report
        from lapjax.commands._paths import check_output_file, image_suffixes

        check_output_file("--plot", args.plot, image_suffixes())
    params = params_from_args(args)
    lesion = tuple(args.lesion) if args.lesion is not None else PAPER_LESION
    validate(params, lesion)
    res = jax.jit(lambda p, l: plan(p, l, n_azimuth=args.n_azimuth, curve=args.curve))(params, np.asarray(lesion, np.float32))
    d = plan_to_dict(res, params)
    if args.json:
        print(jsonout.dumps(d))
    else:
        print(report(d))
    if args.plot:
        from lapjax.report.plotting import plot_plan

        plot_plan(params, res, args.plot, n_azimuth=args.n_azimuth)
        if not args.json:
            print(f"plot               {args.plot}")
    sys.stdout.flush()
    return 0
