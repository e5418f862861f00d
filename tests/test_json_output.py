"""Every command with ``--json`` prints only strict JSON on stdout (no NaN / Infinity), in a
fresh process (where brax's import-time noise and progress output would land first);
stderr may carry noise.  Every JSON file a run writes is strict too."""

import json
import os
import subprocess
import sys

import pytest

from lapjax import jsonout
from lapjax.runs import driver
from tiny_run import tiny_settings


def _json_stdout(*argv: str, timeout: int = 600, env_extra: dict | None = None):
    env = {**os.environ, "MPLBACKEND": "Agg", **(env_extra or {})}
    p = subprocess.run([sys.executable, "-m", "lapjax.cli", *argv], capture_output=True,
                       text=True, timeout=timeout, env=env)
    assert p.returncode == 0, p.stderr[-2000:]
    try:
        return jsonout.loads_strict(p.stdout)
    except ValueError:  # json.JSONDecodeError is one
        pytest.fail(f"lapjax {' '.join(argv)}: stdout is not strict JSON: {p.stdout[:300]!r}")


def test_strict_dumps_writes_null_for_nan_and_inf():
    import math

    import numpy as np

    x = {"a": math.nan, "b": [math.inf, -math.inf, 1.5], "c": np.float32("nan"),
         "d": np.float64(2.0), "e": (np.int32(3), None, "NaN")}
    text = jsonout.dumps(x)
    assert jsonout.loads_strict(text) == {"a": None, "b": [None, None, 1.5], "c": None,
                                          "d": 2.0, "e": [3, None, "NaN"]}
    with pytest.raises(ValueError, match="not strict JSON"):
        jsonout.loads_strict(json.dumps({"a": math.nan}))  # what json.dumps writes by default


def test_brax_import_prints_nothing_on_stdout():
    p = subprocess.run([sys.executable, "-c", "import lapjax.env.laparoscope, lapjax.agents.replay"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout == ""
    assert "Failed to import" not in p.stderr  # the unused warp backend's notice is dropped


def test_plan_json():
    d = _json_stdout("plan", "--preset", "paper", "--json")
    assert d["feasible"] is True and len(d["incision"]) == 3


def test_evaluate_json(tmp_path):
    out = tmp_path / "run"
    driver.run_training(tiny_settings(total_steps=160, eval_every=160), {}, out,
                          progress=False, plot=False)
    d = _json_stdout("evaluate", "--run", str(out), "--n", "16", "--json")
    assert d["n"] == 16 and len(d["runs"]) == 2
    # after 160 env steps no lesion is completed: the medians are undefined -> null
    assert d["mean"]["success_rate"] == 0.0
    assert d["mean"]["median_steps_to_target"] is None
    files = sorted(out.rglob("*.json"))
    assert {"run.json", "summary.json"} <= {f.name for f in files}
    for f in files:
        jsonout.loads_strict(f.read_text())


def _assert_device_record(d, precision="default"):
    dev = d["device"]
    assert dev["backend"] == "cpu" and dev["count"] >= 1 and dev["kind"]
    assert dev["process_count"] == 1 and dev["matmul_precision"] == precision


def test_bench_planner_json():
    d = _json_stdout("--matmul-precision", "highest", "bench", "planner", "--sizes", "2",
                     "--ref-lesions", "1", "--repeats", "1", "--json")
    assert [r["batch"] for r in d["rows"]][-1] == 2
    _assert_device_record(d, "highest")


def test_bench_env_json():
    d = _json_stdout("bench", "env", "--sizes", "2", "--steps", "3", "--loop-envs", "2",
                     "--numpy-max", "2", "--repeats", "1", "--json")
    assert d["rows"]
    _assert_device_record(d)


def test_bench_learner_json():
    # --small: the same code at tiny network / buffer sizes (the full sizes compile for minutes here)
    d = _json_stdout("bench", "learner", "--small", "--seeds", "1", "--iters", "1",
                     "--matmul-precision", "high", "--json",
                     env_extra={"JAX_DISABLE_MOST_OPTIMIZATIONS": "1"})  # JSON, not speed
    assert {c["network"] for c in d["cases"]} == {"paper", "fast", "efficient"} and d["replay_insert"]
    assert all(c["env_steps_per_s"] > 0 and c["updates_per_s"] > 0 for c in d["cases"])
    assert d["skipped_for_time"] == []
    _assert_device_record(d, "high")
