"""``lapjax sweep``: file schema, results.csv / metrics.csv, resume after a kill, and the
runs axis sharded over 4 forced CPU devices == one device (bitwise).

One tiny sweep (the suite's shared static settings, :mod:`tiny_run`): 2 groups
(``[static] total_steps = [160, 320]``: one compiled program serves both) x 3 runs
(``[grid] actor_lr``, 1 seed; 3 is not a multiple of 4 devices, so one padding run).
The 4-device run is a subprocess started before the in-process reference, so the two
overlap.
"""

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import golden
from lapjax.runs import sweep
from lapjax.cli import main
from tiny_run import TINY

GRID = [1e-4, 1e-3, 3e-3]
TOTALS = [160, 320]


def spec_dict() -> dict:
    fixed = {k: v for k, v in TINY.items() if k not in ("seeds", "total_steps")}
    fixed["eval_every"] = 160
    return {"preset": "fast", "seeds": 1, "set": fixed, "grid": {"actor_lr": GRID},
            "static": {"total_steps": TOTALS}}


def toml_text(d: dict) -> str:
    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)

    lines = [f'preset = "{d["preset"]}"', f"seeds = {d['seeds']}"]
    for t in ("set", "grid", "static"):
        lines.append(f"[{t}]")
        lines += [f'"{k}" = {val(v)}' for k, v in d[t].items()]
    return "\n".join(lines) + "\n"


def cli_env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_NUM_CPU_DEVICES")}
    return {**env, "MPLBACKEND": "Agg", "JAX_PLATFORMS": "cpu", **extra}


def sweep_cmd(file, out, *extra) -> list[str]:
    return [sys.executable, "-m", "lapjax.cli", "sweep", str(file), "--out", str(out),
            "--no-progress", *extra]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """(file, reference dir (1 device, in process), 4-device dir (subprocess))."""
    root = tmp_path_factory.mktemp("sweep")
    file = root / "tiny.toml"
    file.write_text(toml_text(spec_dict()))
    four = root / "four"
    proc = subprocess.Popen(sweep_cmd(file, four), env=cli_env(JAX_NUM_CPU_DEVICES="4"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ref = root / "ref"
    try:
        assert main(["sweep", str(file), "--out", str(ref), "--no-progress"]) == 0
        out, err = proc.communicate(timeout=900)
    finally:
        proc.kill()
    assert proc.returncode == 0, err[-3000:]
    return file, ref, four


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_spec_api_and_groups():
    spec = sweep.spec_from_dict(spec_dict())
    assert (spec.preset, spec.seeds, spec.grid, spec.static) == (
        "fast", 1, {"actor_lr": GRID}, {"total_steps": TOTALS})
    gs = sweep.groups(spec)
    assert [g["total_steps"] for g in gs] == TOTALS and all(g["hidden"] == (16, 16) for g in gs)
    assert sweep.n_runs(spec) == 3
    # every shipped sweep file parses and validates
    for f in sorted(Path("sweeps").glob("*.toml")):
        s = sweep.load(f)
        assert len(sweep.groups(s)) >= 1, f
    # [static]: the product of its lists, in the order written; hidden = [8, 16] is two choices
    s = sweep.spec_from_dict({"preset": "fast", "static": {"num_envs": [2, 4], "hidden": [8, [16, 16]]}})
    assert [(g["num_envs"], g["hidden"]) for g in sweep.groups(s)] == [
        (2, (8,)), (2, (16, 16)), (4, (8,)), (4, (16, 16))]


def test_updates_at_is_the_program_counter():
    """The closed-form update count against a brute-force count of the schedule."""
    from lapjax.train.program import updates_at

    for n, every, per, warm in [(4, 1, 1, 32), (3, 2, 5, 10), (1, 3, 2, 0), (16, 1, 16, 2000)]:
        s = {"num_envs": n, "update_every": every, "updates_per_iter": per, "warmup_steps": warm}
        for iters in range(0, 200, 7):
            brute = sum(per for i in range(iters) if (i + 1) % every == 0 and (i + 1) * n >= warm)
            assert updates_at(s, iters * n) == brute


def test_results_schema_and_contents(runs):
    file, ref, _ = runs
    rec = json.loads((ref / "sweep.json").read_text())
    assert [g["name"] for g in rec["groups"]] == ["g000", "g001"]
    spec = sweep.load(file)
    keys = sweep.setting_keys(spec)
    with open(ref / "results.csv", newline="") as fh:
        header = next(csv.reader(fh))
    assert header == ["group", "run", "seed"] + keys + [
        "env_steps", "updates", "success_rate", "median_steps_to_target", "median_ratio_to_min",
        "total_reward", "final", "diverged_at", "diverged_loss"]
    assert keys == sorted(keys) and {"actor_lr", "hidden", "total_steps", "descriptor"} <= set(keys)
    rows = _rows(ref / "results.csv")
    # g000: 160 steps, one evaluation; g001: 320 steps, evaluations at 160 and 320
    assert [(r["group"], r["run"], r["env_steps"], r["final"]) for r in rows] == (
        [("g000", str(i), "160", "1") for i in range(3)] +
        [("g001", str(i), "160", "0") for i in range(3)] +
        [("g001", str(i), "320", "1") for i in range(3)])
    assert {r["hidden"] for r in rows} == {"16x16"} and {r["seed"] for r in rows} == {"0"}
    assert {(r["diverged_at"], r["diverged_loss"]) for r in rows} == {("", "")}  # all healthy
    assert [float(r["actor_lr"]) for r in rows[:3]] == GRID
    assert [r["total_steps"] for r in rows] == ["160"] * 3 + ["320"] * 6
    for g, n_final in (("g000", 3), ("g001", 3)):
        summ = json.loads((ref / "groups" / g / "summary.json").read_text())
        final = [r for r in rows if r["group"] == g and r["final"] == "1"]
        assert len(final) == n_final
        for r, run in zip(final, summ["runs"]):  # the program's own counters
            assert int(r["updates"]) == run["updates"] and int(r["env_steps"]) == run["env_steps"]
            assert float(r["success_rate"]) == run["success_rate"]
            assert float(r["total_reward"]) == run["mean_total_reward"]
            assert float(r["actor_lr"]) == run["actor_lr"]
    # metrics.csv: every group's episodes, a group column first, in group order
    lines = (ref / "metrics.csv").read_text().splitlines()
    want = ["group," + (ref / "groups/g000/metrics.csv").read_text().splitlines()[0]]
    for g in ("g000", "g001"):
        want += [f"{g},{x}" for x in (ref / "groups" / g / "metrics.csv").read_text().splitlines()[1:]]
    assert lines == want and len(lines) > 1


def test_golden_sweep(runs):
    """tests/golden.py: the one-device sweep writes the committed bytes."""
    golden.check("sweep", runs[1])


def test_sharded_over_4_devices_equals_one_device(runs):
    """3 runs padded to 4 over 4 forced CPU devices: the same bytes as one device."""
    _, ref, four = runs
    for name in ("results.csv", "metrics.csv", "groups/g001/eval.csv", "groups/g001/metrics.csv"):
        assert (four / name).read_bytes() == (ref / name).read_bytes(), name
    dev = json.loads((four / "groups/g000/summary.json").read_text())["device"]
    assert dev["count"] == 4
    summ = json.loads((four / "groups/g000/summary.json").read_text())
    assert summ["n_runs"] == 3  # the padding run is in no output


def test_kill_mid_sweep_then_rerun_equals_uninterrupted(runs, tmp_path):
    file, ref, _ = runs
    spec = sweep.load(file)
    out = tmp_path / "killed"
    part = sweep.run_sweep(spec, out, progress=False, max_chunks=2)  # g000 whole, g001 1 of 2
    assert not part["done"] and (out / "groups/g000/summary.json").exists()
    assert not (out / "groups/g001/summary.json").exists()
    # a killed process may have written rows after its last checkpoint
    with open(out / "groups/g001/metrics.csv", "a") as fh:
        fh.write("0,0,999,999,1.0,1,1\n")
    with open(out / "results.csv", "a") as fh:
        fh.write("g001,0,0,junk\n")
    g000 = (out / "groups/g000/summary.json").stat().st_mtime_ns
    assert main(["sweep", str(file), "--out", str(out), "--no-progress"]) == 0
    assert (out / "groups/g000/summary.json").stat().st_mtime_ns == g000  # skipped
    for name in ("results.csv", "metrics.csv", "groups/g001/eval.csv"):
        assert (out / name).read_bytes() == (ref / name).read_bytes(), name
    again = sweep.run_sweep(spec, out, progress=False)  # all finished: nothing trained
    assert [g["skipped"] for g in again["groups"]] == [True, True] and again["done"]
    assert (out / "results.csv").read_bytes() == (ref / "results.csv").read_bytes()
    # another sweep into the same directory is refused, naming what differs
    other = {**spec_dict(), "grid": {"actor_lr": [1e-4]}}
    with pytest.raises(Exception, match="holds another sweep.*grid"):
        sweep.run_sweep(sweep.spec_from_dict(other), out, progress=False)


def test_every_json_file_is_strict(runs):
    """sweep.json, every group's run.json / summary.json and checkpoint metadata parse with
    NaN and Infinity refused."""
    from lapjax import jsonout

    _, ref, four = runs
    files = sorted(ref.rglob("*.json")) + sorted(four.rglob("*.json"))
    names = {f.name for f in files}
    assert {"sweep.json", "run.json", "summary.json"} <= names, names
    for f in files:
        jsonout.loads_strict(f.read_text())


def test_group_is_a_run_directory(runs, capsys):
    _, ref, _ = runs
    g = ref / "groups" / "g001"
    for f in ("metrics.csv", "eval.csv", "summary.json", "curves.png", "run.json"):
        assert (g / f).exists(), f
    capsys.readouterr()
    assert main(["evaluate", "--run", str(g), "--n", "16", "--lesion-seed", "3", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["n"] == 16 and len(res["runs"]) == 3


def test_sweep_report_reads_results(runs, capsys):
    """`lapjax sweep report DIR` (lapjax.report.sweep_report) through the sweep command: it reads
    this results.csv and sees the two settings columns that vary."""
    _, ref, _ = runs
    capsys.readouterr()
    assert main(["sweep", "report", str(ref), "--no-plot", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert len(res["settings"]) == 6


def test_resume_on_another_device_count(runs, tmp_path):
    """A group checkpointed on 4 devices (4 padded runs) resumes on one (3 runs): the
    real runs are taken out of the checkpoint and the sweep ends as the reference."""
    import shutil

    file, ref, four = runs
    out = tmp_path / "moved"
    shutil.copytree(four, out)
    g = out / "groups" / "g001"
    (g / "summary.json").unlink()
    shutil.rmtree(g / "checkpoints" / "1")  # as if killed before the last chunk's checkpoint
    assert main(["sweep", str(file), "--out", str(out), "--no-progress"]) == 0
    for name in ("results.csv", "metrics.csv", "groups/g001/eval.csv"):
        assert (out / name).read_bytes() == (ref / name).read_bytes(), name
