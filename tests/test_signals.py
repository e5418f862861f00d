"""Ctrl-C, SIGTERM and SIGKILL in ``lapjax train`` (a fresh process each): the first signal lets the
chunk in flight finish and be checkpointed, the process says how to resume and exits 130
(SIGINT) or 143 (SIGTERM); after a SIGTERM whose chunk does not finish within the grace
period, the process keeps the last checkpoint, says so and exits 143; after a SIGKILL
the last complete checkpoint is there.  Every time ``--resume`` ends with the bytes of an uninterrupted run."""

import json
import os
import signal
import subprocess
import time

import pytest

from lapjax.runs import checkpoint, driver
from test_checkpoint import _cli_args, _finished_steps, _settings, _strip

# every test here trains the same setting (one compiled program in this process)
N_CHUNKS = 16
SETTINGS = dict(total_steps=160 * N_CHUNKS, eval_every=160 * 8)


def _env(**extra):
    return {**os.environ, **extra}


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    settings = _settings(**SETTINGS)
    full = tmp_path_factory.mktemp("full")
    return settings, full, driver.run_training(settings, {}, full, progress=False, plot=False)


def _signal_after_first_checkpoint(argv, out, signum, env, delay=0.0, after_step=0):
    """Start ``argv``; send ``signum`` once checkpoint ``after_step`` (or a later one) is
    final.  A checkpoint ``k >= 1`` on disk means the save call of ``k - 1`` returned
    (chunks run in sequence), whatever the machine's load."""
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env)
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        steps = _finished_steps(out)
        if steps and steps[-1] >= after_step:
            time.sleep(delay)
            proc.send_signal(signum)
            break
        time.sleep(0.005)
    _, err = proc.communicate(timeout=120)
    return proc.returncode, err


def _resume_equals(settings, out, full, summary, env):
    resumed = subprocess.run(_cli_args(settings, out, "--resume"),
                             capture_output=True, text=True, timeout=600, env=env)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    for name in ("metrics.csv", "eval.csv"):
        assert (out / name).read_bytes() == (full / name).read_bytes()
    assert _strip(json.loads((out / "summary.json").read_text())) == _strip(summary)


def test_sigint_stops_at_a_chunk_boundary(tmp_path, uninterrupted):
    """Ctrl-C: the chunk in flight is checkpointed, the resume hint printed, exit 130 (the
    resume itself is the SIGTERM test's: both signals take the same path)."""
    settings, _, _ = uninterrupted
    out = tmp_path / "stopped"
    rc, err = _signal_after_first_checkpoint(_cli_args(settings, out), out, signal.SIGINT,
                                             _env())
    assert rc == 130, err[-2000:]
    last = err.strip().splitlines()[-1]
    assert "Traceback" not in err and f"lapjax train --resume --out {out}" in last, err[-2000:]
    assert "interrupted (SIGINT)" in last, last
    stopped_at = checkpoint.latest_step(out)
    assert stopped_at is not None and stopped_at < N_CHUNKS - 1


def test_sigterm_stops_at_a_chunk_boundary_then_resume_is_bitwise(tmp_path, uninterrupted):
    settings, full, summary = uninterrupted
    out = tmp_path / "stopped"
    rc, err = _signal_after_first_checkpoint(_cli_args(settings, out), out, signal.SIGTERM,
                                             _env())
    assert rc == 143, err[-2000:]
    last = err.strip().splitlines()[-1]
    assert "Traceback" not in err and f"lapjax train --resume --out {out}" in last, err[-2000:]
    assert "interrupted (SIGTERM)" in last, last
    stopped_at = checkpoint.latest_step(out)
    assert stopped_at is not None and stopped_at < N_CHUNKS - 1
    _resume_equals(settings, out, full, summary, _env())


def test_sigkilled_process_resumes_bitwise(tmp_path, uninterrupted):
    """``lapjax train`` SIGKILLed after some chunk's checkpoint (possibly while writing the
    next one): ``--resume`` in a fresh process ends with the bytes of the uninterrupted
    run (metrics.csv, eval.csv, summary)."""
    settings, full, summary = uninterrupted
    out = tmp_path / "killed"
    proc = subprocess.Popen(_cli_args(settings, out), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        steps = _finished_steps(out)
        if steps and steps[-1] >= 2:
            proc.send_signal(signal.SIGKILL)
            break
        time.sleep(0.005)
    proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read()[-2000:]
    killed_at = checkpoint.latest_step(out)
    assert killed_at is not None and killed_at < N_CHUNKS - 1  # it really stopped part-way
    _resume_equals(settings, out, full, summary, _env())


def test_sigterm_past_its_grace_keeps_the_last_checkpoint(tmp_path, uninterrupted):
    """A grace period of 0 s: the process does not wait for the chunk in flight (or the
    checkpoint being written) but exits 143 at once, naming the checkpoint it keeps; the
    resume loses nothing that checkpoint holds.  The signal waits for the second
    checkpoint on disk, so the first save has returned: no timing assumption."""
    import re

    settings, full, summary = uninterrupted
    out = tmp_path / "stopped"
    rc, err = _signal_after_first_checkpoint(_cli_args(settings, out), out, signal.SIGTERM,
                                             _env(LAPJAX_TERM_GRACE_S="0"), after_step=1)
    assert rc == 143, err[-2000:]
    assert "Traceback" not in err
    kept = re.search(r"did not finish within 0 s .*the last checkpoint \(env step (\d+) per run\)",
                     err)
    assert kept, err[-2000:]
    # checkpoint 1 on disk: the save of checkpoint 0 (160 env steps) has returned; the
    # process may not have recorded checkpoint 1's own save yet (it may be finishing)
    assert int(kept.group(1)) % 160 == 0 and 160 <= int(kept.group(1)) < 160 * N_CHUNKS
    _resume_equals(settings, out, full, summary, _env())


FINISH_SCRIPT = """
import os, signal, sys, time
sys.path.insert(0, {tests!r})
from lapjax.runs import driver
from test_checkpoint import _settings

finish = driver._finish
def slow_finish(*a, **kw):  # SIGTERM arrives after the last checkpoint, during _finish
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(1.5)  # longer than the grace period
    return finish(*a, **kw)
driver._finish = slow_finish
summary = driver.run_training(_settings(total_steps=320, eval_every=320), {{}}, {out!r},
                              progress=False, plot=False)
print("finished", summary["n_runs"])
"""


def test_sigterm_after_the_last_checkpoint_lets_the_run_finish(tmp_path):
    """Once the last chunk's checkpoint is written, a SIGTERM's grace timer no longer
    ends the process: summary.json is written and the exit code is 0."""
    import sys
    from pathlib import Path

    out = tmp_path / "run"
    script = FINISH_SCRIPT.format(tests=str(Path(__file__).parent), out=str(out))
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=600, env=_env(LAPJAX_TERM_GRACE_S="0.3"))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "finished" in proc.stdout and "did not finish" not in proc.stderr
    assert json.loads((out / "summary.json").read_text())["n_runs"] >= 1
