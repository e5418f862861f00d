"""A diverging run is recorded, not fatal: beside a healthy grid point, a run whose
critic learning rate is 1e20 turns its losses non-finite; the program freezes it there
(its state stops changing), the driver warns once and records ``diverged_at``, the
healthy runs' files are byte for byte those of a sweep without it, a resume keeps it
frozen, ``lapjax sweep report`` counts it as success 0, and ``fail_on_diverge`` stops."""

import contextlib
import csv
import io
import json

import jax
import numpy as np
import pytest

from lapjax.runs import checkpoint, driver, rundir
from lapjax.report import sweep_report
from lapjax.cli import main
from tiny_run import TINY, tiny_settings

HEALTHY, DIVERGING = 1e-3, 1e20


def _train(out, grid, **kw):
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        summary = driver.run_training(tiny_settings(), grid, out, progress=False, plot=False,
                                        **kw)
    return summary, err.getvalue()


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("diverge")
    healthy = _train(root / "healthy", {"critic_lr": [HEALTHY]})
    mixed = _train(root / "mixed", {"critic_lr": [HEALTHY, DIVERGING]})
    return root, healthy, mixed


def _lines(path, runs_kept):
    with open(path, newline="") as fh:
        lines = fh.read().split("\n")
    return [ln for ln in lines[1:] if ln and int(ln.split(",")[0]) in runs_kept]


def test_healthy_runs_are_unchanged_by_a_diverging_neighbour(runs):
    root, _, _ = runs
    for name in ("metrics.csv", "eval.csv"):
        want = _lines(root / "healthy" / name, {0, 1})
        assert want  # the healthy runs trained and were evaluated
        assert _lines(root / "mixed" / name, {0, 1}) == want, name


def test_diverged_runs_are_recorded_and_warned_once(runs):
    _, (healthy, _), (mixed, err) = runs
    per = mixed["runs"]
    assert [p["diverged_at"] is None for p in per] == [True, True, False, False]
    n_env = TINY["num_envs"]
    for p in per[2:]:
        assert p["critic_lr"] == DIVERGING
        assert p["diverged_loss"] in ("critic", "actor", "parameters")
        assert 0 < p["diverged_at"] <= TINY["total_steps"] and p["diverged_at"] % n_env == 0
        # frozen at the state before the diverging iteration: its counters stopped there
        assert p["env_steps"] == p["diverged_at"] - n_env
    warnings = [ln for ln in err.splitlines() if "warning" in ln]
    assert len(warnings) == 2, err
    for w, p in zip(warnings, per[2:]):
        assert f"env step {p['diverged_at']} " in w and f"seed {p['seed']} (run {p['run']}" in w
    # the mean counts a diverged run's success as 0; healthy ones as measured
    want = np.mean([p["success_rate"] for p in per[:2]] + [0.0, 0.0])
    assert mixed["mean"]["success_rate"] == pytest.approx(want)
    assert [p["success_rate"] for p in per[:2]] == [p["success_rate"] for p in healthy["runs"]]
    # no training episode of a frozen run is recorded after it diverged
    with open(runs[0] / "mixed" / "metrics.csv", newline="") as fh:
        for row in csv.DictReader(fh):
            r = int(row["run"])
            if r >= 2:
                assert int(row["env_steps"]) < per[r]["diverged_at"]


def test_a_diverged_run_stays_frozen(runs):
    """Its whole state (weights, optimiser, buffer, envs, keys) is the same after the
    second and the third chunk, and every weight is finite."""
    root, _, _ = runs
    states = [rundir.load_run(root / "mixed", step)[-1] for step in (1, 2)]
    for r in (2, 3):
        a, b = (jax.tree.map(lambda x: np.asarray(x[r]), s) for s in states)
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
            np.testing.assert_array_equal(x, y)
        for x in jax.tree.leaves(a.agent):
            assert np.all(np.isfinite(x))
    healthy = [jax.tree.map(lambda x: np.asarray(x[0]), s).env_steps for s in states]
    assert healthy[0] < healthy[1]  # the healthy runs went on


def test_a_frozen_buffer_holds_nothing_of_the_diverging_iteration(runs):
    """The checkpoint of a diverged run is its state before the diverging iteration: its
    ring buffer has exactly the rows of its env steps until then, and the rows that the
    diverging iteration would have written are still empty."""
    root, _, (mixed, _) = runs
    state = rundir.load_run(root / "mixed", 2)[-1]
    n_env = TINY["num_envs"]
    for r in (2, 3):
        buf = jax.tree.map(lambda x: np.asarray(x[r]), state.buffer)
        steps = mixed["runs"][r]["env_steps"]
        assert steps < TINY["buffer_size"]  # no wrap-around in this budget
        assert int(buf.insert_position) == int(buf.sample_position) == steps
        assert np.all(buf.data[steps:steps + n_env] == 0)
        assert np.any(buf.data[steps - n_env:steps] != 0)


def test_resume_keeps_the_diverged_run_frozen(runs, tmp_path):
    root, _, (mixed, _) = runs
    out = tmp_path / "resumed"
    _train(out, {"critic_lr": [HEALTHY, DIVERGING]}, max_chunks=1)
    assert json.loads(json.dumps(checkpoint.read_meta(out)["diverged"]))  # recorded
    resumed, err = _train(out, {"critic_lr": [HEALTHY, DIVERGING]}, resume=True)
    assert "warning" not in err  # said once, when it diverged
    for name in ("metrics.csv", "eval.csv"):
        assert (out / name).read_bytes() == (root / "mixed" / name).read_bytes(), name
    strip = lambda s: [{k: v for k, v in p.items() if k != "wall_s"} for p in s["runs"]]  # noqa: E731
    assert json.dumps(strip(resumed)) == json.dumps(strip(mixed))


def test_fail_on_diverge_stops(tmp_path):
    with pytest.raises(driver.NonFiniteLoss,
                       match=r"non-finite \w+ .*env step \d+ .*seed 0 \(run 2, .*training stopped"):
        _train(tmp_path / "stop", {"critic_lr": [HEALTHY, DIVERGING]}, fail_on_diverge=True)
    assert checkpoint.latest_step(tmp_path / "stop") is None  # nothing bad was saved


def test_sweep_records_and_report_censors(tmp_path, capsys):
    fixed = {k: v for k, v in TINY.items() if k not in ("seeds",)}
    lines = ['preset = "fast"', "seeds = 2", "[set]"]
    for k, v in fixed.items():
        val = ("[" + ", ".join(map(str, v)) + "]" if isinstance(v, tuple) else
               ("true" if v else "false") if isinstance(v, bool) else
               f'"{v}"' if isinstance(v, str) else repr(v))
        lines.append(f'"{k}" = {val}')
    lines += ["[grid]", f'"critic_lr" = [{HEALTHY!r}, {DIVERGING!r}]']
    spec = tmp_path / "diverge.toml"
    spec.write_text("\n".join(lines) + "\n")
    out = tmp_path / "sweep"
    assert main(["sweep", str(spec), "--out", str(out), "--no-progress"]) == 0
    with open(out / "results.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    for row in rows:
        if float(row["critic_lr"]) == DIVERGING:
            assert int(row["diverged_at"]) > 0 and row["diverged_loss"]
        else:
            assert row["diverged_at"] == "" and row["diverged_loss"] == ""
    capsys.readouterr()
    res = sweep_report.report(out, plot=False, n_resamples=99)
    bad = next(s for s in res["settings"] if s["setting"]["critic_lr"] == DIVERGING)
    assert [d["seed"] for d in bad["diverged"]] == [0, 1]
    assert bad["final_success"]["per_seed"] == [0.0, 0.0]
    assert bad["steps_to_target"]["reached"] == 0
    good = next(s for s in res["settings"] if s["setting"]["critic_lr"] == HEALTHY)
    assert good["diverged"] == []
    table = sweep_report.format_table(res)
    assert table.count("diverged: critic_lr=") == 2


def test_fail_on_diverge_names_the_new_divergence_not_a_known_one():
    """On a resume, a run that diverged in an earlier chunk stays frozen (its outputs say
    so all chunk long); when another run diverges, the error names that one."""
    from lapjax.train.program import ChunkOut

    iters, n_env = 10, 4
    frozen = np.zeros((3, iters), bool)
    frozen[0, :] = True  # run 0: frozen since an earlier chunk
    frozen[2, 6:] = True  # run 2: diverges at iteration 6 of this chunk
    loss = np.where(frozen, np.nan, 1.0).astype(np.float32)
    z = np.zeros((3, iters, n_env))
    out = ChunkOut(done=z.astype(bool), ep_return=z, ep_steps=z, success=z.astype(bool),
                   critic_loss=loss, actor_loss=loss, q=loss, epsilon=loss, frozen=frozen)
    runs = [{"run": r, "grid": 0, "seed": 100 + r} for r in range(3)]
    known = {0: {"env_step": 40, "iteration": 9, "loss": "critic"}}
    with pytest.raises(driver.NonFiniteLoss, match=r"env step 108 \(iteration 26\) of seed 102 \(run 2"):
        driver.check_finite(out, runs, 20, n_env, known)
    calm = out._replace(frozen=frozen & (np.arange(3) == 0)[:, None])
    driver.check_finite(calm, runs, 20, n_env, known)  # nothing new: no error
