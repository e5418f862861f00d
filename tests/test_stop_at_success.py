"""``stop_at_success``: the runs end at the first evaluation where every run reaches the
target; until then they are the runs without it, row for row; a resume of a stopped
run adds nothing."""

import csv
import json

import pytest

from lapjax.errors import InputError
from lapjax.runs import checkpoint, driver
from lapjax.train import settings as table
from tiny_run import tiny_settings

# a loose task (20 cm tolerances) so that the tiny runs succeed on some lesions early;
# evaluations after every 160-env-step chunk
EASY = {"eval_every": 160, "env.tol_fixed_point": 0.2, "env.tol_tip": 0.2}


def _eval(out) -> list[dict]:
    with open(out / "eval.csv", newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    out = tmp_path_factory.mktemp("full")
    driver.run_training(tiny_settings(**EASY), {}, out, progress=False, plot=False)
    return out


def _first_reached(rows: list[dict], target: float) -> int:
    """The env steps of the first evaluation at which every run's success >= target,
    computed from the rows of the run that trained its whole budget."""
    by: dict[int, list[float]] = {}
    for r in rows:
        by.setdefault(int(r["env_steps"]), []).append(float(r["success_rate"]))
    return next(s for s in sorted(by) if min(by[s]) >= target)


def test_the_runs_end_at_the_first_evaluation_every_run_reaches(full, tmp_path):
    rows = _eval(full)
    steps = sorted({int(r["env_steps"]) for r in rows})
    assert steps == [160, 320, 480]
    # the target: the lowest run's success at the second evaluation (so the stop comes at
    # the first or second evaluation, never the last); the test needs it above 0
    target = min(float(r["success_rate"]) for r in rows if int(r["env_steps"]) == 320)
    assert target > 0, "the loose task should give the tiny runs some success by 320 steps"
    at = _first_reached(rows, target)
    assert at < 480
    out = tmp_path / "stopped"
    summary = driver.run_training(tiny_settings(**EASY, stop_at_success=target), {}, out,
                                  progress=False, plot=False)
    got = _eval(out)
    want = [r for r in rows if int(r["env_steps"]) <= at]
    # the same evaluations as the full run's up to the stop; the last is the final one
    assert [{k: v for k, v in r.items() if k != "final"} for r in got] == \
        [{k: v for k, v in r.items() if k != "final"} for r in want]
    assert [r["final"] for r in got] == ["0"] * (len(got) - 2) + ["1", "1"]
    assert summary["stopped_at_success"] == target
    assert [r["env_steps"] for r in summary["runs"]] == [at, at]
    assert [r["success_rate"] for r in summary["runs"]] == \
        [float(r["success_rate"]) for r in got[-2:]]
    # the per-episode rows are the full run's up to the stop
    with open(full / "metrics.csv", newline="") as fh:
        full_metrics = [r for r in csv.DictReader(fh) if int(r["env_steps"]) <= at]
    with open(out / "metrics.csv", newline="") as fh:
        assert list(csv.DictReader(fh)) == full_metrics
    assert checkpoint.latest_step(out) == at // 160 - 1
    # a resume finds nothing left to do: the same summary, no row added
    before = (out / "eval.csv").read_bytes(), (out / "metrics.csv").read_bytes()
    again = driver.run_training(tiny_settings(**EASY, stop_at_success=target), {}, out,
                                resume=True, progress=False, plot=False)
    assert ((out / "eval.csv").read_bytes(), (out / "metrics.csv").read_bytes()) == before
    assert checkpoint.latest_step(out) == at // 160 - 1
    assert [r["env_steps"] for r in again["runs"]] == [at, at]
    assert json.loads((out / "summary.json").read_text())["stopped_at_success"] == target


def test_a_target_never_reached_trains_the_whole_budget(full, tmp_path):
    best = max(float(r["success_rate"]) for r in _eval(full))
    assert best < 1.0
    out = tmp_path / "never"
    summary = driver.run_training(tiny_settings(**EASY, stop_at_success=1.0), {}, out,
                                  progress=False, plot=False)
    assert "stopped_at_success" not in summary
    for name in ("eval.csv", "metrics.csv"):
        assert (out / name).read_bytes() == (full / name).read_bytes()


def test_reached_target_leaves_diverged_runs_out():
    stats = [{"success_rate": 0.96}, {"success_rate": 0.1}, {"success_rate": 0.95}]
    assert not driver.reached_target(stats, {}, 0.95)
    assert driver.reached_target(stats, {1: {"env_step": 8, "loss": "nan"}}, 0.95)
    assert not driver.reached_target(stats, {1: {}}, 0.955)
    assert driver.reached_target(stats[1:2], {0: {}}, 0.99)  # every run diverged


@pytest.mark.parametrize("bad", [-0.1, 1.5])
def test_a_target_outside_0_1_is_one_line(bad):
    with pytest.raises(InputError, match="stop_at_success: got"):
        table.validate(tiny_settings(stop_at_success=bad))
