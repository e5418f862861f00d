"""lapjax sweep report on synthetic results.csv files with known answers.

References are independent of the report's code: IQMs worked by hand, intervals from a
direct ``scipy.stats.bootstrap`` call with ``scipy.stats.trim_mean`` as the statistic
(same data, seed, method and resample count), censored interval ends from that
bootstrap distribution with ``inf`` replaced by a huge finite number.
"""

import argparse
import csv
import json
import math
import warnings

import numpy as np
import pytest
from scipy import stats as sps

from lapjax.report import sweep_report
from lapjax.errors import InputError

STEPS = [10_000 * (i + 1) for i in range(8)]
INF = math.inf
# setting name -> (static/numeric columns, group, finals, first-reach env steps, final ratios)
SETTINGS = {
    "A": ({"reward": "paper", "env.success_bonus": "10.0"}, 0,
          [0.5, 0.9, 0.96, 0.97, 0.99], [INF, INF, 80_000, 30_000, 20_000],
          [1.3, 1.2, 1.1, 1.05, 1.0]),
    "B": ({"reward": "sparse", "env.success_bonus": "10.0"}, 1,
          [0.96, 0.97, 0.98, 0.99, 1.0, 0.96, 0.95, 0.6],
          [10_000, 10_000, 20_000, 20_000, 20_000, 30_000, 40_000, INF],
          [1.1, 1.1, 1.0, 1.0, 1.2, 1.3, 1.1, 2.0]),
    # the same finals as B (a tie on success), all seeds reached, later than B
    "D": ({"reward": "sparse", "env.success_bonus": "100.0"}, 1,
          [0.96, 0.97, 0.98, 0.99, 1.0, 0.96, 0.95, 0.6],
          [20_000, 20_000, 40_000, 40_000, 40_000, 60_000, 80_000, 30_000],
          [1.0] * 8),
    "C": ({"reward": "potential", "env.success_bonus": "10.0"}, 2,
          [0.2, 0.3, 0.1, 0.4], [INF] * 4, [1.5, math.nan, 1.7, 1.9]),
}
FIXED = {"actor_lr": "0.001", "descriptor": "fine", "hidden": "128x128", "seeds": "8"}
METRICS = ["env_steps", "updates", "success_rate", "median_steps_to_target",
           "median_ratio_to_min", "total_reward", "final"]
N_BOOT = 2000
SEED = 3


def _curve(reach: float, final: float) -> list[float]:
    """Success at STEPS: below 0.95 before ``reach``, 0.97 from it, ``final`` at the end."""
    ys = [0.1 * (i + 1) if x < reach else 0.97 for i, x in enumerate(STEPS)]
    ys[-1] = final
    assert (final >= 0.95) <= (reach <= STEPS[-1])  # a final >= target has reached it
    return ys


def write_results(d, settings=SETTINGS, fixed=FIXED, seed_offset=0):
    d.mkdir(parents=True, exist_ok=True)
    keys = sorted({*fixed, "seed_offset", *next(iter(settings.values()))[0]})
    header = ["group", "run", "seed", *keys, *METRICS]
    rows, run = [], 0
    for cols, group, finals, reach, ratios in settings.values():
        for s, (f, r, q) in enumerate(zip(finals, reach, ratios)):
            for i, (x, y) in enumerate(zip(STEPS, _curve(r, f))):
                row = {"group": group, "run": run, "seed": seed_offset + s, **fixed, **cols,
                       "seed_offset": seed_offset, "env_steps": x, "updates": x // 2,
                       "success_rate": y, "median_steps_to_target": 45.0,
                       "median_ratio_to_min": q if i == len(STEPS) - 1 else 1.5,
                       "total_reward": -3.0 + y, "final": int(i == len(STEPS) - 1)}
                rows.append([row[k] for k in header])
            run += 1
    with open(d / "results.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)
    return d


def _scipy(x):
    with warnings.catch_warnings():  # inf resamples: scipy's standard error warns
        warnings.simplefilter("ignore", RuntimeWarning)
        warnings.simplefilter("ignore", sps.DegenerateDataWarning)
        return _bootstrap(x)


def _bootstrap(x):
    return sps.bootstrap((np.asarray(x, float),), lambda v, axis: sps.trim_mean(v, 0.25, axis=axis),
                         n_resamples=N_BOOT, method="percentile", rng=np.random.default_rng(SEED))


def _censored_ref(dist, q):
    big = 1e300
    v = np.quantile(np.where(np.isinf(dist), big, dist), q)
    return INF if v > 1e200 else float(v)


@pytest.fixture(scope="module")
def res(tmp_path_factory):
    d = write_results(tmp_path_factory.mktemp("sweep") / "s")
    return sweep_report.report(d, plot=False, n_resamples=N_BOOT, seed=SEED)


def _by_reward(res):
    return {(s["setting"]["reward"], s["setting"]["env.success_bonus"]): s for s in res["settings"]}


def _named(res, name):
    cols = SETTINGS[name][0]
    return _by_reward(res)[(cols["reward"], float(cols["env.success_bonus"]))]


def test_iqm_by_hand_and_cis_equal_a_direct_scipy_bootstrap(res):
    b = _named(res, "B")
    # 8 seeds: drop 2 at each end of [0.6, .95, .96, .96, .97, .98, .99, 1.0]
    assert b["final_success"]["iqm"] == pytest.approx((0.96 + 0.96 + 0.97 + 0.98) / 4, abs=1e-12)
    a = _named(res, "A")  # 5 seeds: drop 1 at each end of [.5, .9, .96, .97, .99]
    assert a["final_success"]["iqm"] == pytest.approx((0.9 + 0.96 + 0.97) / 3, abs=1e-12)
    c = _named(res, "C")
    assert c["final_success"]["iqm"] == pytest.approx(0.25, abs=1e-12)
    for name in SETTINGS:
        s = _named(res, name)
        ci = _scipy(SETTINGS[name][2]).confidence_interval
        assert s["final_success"]["ci"] == pytest.approx([ci.low, ci.high], rel=1e-12, abs=1e-12)
        assert s["final_success"]["ci"][0] <= s["final_success"]["iqm"] <= s["final_success"]["ci"][1]
    # steps to target with no censored seed: scipy's own interval
    d = _named(res, "D")
    assert d["steps_to_target"]["iqm"] == pytest.approx((30e3 + 40e3 + 40e3 + 40e3) / 4)
    ci = _scipy(SETTINGS["D"][3]).confidence_interval
    assert d["steps_to_target"]["ci"] == pytest.approx([ci.low, ci.high], rel=1e-12)
    assert res["n_resamples"] == N_BOOT and res["bootstrap_seed"] == SEED


def test_probability_of_improvement_of_every_pair(res):
    """Every pair (a ranked above b) once; P(a better) from the seeds by a direct double
    loop -- final success higher is better, env steps fewer (censored = worst, ties 1/2)."""
    import math

    def direct(x, y, better):
        t = sum(1.0 if better(a, b) else 0.5 if a == b else 0.0 for a in x for b in y)
        return t / (len(x) * len(y))

    settings = res["settings"]
    pairs = res["probability_of_improvement"]
    assert len(pairs) == len(settings) * (len(settings) - 1) // 2
    by_label = {s["label"]: s for s in settings}
    rank = {s["label"]: s["rank"] for s in settings}
    for p in pairs:
        a, b = by_label[p["a"]], by_label[p["b"]]
        assert rank[p["a"]] < rank[p["b"]]
        fs = direct(a["final_success"]["per_seed"], b["final_success"]["per_seed"],
                    lambda u, v: u > v)
        st = direct(a["steps_to_target"]["per_seed"], b["steps_to_target"]["per_seed"],
                    lambda u, v: u < v)
        assert p["final_success"]["p"] == pytest.approx(fs, abs=1e-12)
        assert p["steps_to_target"]["p"] == pytest.approx(st, abs=1e-12)
        for key in ("final_success", "steps_to_target"):
            lo, hi = p[key]["ci"]
            assert math.isnan(lo) or lo <= p[key]["p"] <= hi
    assert any(math.isinf(x) for s in settings for x in s["steps_to_target"]["per_seed"])
    text = sweep_report.format_table(res)
    assert "probability of improvement" in text and f"{pairs[0]['a']}  vs  {pairs[0]['b']}" in text


def test_censored_seeds_count_as_inf_not_dropped(res):
    b = _named(res, "B")
    st = b["steps_to_target"]
    assert st["reached"] == 7 and b["seeds"] == 8
    assert sorted(st["per_seed"])[-1] == INF
    # kept as inf: middle half of [10, 10, 20, 20, 20, 30, 40, inf]k; dropping it says 20k
    assert st["iqm"] == pytest.approx(22_500.0)
    assert sps.trim_mean([10e3, 10e3, 20e3, 20e3, 20e3, 30e3, 40e3], 0.25) == pytest.approx(20e3)
    dist = _scipy(SETTINGS["B"][3]).bootstrap_distribution
    assert np.isinf(dist).mean() > 0.025  # enough censored resamples to open the upper end
    assert st["ci"] == pytest.approx([_censored_ref(dist, 0.025), _censored_ref(dist, 0.975)])
    assert math.isfinite(st["ci"][0]) and st["ci"][1] == INF
    a = _named(res, "A")["steps_to_target"]  # 2 of 5 censored: one is in the middle half
    assert a["reached"] == 3 and a["iqm"] == INF and a["ci"][1] == INF
    dist = _scipy(SETTINGS["A"][3]).bootstrap_distribution
    assert a["ci"][0] == pytest.approx(_censored_ref(dist, 0.025))
    c = _named(res, "C")["steps_to_target"]  # no seed reached
    assert c["reached"] == 0 and c["iqm"] == INF and c["ci"] == [INF, INF]
    # the ratio to the IK minimum: median over the seeds that define it
    assert _named(res, "C")["ratio_to_min"] == {"median": 1.7, "seeds": 3}
    assert _named(res, "B")["ratio_to_min"]["median"] == pytest.approx(1.1)


def test_ranking_by_success_then_steps(res):
    order = [(s["setting"]["reward"], s["setting"]["env.success_bonus"]) for s in res["settings"]]
    # B and D tie on final success; B reaches 95 % sooner
    assert order == [("sparse", 10.0), ("sparse", 100.0), ("paper", 10.0), ("potential", 10.0)]
    assert [s["rank"] for s in res["settings"]] == [1, 2, 3, 4]
    assert res["varying"] == ["env.success_bonus", "reward"]
    assert res["fixed"]["hidden"] == "128x128" and res["fixed"]["actor_lr"] == 0.001
    assert "seed_offset" not in res["fixed"]
    assert res["settings"][0]["seed_values"] == list(range(8))
    assert res["runs"] == 25


def _args(d, *extra):
    p = argparse.ArgumentParser()
    sweep_report.add_arguments(p)
    return p.parse_args([str(d), *extra])


def test_json_summary_csv_and_figures(tmp_path, capsys):
    d = write_results(tmp_path / "s")
    assert sweep_report.run(_args(d, "--json")) == 0
    out = json.loads(capsys.readouterr().out)
    assert [s["rank"] for s in out["settings"]] == [1, 2, 3, 4]
    assert out["settings"][3]["steps_to_target"]["ci"] == [None, None]  # inf -> null
    assert out["settings"][0]["steps_to_target"]["ci"][1] is None
    for name in sweep_report.FIGURES:
        data = (d / "report" / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    with open(d / "report" / "summary.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["reward"] for r in rows] == ["sparse", "sparse", "paper", "potential"]
    for r, s in zip(rows, out["settings"]):
        assert float(r["final_success_iqm"]) == pytest.approx(s["final_success"]["iqm"])
        assert int(r["reached"]) == s["steps_to_target"]["reached"]
    assert rows[3]["steps_to_target_iqm"] == "inf"
    # the table: one line per setting after the header lines, ranked
    assert sweep_report.run(_args(d, "--no-plot", "--target", "0.9")) == 0
    table = capsys.readouterr().out.splitlines()
    assert "reward=sparse" in table[3] and "env.success_bonus=10.0" in table[3]
    end = next(i for i, line in enumerate(table) if line.startswith("probability of improvement"))
    assert "not reached" in table[end - 1] and "0/4" in table[end - 1]
    assert len(table) - end - 1 == 4 * 3 // 2  # one line per pair of settings


def test_one_setting_and_one_seed(tmp_path):
    one = {"A": SETTINGS["A"]}
    res = sweep_report.report(write_results(tmp_path / "one", one), plot=False, n_resamples=200)
    assert len(res["settings"]) == 1 and res["settings"][0]["label"] == "(one setting)"
    single = {"A": (SETTINGS["A"][0], 0, [0.97], [30_000], [1.1])}
    s = sweep_report.report(write_results(tmp_path / "single", single), plot=True)["settings"][0]
    assert s["final_success"]["iqm"] == 0.97 and all(math.isnan(x) for x in s["final_success"]["ci"])


def _bad(tmp_path, text: str):
    d = tmp_path / "bad"
    d.mkdir(exist_ok=True)
    (d / "results.csv").write_text(text)
    return d


@pytest.mark.parametrize("case,needle", [
    ("missing_dir", "DIR"), ("a_file", "DIR"), ("no_results", "results.csv"),
    ("empty", "empty"), ("header_only", "no evaluation yet (the sweep is running"), ("no_column", "success_rate"),
    ("ragged", "fields"), ("not_a_number", "success_rate"), ("rate_above_one", "success_rate"),
    ("binary", "results.csv"), ("target", "--target"), ("duplicate_seed", "seed"),
    ("negative_steps", "env_steps"), ("final_not_01", "final"), ("final_early", "final = 1"),
    ("same_steps", "same env_steps"), ("two_seeds_one_run", "one seed per run"),
    ("report_is_a_file", "DIR/report"),
])
def test_bad_inputs_raise_one_line_input_errors(tmp_path, case, needle):
    good = write_results(tmp_path / "good")
    text = (good / "results.csv").read_text()
    header, first = text.splitlines()[:2]
    d, extra = tmp_path / "bad", []
    if case == "missing_dir":
        d = tmp_path / "nowhere"
    elif case == "a_file":
        d = good / "results.csv"
    elif case == "no_results":
        d.mkdir()
    elif case == "empty":
        _bad(tmp_path, "")
    elif case == "header_only":
        _bad(tmp_path, header + "\n")
    elif case == "no_column":
        _bad(tmp_path, text.replace("success_rate", "success"))
    elif case == "ragged":
        _bad(tmp_path, text + "1,2,3\n")
    elif case == "not_a_number":
        cols = header.split(",")
        row = first.split(",")
        row[cols.index("success_rate")] = "abc"
        _bad(tmp_path, header + "\n" + ",".join(row) + "\n")
    elif case == "rate_above_one":
        cols = header.split(",")
        row = first.split(",")
        row[cols.index("success_rate")] = "1.5"
        _bad(tmp_path, header + "\n" + ",".join(row) + "\n")
    elif case == "binary":
        d.mkdir()
        (d / "results.csv").write_bytes(b"\xff\xfe\x00\x81" * 50)
    elif case == "target":
        d, extra = good, ["--target", "1.5"]
    elif case == "duplicate_seed":
        cols = header.split(",")
        lines = text.splitlines()
        second = [ln.split(",") for ln in lines[9:17]]  # run 1 (setting A, seed 1) -> seed 0
        for r in second:
            r[cols.index("seed")] = "0"
        _bad(tmp_path, "\n".join(lines[:9] + [",".join(r) for r in second]) + "\n")
        needle = "seed 0 twice"
    elif case in ("negative_steps", "final_not_01", "final_early", "same_steps", "two_seeds_one_run"):
        cols = header.split(",")
        lines = [ln.split(",") for ln in text.splitlines()]
        col, row, value = {"negative_steps": ("env_steps", 1, "-5"), "final_not_01": ("final", 1, "2"),
                           "final_early": ("final", 1, "1"), "same_steps": ("env_steps", 2, "10000"),
                           "two_seeds_one_run": ("seed", 2, "7")}[case]
        lines[row][cols.index(col)] = value
        _bad(tmp_path, "\n".join(",".join(r) for r in lines) + "\n")
    elif case == "report_is_a_file":
        d = good
        (good / "report").write_text("x")
    with pytest.raises(InputError) as e:
        sweep_report.run(_args(d, "--no-plot", *extra))
    msg = str(e.value)
    assert needle in msg and "\n" not in msg and "allowed" in msg


def test_seed_offsets_merge_into_one_setting_and_per_eval_columns_are_not_settings(tmp_path):
    cols, group, finals, reach, ratios = SETTINGS["A"]
    first = write_results(tmp_path / "a", {"A": (cols, group, finals[:3], reach[:3], ratios[:3])})
    second = write_results(tmp_path / "b", {"A": (cols, group, finals[3:], reach[3:], ratios[3:])},
                           seed_offset=3)
    with open(first / "results.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    header = rows[0] + ["p90_steps_to_target"]
    with open(second / "results.csv", newline="") as fh:
        more = list(csv.reader(fh))[1:]
    for r in more:
        r[1] = str(int(r[1]) + 3)  # run ids continue
    body = [r + [str(40 + i)] for i, r in enumerate(rows[1:] + more)]  # changes every row
    with open(first / "results.csv", "w", newline="") as fh:
        csv.writer(fh).writerows([header, *body])
    res = sweep_report.report(first, plot=False, n_resamples=300)
    assert len(res["settings"]) == 1 and res["settings"][0]["seed_values"] == [0, 1, 2, 3, 4]
    assert "p90_steps_to_target" not in res["fixed"] and "seed_offset" not in res["fixed"]
    assert res["settings"][0]["final_success"]["iqm"] == pytest.approx((0.9 + 0.96 + 0.97) / 3)


@pytest.mark.parametrize("name", ["lr_grid", "reward_shaping", "paper_descriptors", "reward_her",
                                  "task_precision", "paper_descriptors_fast",
                                  "reward_action_cost", "reward_action_cost_her", "reward_95",
                                  "reward_95_her", "reward_95_sparse", "reward_95_cost"])
def test_shipped_sweep_files_load_and_their_headers_say_the_run_count(name):
    import re
    from pathlib import Path

    from lapjax.env import rewards
    from lapjax.runs import sweep

    path = Path(__file__).resolve().parents[1] / "sweeps" / f"{name}.toml"
    spec = sweep.load(path)
    text = path.read_text()
    total = sweep.n_runs(spec) * len(sweep.groups(spec))
    assert re.search(rf"= {total} runs", text), f"{name}: the header should say {total} runs"
    assert f"lapjax sweep sweeps/{name}.toml --out runs/{name}" in text
    assert f"lapjax sweep report runs/{name}" in text
    if name == "reward_shaping":  # every reward of lapjax.env.rewards
        assert sorted(spec.static["reward"]) == rewards.names()
    if name == "paper_descriptors":
        assert spec.preset == "paper" and spec.seeds == 10
        assert spec.static["descriptor"] == ["joints", "paper20"]
        assert "2000 episodes x 600 steps = 1,200,000 env steps" in text
    if name == "paper_descriptors_fast":  # the study notebooks/paper_figures.ipynb reads
        assert spec.preset == "fast" and spec.seeds == 10
        assert spec.static["descriptor"] == ["joints", "paper20", "fine"]
    if name == "reward_her":  # every reward, with and without relabelling
        from lapjax.train import presets

        assert sorted(spec.static["reward"]) == rewards.names() and spec.seeds >= 10
        assert spec.fixed["replay"] == "her" and spec.grid["her_ratio"] == [0.0, 0.8]
        gamma = spec.fixed.get("gamma", presets.preset(spec.preset)["gamma"])
        assert spec.fixed["env.shaping_gamma"] == gamma  # keeps the optimal policy
        assert (spec.fixed["seed_offset"], spec.fixed["lesion_seed"]) == (100, 1)  # held out
    if name == "reward_action_cost":  # reward_her's no-relabelling cells, cost off and on
        her = sweep.load(path.with_name("reward_her.toml"))
        assert spec.grid == {"env.action_cost": [0.0, 0.05]} and spec.fixed["her_ratio"] == 0.0
        assert set(spec.static["reward"]) <= set(her.static["reward"])
        assert (spec.preset, spec.seeds) == (her.preset, her.seeds)
        assert {k: v for k, v in spec.fixed.items() if k != "her_ratio"} == her.fixed
    if name == "reward_action_cost_her":  # reward_her's relabelled cells, cost off and on
        her = sweep.load(path.with_name("reward_her.toml"))
        assert spec.grid == {"env.action_cost": [0.0, 0.05]} and spec.fixed["her_ratio"] == 0.8
        assert set(spec.static["reward"]) <= set(her.static["reward"])
        assert (spec.preset, spec.seeds) == (her.preset, her.seeds)
        assert {k: v for k, v in spec.fixed.items() if k != "her_ratio"} == her.fixed
    if name.startswith("reward_95"):  # reward_her's cells carried to a longer budget
        from lapjax.train import presets, program

        her = sweep.load(path.with_name("reward_her.toml"))
        if name == "reward_95":  # the four rewards that learn without relabelling
            assert spec.fixed["her_ratio"] == 0.0 and not spec.grid
            assert set(spec.static["reward"]) <= set(her.static["reward"])
        elif name == "reward_95_her":  # every reward, relabelled
            assert spec.grid == {"her_ratio": [0.8]} and "her_ratio" not in spec.fixed
            assert spec.static["reward"] == her.static["reward"]
        elif name == "reward_95_sparse":  # sparse without relabelling
            assert spec.fixed["her_ratio"] == 0.0 and spec.fixed["reward"] == "sparse"
            assert not spec.grid and not spec.static
        else:  # log with the action cost: reward_action_cost*.toml's cells, longer
            cost = sweep.load(path.with_name("reward_action_cost.toml"))
            assert spec.fixed["reward"] == "log" and "log" in cost.static["reward"]
            assert 0 < spec.fixed["env.action_cost"] in cost.grid["env.action_cost"]
            assert spec.grid == {"her_ratio": [0.0, 0.8]} and not spec.static
        assert (spec.preset, spec.seeds) == (her.preset, her.seeds)
        same = {"total_steps", "her_ratio", "reward", "env.shaping_gamma", "env.action_cost"}
        assert ({k: v for k, v in spec.fixed.items() if k not in same}
                == {k: v for k, v in her.fixed.items() if k not in same})
        if spec.static.get("reward") and "potential" in spec.static["reward"]:
            assert spec.fixed["env.shaping_gamma"] == her.fixed["env.shaping_gamma"]
        s = {**presets.preset(spec.preset), **spec.fixed}
        b = program.budget(s)
        assert b.last_iters == b.chunk_iters  # whole chunks: no short last chunk
        assert spec.fixed["total_steps"] > her.fixed["total_steps"]
    if name == "task_precision":  # the tolerances tighten together, crossed with the step
        assert spec.zip["env.tol_fixed_point"] == spec.zip["env.tol_tip"] == [0.005, 0.002,
                                                                                0.001]
        assert spec.grid["env.max_step"] == [0.05, 0.02] and spec.seeds >= 5
        assert sweep.n_runs(spec) == 6 * spec.seeds
        assert "--criterion default" in text


def test_through_the_cli_json_is_all_of_stdout_and_bad_input_exits_2(tmp_path, capsys):
    from lapjax.cli import main

    d = write_results(tmp_path / "s")
    assert main(["sweep", "report", str(d), "--json", "--no-plot"]) == 0
    out = capsys.readouterr()
    assert json.loads(out.out)["settings"][0]["rank"] == 1
    for argv in ([str(tmp_path / "nowhere")], [str(d), "--target", "0"], [str(d), "--target", "x"]):
        assert main(["sweep", "report", *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and err.startswith("lapjax sweep: error:")
        assert "Traceback" not in err


def test_complete_separation_is_reported_as_counts_with_the_exact_p(res, tmp_path):
    """Where every seed of one setting beats every seed of another, the pair carries the
    counts and the exact two-sided rank test's p (scipy's exact Mann-Whitney test on the
    same seeds, no ties here); elsewhere both are None; the table prints the counts, not
    the degenerate [1.00, 1.00] interval, and improvement.csv carries them."""
    by = {frozenset((p["a"], p["b"])): p for p in res["probability_of_improvement"]}
    lab = {name: _named(res, name)["label"] for name in SETTINGS}
    a_c = by[frozenset((lab["A"], lab["C"]))]["final_success"]
    assert a_c["p"] == 1.0 and a_c["ci"] == [1.0, 1.0]
    assert a_c["separation"] == "5 of 5 above all 4"
    ref = sps.mannwhitneyu(SETTINGS["A"][2], SETTINGS["C"][2], method="exact").pvalue
    assert a_c["separation_p"] == pytest.approx(ref, rel=1e-12) == 2 / 126
    # steps: D reached on every seed, C on none -> complete; B has a censored seed -> a tie
    d_c = by[frozenset((lab["D"], lab["C"]))]["steps_to_target"]
    assert d_c["separation"] == "8 of 8 above all 4"
    b_c = by[frozenset((lab["B"], lab["C"]))]["steps_to_target"]
    assert 0.0 < b_c["p"] < 1.0 and b_c["separation"] is None and b_c["separation_p"] is None
    text = sweep_report.format_table(res)
    assert "5 of 5 above all 4 (exact p 0.016)" in text
    path = sweep_report._write_poi(tmp_path / "improvement.csv", res["probability_of_improvement"])
    with open(path) as fh:
        rows = {frozenset((r["a"], r["b"])): r for r in csv.DictReader(fh)}
    assert rows[frozenset((lab["A"], lab["C"]))]["final_success_separation"] == "5 of 5 above all 4"
    assert rows[frozenset((lab["B"], lab["C"]))]["steps_to_target_separation"] == ""
