"""Every command with ``--json`` prints only JSON on stdout, in a fresh process (where
brax's import-time noise and progress output would land first); stderr may carry noise."""

import json
import os
import subprocess
import sys

import pytest

from lapjax import training
from tiny_run import tiny_settings


def _json_stdout(*argv: str, timeout: int = 600):
    env = {**os.environ, "MPLBACKEND": "Agg"}
    p = subprocess.run([sys.executable, "-m", "lapjax.cli", *argv], capture_output=True,
                       text=True, timeout=timeout, env=env)
    assert p.returncode == 0, p.stderr[-2000:]
    try:
        return json.loads(p.stdout)
    except json.JSONDecodeError:
        pytest.fail(f"lapjax {' '.join(argv)}: stdout is not JSON: {p.stdout[:300]!r}")


def test_brax_import_prints_nothing_on_stdout():
    p = subprocess.run([sys.executable, "-c", "import lapjax.env, lapjax.agents.replay"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout == ""
    assert "Failed to import" not in p.stderr  # the unused warp backend's notice is dropped


def test_plan_json():
    d = _json_stdout("plan", "--preset", "paper", "--json")
    assert d["feasible"] is True and len(d["incision"]) == 3


def test_evaluate_json(tmp_path):
    out = tmp_path / "run"
    training.run_training(tiny_settings(total_steps=160, eval_every=160), {}, out,
                          progress=False, plot=False)
    d = _json_stdout("evaluate", "--run", str(out), "--n", "16", "--json")
    assert d["n"] == 16 and len(d["runs"]) == 2


def test_bench_planner_json():
    d = _json_stdout("bench", "planner", "--sizes", "2", "--ref-lesions", "1", "--repeats", "1",
                     "--json")
    assert [r["batch"] for r in d["rows"]][-1] == 2


def test_bench_env_json():
    d = _json_stdout("bench", "env", "--sizes", "2", "--steps", "3", "--loop-envs", "2",
                     "--numpy-max", "2", "--repeats", "1", "--json")
    assert d["rows"]


def test_bench_learner_json():
    d = _json_stdout("bench", "learner", "--seeds", "1", "--iters", "1", "--json")
    assert {c["network"] for c in d["cases"]} == {"paper", "fast"} and d["replay_insert"]
