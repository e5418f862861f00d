"""``stop_at_success``: the runs end at the first evaluation where every run reaches the
target (with ``stop_at_ratio``, the path bar as well); until then they are the runs
without it, row for row; a resume of a stopped run adds nothing."""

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


def _first_reached(rows: list[dict], target: float, ratio: float = 0.0) -> int:
    """The env steps of the first evaluation at which every run's success >= target (and,
    with ``ratio`` > 0, its median ratio to the IK minimum <= ratio), computed from the
    rows of the run that trained its whole budget; 0 if there is none."""
    by: dict[int, list[bool]] = {}
    for r in rows:
        ok = float(r["success_rate"]) >= target and (
            ratio == 0 or float(r["median_ratio_to_min"]) <= ratio)  # "nan" compares False
        by.setdefault(int(r["env_steps"]), []).append(ok)
    return next((s for s in sorted(by) if all(by[s])), 0)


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


def test_the_path_bar_holds_the_stop_back(full, tmp_path):
    """stop_at_ratio: with a success target every run meets at the first evaluation, a
    path bar every run also meets there keeps the stop there; a bar just below the worst
    run's ratio there moves the stop to the first evaluation where both hold (from the
    full run's rows), or, if that is none before the last, lets the run train its budget."""
    rows = _eval(full)
    steps = sorted({int(r["env_steps"]) for r in rows})
    first = [r for r in rows if int(r["env_steps"]) == steps[0]]
    assert all(float(r["median_ratio_to_min"]) == float(r["median_ratio_to_min"])
               for r in rows), "every evaluation should have a success (loose task)"
    target = min(float(r["success_rate"]) for r in first)
    assert target > 0 and _first_reached(rows, target) == steps[0]
    worst_first = max(float(r["median_ratio_to_min"]) for r in first)
    below = worst_first * 0.999
    assert _first_reached(rows, target, below) != steps[0]
    for bar in (worst_first, below):
        want_at = _first_reached(rows, target, bar)
        out = tmp_path / f"bar{bar}"
        summary = driver.run_training(
            tiny_settings(**EASY, stop_at_success=target, stop_at_ratio=bar), {}, out,
            progress=False, plot=False)
        got = _eval(out)
        if want_at and want_at < steps[-1]:
            assert summary["stopped_at_ratio"] == bar
            assert [r["env_steps"] for r in summary["runs"]] == [want_at, want_at]
            assert max(int(r["env_steps"]) for r in got) == want_at
            assert [{k: v for k, v in r.items() if k != "final"} for r in got] == \
                [{k: v for k, v in r.items() if k != "final"} for r in rows
                 if int(r["env_steps"]) <= want_at]
        else:  # met at the last evaluation or never: the whole budget, as without the stop
            assert "stopped_at_success" not in summary
            assert (out / "eval.csv").read_bytes() == (full / "eval.csv").read_bytes()


def test_reached_target_leaves_diverged_runs_out():
    stats = [{"success_rate": 0.96}, {"success_rate": 0.1}, {"success_rate": 0.95}]
    assert not driver.reached_target(stats, {}, 0.95)
    assert driver.reached_target(stats, {1: {"env_step": 8, "loss": "nan"}}, 0.95)
    assert not driver.reached_target(stats, {1: {}}, 0.955)
    assert driver.reached_target(stats[1:2], {0: {}}, 0.99)  # every run diverged


def test_reached_target_with_a_path_bar():
    nan = float("nan")
    stats = [{"success_rate": 0.96, "median_ratio_to_min": 1.01},
             {"success_rate": 0.97, "median_ratio_to_min": 1.05}]
    assert driver.reached_target(stats, {}, 0.95, 0.0)  # no bar: success alone
    assert driver.reached_target(stats, {}, 0.95, 1.05)
    assert not driver.reached_target(stats, {}, 0.95, 1.02)
    assert driver.reached_target(stats, {1: {}}, 0.95, 1.02)  # the slow run diverged
    assert not driver.reached_target([{"success_rate": 1.0, "median_ratio_to_min": nan}],
                                     {}, 0.95, 1.5)  # no path measured: not reached


@pytest.mark.parametrize("bad", [-0.1, 1.5])
def test_a_target_outside_0_1_is_one_line(bad):
    with pytest.raises(InputError, match="stop_at_success: got"):
        table.validate(tiny_settings(stop_at_success=bad))


@pytest.mark.parametrize("bad", [-1.0, -1e-3])
def test_a_negative_path_bar_is_one_line(bad):
    with pytest.raises(InputError, match=r"stop_at_ratio: got .*allowed >= 0"):
        table.validate(tiny_settings(stop_at_success=0.9, stop_at_ratio=bad))


def test_a_path_bar_needs_a_success_target():
    with pytest.raises(InputError, match="stop_at_ratio: got 1.02 with stop_at_success 0"):
        table.validate(tiny_settings(stop_at_ratio=1.02))
