"""Checkpoints: resume == uninterrupted (bitwise on CPU), corrupt/mismatched errors,
non-finite losses stop the run naming step and seed."""

import json
import shutil

import pytest

from lapjax.runs import checkpoint, driver, rundir
from lapjax import jsonout
from lapjax.train import program
import golden
from tiny_run import TINY, tiny_settings


def _settings(**kw):
    return tiny_settings(**kw)


def _strip(summary):
    """A summary as summary.json holds it (strict JSON: NaN as null), less its wall times."""
    s = json.loads(jsonout.dumps(summary))
    s["mean"].pop("wall_s")
    for r in s["runs"]:
        r.pop("wall_s")
    return s


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("full")
    summary = driver.run_training(_settings(), {}, out, progress=False, plot=False)
    return out, summary


def _kill_after_first_chunk_and_resume(settings: dict, out) -> dict:
    """Train ``settings`` into ``out`` for one chunk only (a killed process), then
    ``resume=True`` to the end; returns the resumed run's summary."""
    driver.run_training(settings, {}, out, progress=False, max_chunks=1, plot=False)
    # a killed process may have written rows after its last checkpoint
    with open(out / "metrics.csv", "a") as fh:
        fh.write("0,0,999,999,1.0,1,1\n")
    assert checkpoint.latest_step(out) == 0
    return driver.run_training(settings, {}, out, resume=True, progress=False, plot=False)


def _assert_same_bytes(out, full) -> None:
    """metrics.csv and eval.csv of ``out`` equal ``full``'s byte for byte, with one line
    ending ("\n") throughout; a failure names the file and its first differing line."""
    for name in ("metrics.csv", "eval.csv"):
        got, want = (out / name).read_bytes(), (full / name).read_bytes()
        if got != want:
            a, b = got.split(b"\n"), want.split(b"\n")
            i = next((i for i, (x, y) in enumerate(zip(a, b)) if x != y), min(len(a), len(b)))
            pytest.fail(f"{name}: resumed != uninterrupted from line {i + 1} "
                        f"({len(a)} vs {len(b)} lines): {a[i:i + 1]} vs {b[i:i + 1]}")
        assert b"\r" not in want


def test_golden_ring(uninterrupted):
    """tests/golden.py: the tiny ring-buffer TD3 run writes the committed bytes."""
    golden.check("ring", uninterrupted[0])


def test_resume_equals_uninterrupted(uninterrupted, tmp_path):
    full, summary = uninterrupted
    out = tmp_path / "killed"
    resumed = _kill_after_first_chunk_and_resume(_settings(), out)
    _assert_same_bytes(out, full)
    assert _strip(resumed) == _strip(summary)
    assert summary["mean"]["env_steps"] == 480 and summary["n_runs"] == 2
    # every chunk saved; only the last `keep` steps remain
    assert checkpoint.latest_step(out) == 2


def test_resume_with_other_settings_is_refused(uninterrupted, tmp_path):
    full, _ = uninterrupted
    out = tmp_path / "copy"
    shutil.copytree(full, out)
    with pytest.raises(checkpoint.CheckpointError, match="different settings.*hidden"):
        driver.run_training(_settings(hidden=(8, 8)), {}, out, resume=True, progress=False)


def test_mismatched_checkpoint_shape_is_clear(uninterrupted, tmp_path):
    full, _ = uninterrupted
    out = tmp_path / "mismatch"
    shutil.copytree(full, out)
    rec = json.loads((out / "run.json").read_text())
    rec["settings"]["hidden"] = [8, 8]
    (out / "run.json").write_text(json.dumps(rec))
    with pytest.raises(checkpoint.CheckpointError, match="does not match"):
        rundir.load_run(out)


def test_corrupt_checkpoint_is_clear(uninterrupted, tmp_path):
    full, _ = uninterrupted
    out = tmp_path / "corrupt"
    shutil.copytree(full, out)
    step = out / "checkpoints" / "2" / "state"
    for f in step.rglob("*"):
        if f.is_file():
            f.write_bytes(b"garbage")
    with pytest.raises(checkpoint.CheckpointError, match="corrupt|unreadable|does not match"):
        rundir.load_run(out)
    with pytest.raises(checkpoint.CheckpointError, match="no run.json"):
        rundir.load_run(tmp_path)


def test_load_run_policy(uninterrupted):
    import jax
    import numpy as np

    full, _ = uninterrupted
    env, policy = rundir.load_run_policy(full)
    obs = jax.random.normal(jax.random.PRNGKey(0), (env.observation_size,))
    a = jax.jit(policy)(obs)
    assert a.shape == (3,) and np.all(np.abs(np.asarray(a)) <= 1)
    # jit and eager may fuse differently: equal up to float32 rounding
    np.testing.assert_allclose(np.asarray(a), np.asarray(policy(obs)), rtol=0, atol=1e-6)
    # eval_actor picks the online actor or its Polyak-averaged target copy
    settings, _, _, prog, _, state = rundir.load_run(full)
    agent = prog.trainer.agent
    for which, tree in (("online", state.agent.actor), ("target", state.agent.target_actor)):
        got = program.policy_params(state, {**settings, "eval_actor": which})
        one = jax.tree.map(lambda x: x[0], got)
        ref = agent.policy(jax.tree.map(lambda x: x[0], tree), obs[None])[0]
        np.testing.assert_array_equal(agent.policy(one, obs[None])[0], ref)
    on = agent.policy(jax.tree.map(lambda x: x[0], state.agent.actor), obs[None])
    tg = agent.policy(jax.tree.map(lambda x: x[0], state.agent.target_actor), obs[None])
    assert not np.allclose(on, tg)  # the two really differ after training


def test_nonfinite_loss_names_step_and_seed(tmp_path):
    """A run of one seed stops (with several, the diverged run is frozen and the others
    go on: tests/test_diverge.py)."""
    # env.distance_weight is an array leaf: the shared tiny program is reused as is
    s = _settings(seeds=1, **{"env.distance_weight": 1e38})  # squares overflow -> inf TD loss
    with pytest.raises(driver.NonFiniteLoss, match=r"env step \d+.*seed 0"):
        driver.run_training(s, {}, tmp_path / "nan", progress=False, plot=False)
    assert checkpoint.latest_step(tmp_path / "nan") is None  # nothing bad was saved


def _cli_args(settings: dict, out, *extra) -> list[str]:
    """argv of ``lapjax train`` in a fresh Python process giving ``settings``."""
    import sys

    sets = []
    for k in sorted(set(TINY) | {"total_steps", "eval_every"}):
        v = settings[k]
        sets += ["--set", f"{k}={tuple(v) if isinstance(v, (list, tuple)) else v}"]
    return [sys.executable, "-m", "lapjax.cli", "train", "--preset", "fast", *sets,
            "--no-progress", "--out", str(out), *extra]


def _finished_steps(out) -> list[int]:
    """Checkpoint steps whose directory is final (orbax renames a temporary one)."""
    d = out / "checkpoints"
    return sorted(int(p.name) for p in d.iterdir() if p.name.isdigit()) if d.is_dir() else []


def test_lr_schedule_spans_the_whole_budget_not_one_chunk(tmp_path):
    """The compiled chunk is cached without the budget (program_for); the schedule's
    horizon is data, so after chunk 1 of 3 the lr is part-way down the cosine, not final."""
    import numpy as np

    from lapjax.agents.ddpg import cosine_scale

    settings = _settings(lr_final=0.1, critic_lr=1e-3)
    out = tmp_path / "sched"
    driver.run_training(settings, {}, out, progress=False, max_chunks=1, plot=False)
    cfg = program.build_config(settings)
    assert cfg.n_chunks == 3
    *_, state = rundir.load_run(out)
    last_i = cfg.chunk_iters - 1  # the last iteration of chunk 1 updated the critic
    want = 1e-3 * float(cosine_scale(last_i / (cfg.total_iters - 1), 0.1))
    np.testing.assert_allclose(state.agent.critic_opt.hyperparams["learning_rate"], want,
                               rtol=1e-5)
    assert want > 5e-4  # far from the final 1e-4
    driver.run_training(settings, {}, out, resume=True, progress=False, plot=False)
    *_, state = rundir.load_run(out)
    np.testing.assert_allclose(state.agent.critic_opt.hyperparams["learning_rate"], 1e-4,
                               rtol=1e-5)


def test_run_of_another_format_is_refused(uninterrupted, tmp_path):
    full, _ = uninterrupted
    old = tmp_path / "old"
    shutil.copytree(full, old)
    rec = json.loads((old / "run.json").read_text())
    rec["format"] = 1
    (old / "run.json").write_text(json.dumps(rec))
    with pytest.raises(checkpoint.CheckpointError, match="run format 1"):
        rundir.load_run(old)
    with pytest.raises(checkpoint.CheckpointError, match="run format 1"):
        driver.run_training(_settings(), {}, old, resume=True, progress=False, plot=False)


def test_budget_not_a_multiple_of_the_chunk_is_exact(tmp_path, capsys):
    """362 env steps with 4 envs: 91 iterations (364 env steps, rounded up by less than
    one vector step, said on stderr) in chunks of 40, 40 and a shorter last one of 11;
    resuming after the second chunk equals the uninterrupted run bitwise."""
    import csv

    s = _settings(total_steps=362, eval_every=320)
    b = program.budget(s)
    assert (b.chunk_iters, b.n_chunks, b.last_iters, b.env_steps) == (40, 3, 11, 364)
    assert program.budget(_settings(total_steps=400)).env_steps == 400
    full = tmp_path / "full"
    capsys.readouterr()
    summary = driver.run_training(s, {}, full, progress=False, plot=False)
    assert "training 364 env steps" in capsys.readouterr().err
    assert summary["mean"]["env_steps"] == 364
    assert [r["env_steps"] for r in summary["runs"]] == [364, 364]
    with open(full / "eval.csv") as fh:
        ev = list(csv.DictReader(fh))
    assert [int(r["env_steps"]) for r in ev] == [320, 320, 364, 364]
    with open(full / "metrics.csv") as fh:
        assert max(int(r["env_steps"]) for r in csv.DictReader(fh)) <= 364
    out = tmp_path / "killed"
    driver.run_training(s, {}, out, progress=False, max_chunks=2, plot=False)
    assert checkpoint.latest_step(out) == 1
    resumed = driver.run_training(s, {}, out, resume=True, progress=False, plot=False)
    assert (out / "metrics.csv").read_bytes() == (full / "metrics.csv").read_bytes()
    assert (out / "eval.csv").read_bytes() == (full / "eval.csv").read_bytes()
    assert _strip(resumed) == _strip(summary)


def _tree_bytes(d) -> dict:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*"))
            if p.is_file() and p.name != ".lock"}


def test_second_writer_is_refused_and_a_stale_lock_is_taken_over(uninterrupted, tmp_path,
                                                                  capsys):
    """A live process holds DIR/.lock: `lapjax train --resume`, a fresh `lapjax train` and
    `lapjax demo` (which would start DIR afresh) on DIR exit 2 naming its pid and change
    no file; once it is dead (SIGKILL, no clean
    release) the lock is stale and the next writer takes it over."""
    import os
    import signal
    import subprocess
    import sys

    from lapjax.runs import runlock
    from lapjax.cli import main

    full, _ = uninterrupted
    out = tmp_path / "busy"
    shutil.copytree(full, out)
    before = _tree_bytes(out)
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from lapjax.runs import runlock; "
         "runlock.acquire(sys.argv[1]); print('locked', flush=True); time.sleep(300)", str(out)],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        capsys.readouterr()
        for argv in (["train", "--resume", "--no-progress", "--out", str(out)],
                     ["train", "--no-progress", "--out", str(out)],
                     ["demo", "--no-progress", "--out", str(out)]):
            assert main(argv) == 2
            err = capsys.readouterr().err.strip().splitlines()
            assert len(err) == 1 and f"in use by process {holder.pid}" in err[0], err
        assert _tree_bytes(out) == before
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=60)
    assert runlock.holder(out) == holder.pid  # left behind by the killed process
    with runlock.acquire(out):
        assert runlock.holder(out) == os.getpid()


def test_resume_without_a_checkpoint_says_nothing_was_saved(tmp_path):
    out = tmp_path / "early"
    assert driver.run_training(_settings(), {}, out, progress=False, max_chunks=0,
                                 plot=False) == {}
    with pytest.raises(checkpoint.CheckpointError, match="nothing was saved.*without --resume"):
        driver.run_training(_settings(), {}, out, resume=True, progress=False, plot=False)


def test_corrupt_checkpoint_cli_prints_one_line(uninterrupted, tmp_path):
    """`lapjax evaluate` on a truncated checkpoint file: exit 2, one line on stderr (no
    asyncio 'Event loop is closed' tracebacks after it), in a fresh process."""
    import subprocess
    import sys

    full, _ = uninterrupted
    out = tmp_path / "trunc"
    shutil.copytree(full, out)
    data = sorted((out / "checkpoints" / "2" / "state" / "d").iterdir())
    with open(data[0], "r+b") as fh:
        fh.truncate(10)
    p = subprocess.run([sys.executable, "-m", "lapjax", "evaluate", "--run", str(out), "--n", "16"],
                       capture_output=True, text=True, timeout=600)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1 and "corrupt" in lines[0], p.stderr[-3000:]
