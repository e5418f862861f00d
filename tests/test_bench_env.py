"""``lapjax bench env`` smoke test (tiny sizes) and the NumPy steps vs the jax step."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lapjax.bench import env as bench_env
from lapjax.cli import main
from lapjax.env.laparoscope import LaparoscopeEnv


def test_numpy_implementations_equal_the_jax_step():
    env = LaparoscopeEnv(n_azimuth=180)
    s = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 5))
    arr = bench_env._task_arrays(s)
    acts = np.asarray(jax.random.uniform(jax.random.PRNGKey(1), (5, 3), minval=-1.2, maxval=1.2))
    venv = bench_env.NumpyVecEnv(arr["q"], np.zeros(5), np.zeros(5), arr["base"], arr["incision"], arr["lesion"],
                                 arr["scope"], arr["heading"], arr["links"], arr["norm"], env.params, 600)
    loops = [bench_env.TutorialArmEnv(arr["q"][i], arr["base"][i], arr["incision"][i], arr["lesion"][i],
                                      arr["scope"][i], arr["heading"][i], arr["links"][i], arr["norm"][i],
                                      env.params, 600) for i in range(5)]
    step = jax.jit(jax.vmap(env.step))
    for _ in range(3):
        s = step(s, jnp.asarray(acts))
        obs, rew, done = venv.step(acts)
        np.testing.assert_allclose(obs, np.asarray(s.obs), atol=2e-5)
        np.testing.assert_allclose(rew, np.asarray(s.reward), atol=2e-5)
        np.testing.assert_array_equal(done, np.asarray(s.done) > 0)
        for i, e in enumerate(loops):
            o, r, d = e.step(acts[i])
            np.testing.assert_allclose(o, np.asarray(s.obs[i]), atol=5e-5)
            assert r == pytest.approx(float(s.reward[i]), abs=5e-5) and d == bool(s.done[i])


def test_cli_bench_env_json(capsys):
    argv = ["bench", "env", "--sizes", "1,4", "--steps", "3", "--loop-envs", "2", "--repeats", "1", "--json"]
    assert main(argv) == 0
    res = json.loads(capsys.readouterr().out)
    impls = {(r["impl"], r["n_envs"]) for r in res["rows"]}
    assert {("jax", 1), ("jax", 4), ("numpy-vec", 4), ("python-loop", 2)} <= impls
    assert all(r["steps_per_s"] > 0 for r in res["rows"])
    assert [r["n_envs"] for r in res["ratios"]] == [1, 4]
    assert all(r["max_abs_dq_vs_jax"] < 1e-4 for r in res["rows"] if r["impl"] == "numpy-vec")
    assert "jax scan" in bench_env.format_table(res)
    dev = res["device"]  # the device record every benchmark JSON carries
    assert dev["backend"] == jax.default_backend() and dev["count"] == jax.device_count()
    assert dev["kind"] == jax.devices()[0].device_kind and dev["matmul_precision"]


def test_default_sizes_grow_on_an_accelerator():
    from lapjax.bench import learner

    assert bench_env.default_sizes("cpu") == (1, 64, 1024, 4096, 16384)
    for accel in ("gpu", "tpu", "cuda", "rocm"):
        assert max(bench_env.default_sizes(accel)) == 2 ** 20
        assert learner.default_seeds(accel) == (1, 8, 32, 128, 512, 1024)
    assert learner.default_seeds("cpu") == (1, 8, 32)


def test_cli_bench_env_bad_sizes(capsys):
    assert main(["bench", "env", "--sizes", "0,x"]) == 2
    assert "--sizes" in capsys.readouterr().err


@pytest.mark.parametrize("argv, key", [
    (["learner", "--seeds", "0"], "--seeds"), (["learner", "--networks", "paper,big"], "--networks"),
    (["learner", "--iters", "0"], "--iters"), (["learner", "--time-limit", "0"], "--time-limit"),
    (["sweep", "--runs", "1,x"], "--runs"), (["sweep", "--devices", "0"], "--devices"),
    (["sweep", "--repeats", "0"], "--repeats"), (["sweep", "--cpu-devices", "-1"], "--cpu-devices"),
    (["sweep", "--time-limit", "-5"], "--time-limit"), (["sweep", "--preset", "huge"], "--preset"),
])
def test_cli_bench_bad_flags_exit_2_naming_the_flag(argv, key, capsys):
    # refused before anything is compiled
    assert main(["bench", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert key in err and len(err.splitlines()) == 1
