"""`lapjax plan` and `lapjax bench planner` through the real entry point (subprocess)."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from lapjax.model.reference import plan_ref


def lapjax(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "lapjax", *args], capture_output=True, text=True, timeout=timeout)


def test_plan_json_paper_preset_matches_reference(tmp_path):
    png = tmp_path / "plan.png"
    r = lapjax("plan", "--preset", "paper", "--json", "--plot", str(png))
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout.strip().splitlines()[-1])
    for k in ("c_p", "ellipse", "fit_residuals", "l_max", "base_range", "base", "lesion", "incision", "axis",
              "beta", "depth", "feasible", "reason"):
        assert k in d
    assert set(d["ellipse"]) == {"x_c", "y_c", "a_c", "b_c"}
    assert set(d["base_range"]) == {"x_c", "y_c", "a", "b", "x_min"}
    from lapjax.model.planner import PlannerParams

    ref = plan_ref(PlannerParams.paper(), np.array([0.035, 0.02, 0.03]))
    assert abs(d["c_p"] - ref.c_p) < 1e-6
    np.testing.assert_allclose([d["ellipse"][k] for k in ("x_c", "y_c", "a_c", "b_c")], ref.ellipse, atol=1e-5)
    assert abs(d["base_range"]["a"] - (ref.ellipse[2] + 0.29)) < 1e-5
    assert d["base_range"]["x_min"] == pytest.approx(0.155)
    assert d["feasible"] is True and d["reason"] == 0
    assert d["depth"] <= 0.32
    assert png.stat().st_size > 10_000


def test_plan_overrides_and_readable_report():
    r = lapjax("plan", "--lesion", "0.0", "0.0", "0.05", "--alpha-deg", "40", "--base", "0.25", "0.05")
    assert r.returncode == 0, r.stderr
    assert "incision" in r.stdout and "feasible" in r.stdout
    r = lapjax("plan", "--lesion", "0.0", "0.0", "0.05", "--alpha-deg", "40", "--json")
    d = json.loads(r.stdout.strip().splitlines()[-1])
    assert abs(d["beta"] - math.radians(50)) < 1e-4  # vertical normal: β = 90° − α


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--lesion", "0.3", "0", "0.05"], "outside the abdomen"),
        (["--lesion", "nan", "0", "0.05"], "finite"),
        (["--alpha-deg", "95"], "--alpha-deg"),
        (["--alpha-deg", "0"], "--alpha-deg"),
        (["--a-p", "-0.1"], "a_p"),
        (["--gas-volume", "0"], "gas volume"),
        (["--a2", "0.05", "--a3", "0.3", "--a4", "0.2"], "crank"),
        (["--base", "0.05", "0.0"], "inside the patient"),
        (["--preset", "nope"], "invalid choice"),
    ],
)
def test_plan_bad_input_exits_2_with_one_line(args, needle, capsys):
    from lapjax.cli import main

    try:
        code = main(["plan", *args])
    except SystemExit as e:  # argparse's own errors (unknown choice) exit 2 the same way
        code = e.code
    err = capsys.readouterr().err
    assert code == 2
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1 and needle in err


def test_bad_input_through_the_real_entry_point_has_no_traceback():
    r = lapjax("plan", "--lesion", "0.3", "0", "0.05")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "outside the abdomen" in r.stderr.strip().splitlines()[-1]


def test_bench_planner_json():
    r = lapjax("bench", "planner", "--sizes", "1", "64", "--ref-lesions", "2", "--repeats", "1", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout.strip().splitlines()[-1])
    assert [row["batch"] for row in d["rows"]] == [1, 1, 64, 1, 64]
    assert [row["impl"] for row in d["rows"][1:]] == ["jax jit(vmap(plan)) float32"] * 2 + [
        "jax jit(plan_many) float32"] * 2
    assert all(row["plans_per_s"] > 0 for row in d["rows"])


def test_report_signs_a_negative_centre(capsys):
    from lapjax.cli import main

    assert main(["plan", "--lesion", "-0.04", "-0.03", "0.03", "--base", "0.25", "0.1"]) == 0
    out = capsys.readouterr().out
    ellipse = next(line for line in out.splitlines() if line.startswith("projection ellipse"))
    assert "--" not in out and "(x+0.0148)" in ellipse and "(y+0.0103)" in ellipse
