"""A run directory written before the package was split into subpackages (format 3,
commit 45e4f53, tests/data/run_format3_before_layout: tests/golden.py's ``ring`` run
stopped after its first of three chunks) still loads, and resuming it with today's code
finishes the run with the committed golden bytes of the uninterrupted run."""

import shutil
from pathlib import Path

import numpy as np

import golden
from lapjax.runs import driver, rundir
from tiny_run import tiny_settings

OLD = Path(__file__).parent / "data" / "run_format3_before_layout"


def test_an_old_run_resumes_to_the_golden_bytes(tmp_path):
    out = tmp_path / "old"
    shutil.copytree(OLD, out)
    assert rundir.read_run_record(out)["settings"] == {
        k: list(v) if isinstance(v, tuple) else v for k, v in tiny_settings().items()}
    summary = driver.run_training(tiny_settings(), {}, out, resume=True, progress=False,
                                  plot=False)
    assert summary["n_runs"] == 2
    golden.check("ring", out)


def test_an_old_run_loads_its_policy():
    env, policy = rundir.load_run_policy(OLD)
    import jax

    state = env.reset(jax.random.PRNGKey(0))
    action = np.asarray(policy(state.obs))
    assert action.shape == (env.action_size,)
    assert np.all(np.abs(action) <= 1.0)
