"""Two JAX processes on localhost (``jax.distributed``, one CPU device each, gloo
collectives) run the tests/test_sweep.py sweep into one shared directory and write the
same results.csv / metrics.csv bytes as one process.

Each process holds only its own device's runs (3 runs padded to 4: 2 per process);
process 0 gathers the outputs (``process_allgather``) and writes the files, both write
their shards of every checkpoint.  A free port per test and a hard timeout: a hang fails
the test instead of stalling the suite.
"""

import json
import socket
import subprocess

from lapjax.cli import main
from test_sweep import cli_env, spec_dict, sweep_cmd, toml_text

TIMEOUT_S = 600  # both processes together, compile included (a 2-core CI machine)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_equal_one(tmp_path, capsys):
    file = tmp_path / "tiny.toml"
    file.write_text(toml_text(spec_dict()))
    two = tmp_path / "two"
    coord = f"127.0.0.1:{_free_port()}"
    procs = [subprocess.Popen(
        sweep_cmd(file, two, "--coordinator", coord, "--num-processes", "2",
                  "--process-id", str(i)),
        env=cli_env(JAX_NUM_CPU_DEVICES="1"), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True) for i in range(2)]
    one = tmp_path / "one"
    try:
        assert main(["sweep", str(file), "--out", str(one), "--no-progress"]) == 0
        errs = [p.communicate(timeout=TIMEOUT_S)[1] for p in procs]
    finally:
        for p in procs:
            p.kill()
    for p, err in zip(procs, errs):
        assert p.returncode == 0, err[-3000:]
    for name in ("results.csv", "metrics.csv", "groups/g001/eval.csv", "groups/g001/metrics.csv"):
        assert (two / name).read_bytes() == (one / name).read_bytes(), name
    dev = json.loads((two / "groups/g000/summary.json").read_text())["device"]
    assert dev["process_count"] == 2 and dev["count"] == 2
    # every process wrote its shards of the checkpoint (orbax's multi-process save) ...
    state = two / "groups/g001/checkpoints/1/state"
    for i in range(2):
        assert any(p.is_file() for p in (state / f"ocdbt.process_{i}").rglob("*")), i
    # ... and one process reads it back whole (4 padded runs -> the 3 real ones)
    capsys.readouterr()
    assert main(["evaluate", "--run", str(two / "groups/g001"), "--n", "16", "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)["runs"]) == 3


LOST_BOUND_S = 120  # the bound on how long a survivor may wait for a dead peer


def test_killed_process_stops_the_other_and_a_rerun_completes(tmp_path, capsys):
    """kill -9 of process 1 mid-sweep: process 0 exits non-zero within the bound with a
    line naming the lost process; the same command rerun on both processes resumes and
    ends with the files of an uninterrupted one-process sweep."""
    import os
    import signal
    import time

    spec = spec_dict()
    spec["static"] = {"total_steps": [1600]}  # 10 chunks: time to kill one mid-way
    file = tmp_path / "long.toml"
    file.write_text(toml_text(spec))
    two = tmp_path / "two"

    def start():
        coord = f"127.0.0.1:{_free_port()}"
        return [subprocess.Popen(
            sweep_cmd(file, two, "--coordinator", coord, "--num-processes", "2",
                      "--process-id", str(i)),
            env=cli_env(JAX_NUM_CPU_DEVICES="1", LAPJAX_PEER_TIMEOUT_S="20"),
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for i in range(2)]

    procs = start()
    ckpts = two / "groups" / "g000" / "checkpoints"
    try:
        t0 = time.time()
        while not (ckpts.is_dir() and any(p.name.isdigit() and int(p.name) >= 2
                                          for p in ckpts.iterdir())):
            assert time.time() - t0 < TIMEOUT_S, "no checkpoint"
            assert procs[0].poll() is None, procs[0].communicate()[1][-3000:]
            time.sleep(0.2)
        os.kill(procs[1].pid, signal.SIGKILL)
        t_kill = time.time()
        err = procs[0].communicate(timeout=LOST_BOUND_S)[1]
        waited = time.time() - t_kill
    finally:
        for p in procs:
            p.kill()
    assert procs[0].returncode != 0, err[-3000:]
    assert waited < LOST_BOUND_S
    assert "lapjax: process 1 of 2 was lost" in err, err[-3000:]
    assert not (two / "groups" / "g000" / "summary.json").exists()  # it really stopped early

    one = tmp_path / "one"
    procs = start()  # the same command again, on both processes
    try:
        assert main(["sweep", str(file), "--out", str(one), "--no-progress"]) == 0
        errs = [p.communicate(timeout=TIMEOUT_S)[1] for p in procs]
    finally:
        for p in procs:
            p.kill()
    for p, e in zip(procs, errs):
        assert p.returncode == 0, e[-3000:]
    for name in ("results.csv", "metrics.csv", "groups/g000/eval.csv"):
        assert (two / name).read_bytes() == (one / name).read_bytes(), name
