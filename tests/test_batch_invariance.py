"""A run's numbers depend on its seed and settings only: the same seed trained alone, as
one of six runs, and as one of six runs over four devices writes the same bytes in
``metrics.csv`` and ``eval.csv`` (the runs go through one fixed-width computation,
:func:`lapjax.train.program.over_runs`).  ``fast``: alone == six runs on one device == six
runs on four; ``efficient``: alone == six runs on four.  At the ``fast`` and ``efficient`` network sizes, in
one process with four CPU devices (a fresh one: the device count is fixed at start)."""

import os
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent("""
    import csv, io, sys, tempfile
    import jax
    from lapjax.train import presets
    from lapjax.runs import driver
    from lapjax.runs.devices import run_mesh

    preset, agent = sys.argv[1], sys.argv[2]
    over = {"agent": agent} if agent != "ddpg" else {}
    base = presets.apply_overrides(presets.preset(preset), over)
    base = presets.apply_overrides(base, {
        "episode_length": 60, "num_envs": 4, "warmup_steps": 64, "buffer_size": 2048,
        "total_steps": 512, "chunk_steps": 256, "eval_every": 256, "eval_n": 8,
        "task_pool": 8, "updates_per_iter": 2})
    one, four = run_mesh(jax.devices()[:1]), run_mesh(jax.devices()[:4])

    def rows(d, name):
        with open(d + "/" + name, newline="") as fh:
            # the run column is the run's index in its program; everything from seed on
            return [r[1:] for r in list(csv.reader(fh))[1:]]

    def train(seeds, offset, mesh):
        d = tempfile.mkdtemp()
        s = presets.apply_overrides(base, {"seeds": seeds, "seed_offset": offset})
        driver.run_training(s, {}, d, progress=False, plot=False, mesh=mesh)
        return {n: rows(d, n) for n in ("metrics.csv", "eval.csv")}

    # six runs on four devices (padded to 8, two per device); for fast also on one device
    six4 = train(6, 0, four)
    six1 = train(6, 0, one) if preset == "fast" else None
    for seed in (0, 3):
        alone = train(1, seed, one)
        for name in ("metrics.csv", "eval.csv"):
            mine = alone[name]
            assert mine
            for other in (six4, six1) if six1 else (six4,):
                got = [r for r in other[name] if r[0] == str(seed)]
                assert got == mine, (preset, seed, name, got, mine)
    # the seeds really differ (a constant run would pass the comparisons trivially)
    by = {s: [r[1:] for r in six4["metrics.csv"] if r[0] == str(s)] for s in range(6)}
    assert len({str(v) for v in by.values()}) == 6, (preset, by)
    print("ok", preset, len(six4["metrics.csv"]), "episodes")
""")


# ``efficient``: 128x128, HER, 3-step returns, 2 updates per iteration at this scale
# (85 s here for its three programs, measured alone 2026-12-17)
# every agent on the efficient recipe (the ddpg rows: TD3, the presets' own learner)
@pytest.mark.parametrize("preset,agent", [("fast", "ddpg"), ("efficient", "ddpg"),
                                          ("efficient", "sac"), ("efficient", "crossq")])
def test_a_seed_alone_equals_it_in_six_runs_on_one_and_four_devices(preset, agent):
    # XLA's optimisations on: with them off (JAX_DISABLE_MOST_OPTIMIZATIONS) the guarantee
    # does not hold (measured: alone and in six runs differ in the 6th digit)
    env = {k: v for k, v in os.environ.items()
           if k not in ("XLA_FLAGS", "JAX_DISABLE_MOST_OPTIMIZATIONS")}
    env.update(JAX_NUM_CPU_DEVICES="4", JAX_PLATFORMS="cpu")
    p = subprocess.run([sys.executable, "-c", SCRIPT, preset, agent], capture_output=True,
                       text=True,
                       timeout=900, env=env)
    assert p.returncode == 0, p.stderr[-3000:]
    assert p.stdout.startswith(f"ok {preset}")
