"""A sweep over the success tolerance changes the test each run is evaluated on: the
report names each setting's criterion and warns, and ``--criterion default``
re-evaluates every final checkpoint on the default task (5 mm)."""

import json

import pytest

from lapjax.cli import main
from lapjax.report import sweep_report
from lapjax.runs import sweep
from tiny_run import TINY

TOLS = [0.005, 0.3]  # 5 mm (the default) and 30 cm (a test random motion passes)


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    fixed = {k: v for k, v in TINY.items() if k not in ("seeds", "episode_length")}
    # evaluation on the default 600-step horizon; training episodes truncated at 60
    fixed.update(episode_length=600, train_episode_length=60, eval_every=480)
    spec = sweep.spec_from_dict({"preset": "fast", "seeds": 2, "set": fixed,
                                 "grid": {"env.tol_tip": TOLS, "env.tol_fixed_point": TOLS}})
    out = tmp_path_factory.mktemp("criterion") / "s"
    sweep.run_sweep(spec, out, progress=False)
    return out


def _by_tol(res):
    """{tip tolerance: setting} of the settings with equal tolerances (5/5 mm, 300/300 mm)."""
    return {s["criterion"]["tol_tip"]: s for s in res["settings"]
            if s["criterion"]["tol_tip"] == s["criterion"]["tol_fixed_point"]}


def test_each_setting_names_its_criterion_and_the_table_warns(swept, capsys):
    res = sweep_report.report(swept, plot=False, n_resamples=200)
    assert res["criterion"] == "own" and res["criteria_differ"]
    crit = _by_tol(res)
    assert set(crit) == set(TOLS) and len(res["settings"]) == 4
    assert crit[0.005]["criterion"]["default"] and not crit[0.3]["criterion"]["default"]
    assert crit[0.3]["criterion"]["label"].startswith("300/300 mm")
    text = sweep_report.format_table(res)
    assert "different success criteria" in text and "300/300 mm" in text


def test_criterion_default_reevaluates_on_the_default_task(swept, capsys):
    own = _by_tol(sweep_report.report(swept, plot=False, n_resamples=200))
    new = sweep.evaluate_on_default(swept)
    assert len(new) == 2 * len(TOLS) ** 2
    res = _by_tol(sweep_report.report(swept, plot=False, n_resamples=200, final_success=new))
    # the 5 mm setting already trained on the default task: the same policy on the same
    # lesions gives its own final evaluation exactly
    assert res[0.005]["final_success"]["per_seed"] == own[0.005]["final_success"]["per_seed"]
    # a 5 mm success passes through the 30 cm region first (deterministic policy, same
    # start): the tighter test never passes more lesions, and here passes fewer
    tight, loose = res[0.3]["final_success"]["per_seed"], own[0.3]["final_success"]["per_seed"]
    assert all(t <= lo for t, lo in zip(tight, loose))
    assert sum(loose) > sum(tight)
    # report/default_criterion.csv: every run, its own final evaluation and the default one
    import csv

    with open(swept / "report" / "default_criterion.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(new)
    for r in rows:
        assert float(r["default_success_rate"]) == new[(r["group"], r["run"])]
    last = {(x["group"], x["run"]): x["success_rate"] for x in csv.DictReader(
        open(swept / "results.csv", newline="")) if x["final"] == "1"}
    assert all(float(r["own_success_rate"]) == float(last[(r["group"], r["run"])]) for r in rows)
    # through the CLI: --criterion default, strict JSON
    assert main(["sweep", "report", str(swept), "--json", "--no-plot", "--criterion",
                 "default"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["criterion"] == "default"
    got = {s["criterion"]["tol_tip"]: s["final_success"]["per_seed"] for s in out["settings"]
           if s["criterion"]["tol_tip"] == s["criterion"]["tol_fixed_point"]}
    assert got == {t: res[t]["final_success"]["per_seed"] for t in TOLS}


def test_zip_sweeps_the_diagonal_and_its_runs_equal_the_products(swept, tmp_path, capsys):
    """[zip] keys vary together: the 2 points (5/5 mm, 300/300 mm), not the 4 of the
    product; each zipped run is the product's run of the same tolerances and seed, bit for
    bit (a run's numbers depend only on its seed and settings, docs/results/batch_invariance.md)."""
    import csv

    fixed = {k: v for k, v in TINY.items() if k not in ("seeds", "episode_length")}
    fixed.update(episode_length=600, train_episode_length=60, eval_every=480)
    spec = sweep.spec_from_dict({"preset": "fast", "seeds": 2, "set": fixed,
                                 "zip": {"env.tol_tip": TOLS, "env.tol_fixed_point": TOLS}})
    assert sweep.n_runs(spec) == 2 * len(TOLS)
    out = tmp_path / "z"
    sweep.run_sweep(spec, out, progress=False)
    rec = json.loads((out / "groups" / "g000" / "run.json").read_text())
    assert rec["zip"] == ["env.tol_tip", "env.tol_fixed_point"]
    assert [(r["env.tol_tip"], r["env.tol_fixed_point"], r["seed"]) for r in rec["runs"]] == [
        (t, t, s) for t in TOLS for s in (0, 1)]

    def rows(d):
        with open(d / "results.csv", newline="") as fh:
            return {(r["env.tol_tip"], r["env.tol_fixed_point"], r["seed"], r["env_steps"]):
                    {k: r[k] for k in ("success_rate", "median_steps_to_target", "total_reward")}
                    for r in csv.DictReader(fh)}

    # run.json sorts its keys; the trained product order is kept, so lapjax train --resume
    # rebuilds the same runs (a finished run: nothing left to train) ...
    from lapjax.cli import main as cli

    gdir = out / "groups" / "g000"
    assert rec["grid_order"] == ["env.tol_tip", "env.tol_fixed_point"]
    assert cli(["train", "--resume", "--out", str(gdir), "--no-progress"]) == 0
    # ... and a record without it (the runs rebuilt in sorted key order) is refused, naming
    # what differs, instead of restoring runs under the wrong settings
    import shutil

    other = tmp_path / "other"
    shutil.copytree(gdir, other)
    bad = json.loads((other / "run.json").read_text())
    del bad["grid_order"]
    (other / "run.json").write_text(json.dumps(bad))
    capsys.readouterr()
    assert cli(["train", "--resume", "--out", str(other), "--no-progress"]) == 2
    assert "(differs in: zip)" in capsys.readouterr().err
    mine, product = rows(out), rows(swept)
    assert len(mine) >= 2 * len(TOLS) and len(mine) % (2 * len(TOLS)) == 0  # runs x evaluations
    assert len(product) == 2 * len(mine)
    assert all(product[k] == v for k, v in mine.items())


def test_zip_refuses_unequal_lists_and_a_key_in_two_tables():
    from lapjax.errors import InputError

    with pytest.raises(InputError, match=r"\[zip\] env.tol_tip: got 3 values, allowed as many"):
        sweep.spec_from_dict({"preset": "fast", "zip": {"env.tol_fixed_point": [0.005, 0.002],
                                                         "env.tol_tip": [0.005, 0.002, 0.001]}})
    with pytest.raises(InputError, match=r"got it in both \[grid\] and \[zip\]"):
        sweep.spec_from_dict({"preset": "fast", "grid": {"gamma": [0.9]},
                              "zip": {"gamma": [0.9]}})
    with pytest.raises(InputError, match=r"\[zip\] reward: got a static key"):
        sweep.spec_from_dict({"preset": "fast", "zip": {"reward": ["paper"]}})
    # the zipped axis takes the place of its first key in the product order
    from lapjax.train.presets import grid_points

    assert grid_points({"a": [1, 2], "b": [3, 4], "c": [5, 6]}, ["a", "c"]) == [
        {"a": 1, "b": 3, "c": 5}, {"a": 1, "b": 4, "c": 5},
        {"a": 2, "b": 3, "c": 6}, {"a": 2, "b": 4, "c": 6}]
