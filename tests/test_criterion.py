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
    # through the CLI: --criterion default, strict JSON
    assert main(["sweep", "report", str(swept), "--json", "--no-plot", "--criterion",
                 "default"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["criterion"] == "default"
    got = {s["criterion"]["tol_tip"]: s["final_success"]["per_seed"] for s in out["settings"]
           if s["criterion"]["tol_tip"] == s["criterion"]["tol_fixed_point"]}
    assert got == {t: res[t]["final_success"]["per_seed"] for t in TOLS}
