"""``benchmarks/gpu.sh --small``: the prepared GPU benchmark runs end to end on the CPU
(tiny sizes) and its one JSON has every section; the paper protocol's time-bounded budget."""

import importlib.util
import subprocess
from pathlib import Path

import pytest

from lapjax import jsonout
from lapjax.train import presets

ROOT = Path(__file__).parents[1]
SECTIONS = ["info", "env", "learner_paper", "learner_fast", "learner_efficient", "paper_protocol",
            "fast_to_95", "sweep"]


def _gpu_module():
    spec = importlib.util.spec_from_file_location("gpu_bench", ROOT / "benchmarks" / "gpu.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    out = tmp_path_factory.mktemp("gpu")
    p = subprocess.run([str(ROOT / "benchmarks" / "gpu.sh"), "--small", "--out", str(out)],
                       capture_output=True, text=True, timeout=1200, cwd=ROOT)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
    return out, jsonout.loads_strict((out / "gpu.json").read_text()), p.stdout


def test_small_run_has_every_section(small):
    out, rep, stdout = small
    assert rep["small"] is True and list(rep["sections"]) == SECTIONS
    s = rep["sections"]
    for name in SECTIONS:
        assert s[name]["status"] == "ok" and s[name]["result"], name
    assert s["info"]["result"]["backend"] == "cpu"
    assert {r["impl"] for r in s["env"]["result"]["rows"]} == {"jax", "numpy-vec", "python-loop"}
    for net in ("paper", "fast", "efficient"):
        cases = s[f"learner_{net}"]["result"]["cases"]
        # the efficient size measures every agent's learner step, the others their own
        agents = _gpu_module().AGENTS.split(",") if net == "efficient" else ["ddpg"]
        assert [(c["network"], c["agent"]) for c in cases] == [(net, a) for a in agents]
        assert all(c["updates_per_s"] > 0 for c in cases)
        # runs of 100k env steps per hour: the env-step rate over 100k, per hour
        c = cases[0]
        assert c["runs_of_100k_per_hour"] == pytest.approx(c["env_steps_per_s"] * 3600 / 1e5)
    # the efficient case trains at its preset's update ratio (64 updates per 16-env step)
    eff = s["learner_efficient"]["result"]["cases"][0]
    p = presets.preset("efficient")
    assert eff["updates_per_s"] / eff["env_steps_per_s"] == pytest.approx(
        p["updates_per_iter"] / p["num_envs"])
    paper = s["paper_protocol"]
    assert paper["result"]["n_runs"] == 1 and paper["eval"]
    assert paper["result"]["mean"]["env_steps"] == paper["budget"]["total_steps"]
    assert paper["budget"]["fraction_of_full"] == paper["budget"]["total_steps"] / 1_200_000
    assert paper["result"]["device"]["backend"] == "cpu"
    fast = s["fast_to_95"]["result"]["methods"]
    assert [m["method"] for m in fast] == ["fast"] and "wall_s_to_95" in fast[0]
    sweep = s["sweep"]["result"]
    assert sweep["forced_cpu_devices"] == 4
    assert {(r["runs"], r["devices"], r["padded_runs"]) for r in sweep["rows"]} == {(3, 1, 3), (3, 2, 4)}
    table = (out / "table.md").read_text()
    assert table.strip() in stdout
    for word in ("env", "learner", "paper protocol", "fast to 95 %", "sweep"):
        assert f"| {word} |" in table
    assert "runs of 100k env steps per hour" in table


def test_full_run_fits_ten_minutes_and_paper_budget_follows_the_rate():
    gpu = _gpu_module()
    assert sum(gpu.SLICES.values()) + gpu.GRACE_S <= 600
    learner = {"cases": [
        {"network": "paper", "seeds": 8, "env_steps_per_s": 8000.0, "first_chunk_s": 10.0},
        {"network": "paper", "seeds": 32, "env_steps_per_s": 16000.0, "first_chunk_s": 12.0},
        {"network": "fast", "seeds": 32, "env_steps_per_s": 1e6, "first_chunk_s": 1.0},
        {"network": "paper", "seeds": 128, "error": "out of device memory"}]}
    b = gpu.paper_budget(learner, 130.0, 12_000, 1_200_000)
    # the 32-seed row (smallest >= 10): 500 steps/s per seed over (130 - 24) * 0.6 s
    assert b["rate_source"]["seeds"] == 32
    assert b["total_steps"] == int(500.0 * (130 - 24) * 0.6) // 12_000 * 12_000 == 24_000
    assert gpu.paper_budget(learner, 1e6, 12_000, 1_200_000)["total_steps"] == 1_200_000
    assert gpu.paper_budget(learner, 1.0, 12_000, 1_200_000)["total_steps"] == 12_000
    assert gpu.paper_budget(None, 130.0, 12_000, 1_200_000)["total_steps"] == 12_000
