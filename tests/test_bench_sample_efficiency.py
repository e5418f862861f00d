"""``lapjax bench sample-efficiency --smoke``: one method of each kind runs end to end
(a lapjax preset, the paper's method, a brax peer) and the JSON has its rows; every
other method's setting is built and validated without training (each method compiles
its own programs, ~1.5 CPU-minutes apiece: all fourteen would take the suite's budget)."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from lapjax import jsonout
from lapjax.bench import sample_efficiency as se

ROOT = Path(__file__).parents[1]


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("se")
    cmd = [sys.executable, "-m", "lapjax.cli", "bench", "sample-efficiency", "--smoke",
           "--seeds", "2", "--methods", ",".join(SMOKE_METHODS), "--out", str(out), "--json"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=1500, env=_FAST_COMPILE)
    assert res.returncode == 0, res.stderr[-3000:]
    return out, jsonout.loads_strict(res.stdout), res


# the smoke run checks that the methods run end to end, not their speed: XLA's
# optimisation passes are switched off so their programs compile in less time
_FAST_COMPILE = {**os.environ, "JAX_DISABLE_MOST_OPTIMIZATIONS": "1"}
# one of each code path: run_lapjax on a preset, on the paper's setting, run_peer
SMOKE_METHODS = ["efficient", "paper-d1", "sac"]


def test_every_method_has_a_valid_setting():
    """The methods the smoke run leaves out: each lapjax method's full and smoke settings
    validate (settings.validate inside method_settings) and differ from ``efficient`` in
    exactly its ablation's keys; each peer has smoke hyperparameters."""
    assert len(set(se.ALL_METHODS)) == len(se.ALL_METHODS)
    kw = dict(seeds=2, eval_every=1000, eval_n=16, lesion_seed=0)
    base = se.run_settings(se.method_settings("efficient", budget=0, smoke=False), **kw)
    for m in se.LAPJAX_METHODS + se.HISTORY_METHODS:
        for smoke in (False, True):
            s = se.method_settings(m, budget=2000, smoke=smoke)
            assert s["total_steps"] >= 1 and s["seeds"] >= 1, m
        if m in se.VARIANTS and m not in se.TUNED:  # a tuned value may equal the preset's
            got = se.run_settings(se.method_settings(m, budget=0, smoke=False), **kw)
            changed = {k for k in set(got) | set(base) if got.get(k) != base.get(k)}
            assert changed == set(se.VARIANTS[m]), (m, changed)
    # the history is runnable by name but no default; every row is current or history
    assert not set(se.HISTORY) & set(se.DEFAULT_METHODS)
    assert set(se.ALL_METHODS) == set(se.DEFAULT_METHODS) | set(se.HISTORY)
    # every peer has smoke sizes: brax variants through their trainer's, SB3's shared
    assert {se.PEER_VARIANTS[m][0] if m in se.PEER_VARIANTS else "sb3"
            for m in se.PEER_METHODS} == set(se.PEER_SMOKE)
    assert set(se.SB3_VARIANTS) == set(se.PEER_METHODS) - set(se.PEER_VARIANTS)


def test_smoke_json_has_every_method(smoke):
    out, rep, _ = smoke
    names = [m["method"] for m in rep["methods"]]
    assert names == SMOKE_METHODS
    for m in rep["methods"]:
        for key in ("env_steps_to_90", "env_steps_to_95", "updates_to_95", "wall_s_to_95"):
            r = m[key]
            assert r["seeds"] == 2 and len(r["per_seed"]) == 2
            assert r["reached"] == sum(x is not None for x in r["per_seed"])
        assert m["params"] > 0 and m["compile_s"] >= 0
        assert 0.0 <= m["final_success_rate"]["median"] <= 1.0
        assert m["budget_env_steps"] >= 1000 and m["final_updates"] > 0
    assert "descriptor two (paper20)" in rep["paper_reported"]
    assert rep["device"]["backend"] == "cpu" and rep["device"]["count"] >= 1
    for f in ("curves.csv", "episodes.csv", "results.json", "efficiency.png", "paper_figure.png"):
        assert (out / f).stat().st_size > 0


def test_every_json_file_is_strict(smoke):
    """results.json and each method's file: no NaN / Infinity (null where undefined)."""
    out, _, _ = smoke
    files = sorted(out.glob("*.json"))
    assert len(files) >= 2 and any(f.name == "results.json" for f in files)
    for f in files:
        jsonout.loads_strict(f.read_text())


def test_smoke_curves_count_env_steps_and_updates(smoke):
    import csv

    out, rep, _ = smoke
    rows = list(csv.DictReader(open(out / "curves.csv")))
    by = {}
    for r in rows:
        by.setdefault((r["method"], r["seed"]), []).append(r)
    assert {m for m, _ in by} == set(SMOKE_METHODS)
    for (m, _), cur in by.items():
        steps = [int(float(r["env_steps"])) for r in cur]
        upd = [int(float(r["updates"])) for r in cur]
        assert steps == sorted(steps) and upd == sorted(upd), m
        assert all(0.0 <= float(r["success_rate"]) <= 1.0 for r in cur)
    # the efficient preset's counts: num_envs env steps and updates_per_iter updates per
    # vector step once past the warm-up (se.SMOKE's warmup_steps); the budget is exact
    from lapjax.train import presets

    p = presets.preset("efficient")
    n_env, upi, warm = p["num_envs"], p["updates_per_iter"], se.SMOKE["warmup_steps"]
    eff = by[("efficient", "0")]
    for r in eff:
        n = int(r["env_steps"])
        assert n % n_env == 0
        assert int(r["updates"]) == upi * (n // n_env - warm // n_env + 1)
    assert int(eff[-1]["env_steps"]) == 2000
    # run seconds are training only: the evaluations' seconds are counted apart
    res = json.loads((out / "efficient.json").read_text())
    pts = res["curves"]["0"]
    assert all(p["eval_s"] > 0 for p in pts)
    assert [p["eval_s"] for p in pts] == sorted(p["eval_s"] for p in pts)


def test_every_peers_run_seconds_leave_evaluation_out(monkeypatch):
    """A peer's point: seconds since its start less its compilation and its evaluations
    so far (brax's and SB3's curve rows carry both), as lapjax's wall_s."""
    from lapjax.bench import peers, sb3_peer

    curve = [{**POINT, "env_steps": 0, "elapsed_s": 9.0, "eval_s": 4.0},
             {**POINT, "env_steps": 1000, "elapsed_s": 20.0, "eval_s": 6.0}]
    res = {"curve": curve, "compile_s": 3.0, "hparams": {}, "wall_s": 20.0,
           "params_count_total": 1}
    monkeypatch.setattr(peers, "train_peer", lambda *a, **k: res)
    monkeypatch.setattr(sb3_peer, "train_sb3", lambda **k: res)
    for m in ("sac", "sb3-td3-her"):
        got = se.run_peer(m, seeds=1, eval_every=1000, eval_n=16, lesion_seed=0,
                          total_steps=1000, smoke=True)
        assert [p["wall_s"] for p in got["curves"][0]] == [2.0, 11.0], m


def test_rerun_reuses_finished_methods(smoke, tmp_path):
    import shutil

    out, rep, _ = smoke
    cmd = [sys.executable, "-m", "lapjax.cli", "bench", "sample-efficiency", "--smoke",
           "--seeds", "2", "--out", str(out), "--methods", "efficient,paper-d1", "--no-plot"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=_FAST_COMPILE)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stderr.count("finished earlier with the same protocol") == 2
    assert "efficient" in res.stdout and "paper (read off Figs.)" in res.stdout
    # a finished method whose settings are not the method's settings now is run again
    other = tmp_path / "other"
    shutil.copytree(out, other)
    f = other / "paper-d1.json"
    stale = json.loads(f.read_text())
    stale["settings"]["gamma"] = 0.5
    f.write_text(json.dumps(stale))
    cmd[cmd.index(str(out))] = str(other)
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=_FAST_COMPILE)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stderr.count("finished earlier with the same protocol") == 1
    assert "paper-d1: " in res.stderr and "other settings; running it again" in res.stderr
    assert json.loads(f.read_text())["settings"]["gamma"] == 0.9


@pytest.mark.parametrize("argv", [["--methods", "efficient,nope"], ["--seeds", "0"],
                                  ["--budget-of", "fast=abc"], ["--eval-every", "-5"],
                                  ["--peer-set", "efficient:lr=1"], ["--peer-set", "sac:seed=3"],
                                  ["--peer-set", "sac-utd-1:learning_rate"],
                                  ["--peer-set", "sb3-td3-her:nope=1"],
                                  ["--peer-set", "sb3-td3-her:algo=sac"],
                                  ["--seeds-of", "sac=0"], ["--seeds-of", "nope=3"],
                                  ["--eval-every-of", "fast=-1"], ["--seeds-of", "sac=²"],
                                  ["--seeds-of", "sac=10", "--seed-offset", "4294967290"],
                                  ["--split", "test"], ["--lesion-seed", "2"],
                                  ["--split", "test", "--methods", "efficient", "--seeds", "3"]])
def test_bad_flags_exit_2(argv, tmp_path, capsys, monkeypatch):
    """Each bad flag exits 2 with one line and starts nothing: in this process, through
    the CLI's ``main`` (a fresh process per case cost ~5 s of imports each; the installed
    entry point's own no-traceback check is tests/test_bad_inputs.py)."""
    from lapjax.cli import main

    def refuse(*a, **k):
        raise AssertionError("the bad flag was accepted")

    monkeypatch.setattr(se, "run_lapjax", refuse)
    monkeypatch.setattr(se, "run_peer", refuse)
    try:
        code = main(["bench", "sample-efficiency", "--out", str(tmp_path), *argv])
    except SystemExit as e:  # argparse's own errors exit 2 the same way
        code = e.code
    cap = capsys.readouterr()
    assert code == 2, cap.err
    assert "Traceback" not in cap.err and len(cap.err.strip().splitlines()) == 1, cap.err
    assert cap.out == ""


def test_summary_censors_unreached_seeds():
    cur = {0: [{"env_steps": 10, "updates": 5, "wall_s": 1.0, "success_rate": 0.96}],
           1: [{"env_steps": 10, "updates": 5, "wall_s": 1.0, "success_rate": 0.5}]}
    res = {"method": "x", "params": 1, "compile_s": 0.0, "curves": cur}
    row = se.summarize_method(res)
    assert row["env_steps_to_95"]["per_seed"] == [10.0, math.inf]
    assert row["env_steps_to_95"]["reached"] == 1
    assert math.isinf(row["env_steps_to_95"]["median"])


def test_one_step_ablation_equals_a_setting_recorded_before_n_step_existed():
    """``n_step`` at its default is left out of a run's settings (settings.canonical), so
    a result file written before the key existed is still recognised as that setting;
    the 3-step setting it was measured beside (the preset of then, ``efficient-gamma-0.98``)
    differs from it in exactly that key."""
    kw = dict(seeds=5, eval_every=10_000, eval_n=1000, lesion_seed=0)
    one = se.run_settings(se.method_settings("efficient-1-step", budget=0, smoke=False), **kw)
    three = se.run_settings(se.method_settings("efficient-gamma-0.98", budget=0, smoke=False),
                            **kw)
    assert "n_step" not in one
    assert three["n_step"] == 3
    assert {k: v for k, v in three.items() if k != "n_step"} == one


# ------------------------------------------------------- seeds, reuse and names (in-process)


def _args(out, **kw):
    import argparse

    p = argparse.ArgumentParser()
    se.add_arguments(p)
    argv = ["--out", str(out), "--no-plot", "--smoke"]
    for k, v in kw.items():
        argv += [f"--{k.replace('_', '-')}", str(v)]
    return p.parse_args(argv)


POINT = {"env_steps": 1000, "updates": 10, "wall_s": 1.0, "success_rate": 0.5,
         "median_steps_to_target": 50.0, "p90_steps_to_target": 60.0,
         "median_ratio_to_min": 1.1, "p90_ratio_to_min": 1.3, "mean_total_reward": -5.0}


def _stub(calls: list, seeds_of):
    """A stand-in for run_lapjax / run_peer that records its call and returns a result
    with one evaluation point per seed asked for (the decision logic under test does not
    depend on the training)."""

    def run(method, *a, seeds, seed_offset, **kw):
        calls.append((method, seed_offset, seeds))
        curves = {sd: [dict(POINT)] for sd in seeds_of(seed_offset, seeds)}
        settings = None
        if a:  # run_lapjax(method, settings, ...): the settings its file records
            settings = json.loads(json.dumps(se._jsonable(se.run_settings(
                a[0], seeds=seeds, seed_offset=seed_offset, eval_every=kw["eval_every"],
                eval_n=kw["eval_n"], lesion_seed=kw["lesion_seed"]))))
        return {"method": method, "params": 1, "compile_s": 0.0, "curves": curves,
                "episodes": [[method, sd, 1, 60, -1.0, 60, 0] for sd in curves],
                "settings": settings}

    return run


def test_seed_offset_trains_the_seeds_asked_for(tmp_path, monkeypatch):
    from lapjax.train import program

    s = se.run_settings(se.method_settings("efficient", budget=2000, smoke=True), seeds=3,
                        eval_every=1000, eval_n=16, lesion_seed=1, seed_offset=100)
    runs = program.run_table(s, [{}])
    assert [r["seed"] for r in runs] == [100, 101, 102]
    import jax

    want = jax.numpy.stack([jax.random.PRNGKey(sd) for sd in (100, 101, 102)])
    assert (program.run_keys(runs) == want).all()
    # the command passes the offset to both kinds of method, and the peers' seeds follow it
    calls: list = []
    from lapjax.bench import peers

    seen = []
    monkeypatch.setattr(se, "run_lapjax", _stub(calls, lambda o, n: range(o, o + n)))
    monkeypatch.setattr(peers, "train_peer", lambda m, *, seed, **kw: seen.append(seed) or {
        "curve": [{**POINT, "elapsed_s": 1.0}],
        "compile_s": 0.0, "hparams": {}, "wall_s": 1.0, "params_count_total": 1})
    assert se.run(_args(tmp_path, methods="efficient,sac", seeds=2, seed_offset=100,
                        lesion_seed=1)) == 0
    assert calls == [("efficient", 100, 2)]
    assert seen == [100, 101]
    rep = json.loads((tmp_path / "results.json").read_text())
    assert rep["protocol"]["seed_offset"] == 100 and rep["protocol"]["lesion_seed"] == 1


def test_each_method_runs_its_own_seeds_and_evaluation_interval(tmp_path, monkeypatch):
    """--seeds-of / --eval-every-of give one method of an invocation its own seed count and
    evaluation interval: it trains those, its file and its results.json row record them,
    a rerun with the same flags reuses it, and a rerun with another count reruns only it."""
    from lapjax.bench import peers

    calls, seen = [], []

    def lapjax_run(method, settings, *, seeds, seed_offset, eval_every, **kw):
        calls.append((method, seeds, eval_every))
        return _stub([], lambda o, n: range(o, o + n))(
            method, settings, seeds=seeds, seed_offset=seed_offset, eval_every=eval_every, **kw)

    monkeypatch.setattr(se, "run_lapjax", lapjax_run)
    monkeypatch.setattr(peers, "train_peer", lambda m, *, seed, eval_every, **kw: seen.append(
        (seed, eval_every)) or {"curve": [{**POINT, "elapsed_s": 1.0}], "compile_s": 0.0,
                               "hparams": {}, "wall_s": 1.0, "params_count_total": 1})

    def run(n_sac, every=500):
        argv = _args(tmp_path, methods="efficient,sac", seeds=2, seed_offset=100)
        argv.seeds_of, argv.eval_every_of = [f"sac={n_sac}"], [f"sac={every}"]
        assert se.run(argv) == 0
        return json.loads((tmp_path / "results.json").read_text())

    rep = run(3)
    assert calls == [("efficient", 2, 1000)], "--seeds and (smoke) --eval-every"
    assert seen == [(100, 500), (101, 500), (102, 500)]
    rows = {r["method"]: r for r in rep["methods"]}
    assert rows["sac"]["seeds"] == 3 and rows["efficient"]["seeds"] == 2
    assert rows["sac"]["protocol"]["seeds"] == 3 and rows["sac"]["protocol"]["eval_every"] == 500
    assert rows["efficient"]["protocol"]["eval_every"] == 1000
    assert json.loads((tmp_path / "sac.json").read_text())["protocol"] == rows["sac"]["protocol"]
    run(3)
    assert len(calls) == 1 and len(seen) == 3, "same flags: both reused"
    rep = run(4)
    assert len(calls) == 1, "efficient reused"
    assert seen[3:] == [(100, 500), (101, 500), (102, 500), (103, 500)], "sac rerun"
    run(4, every=5000)  # --smoke caps an own interval as it caps --eval-every
    assert seen[7:] == [(100, 1000), (101, 1000), (102, 1000), (103, 1000)]


def _heldout_args(out):
    """benchmarks/heldout.sh's ``lapjax bench sample-efficiency`` command, parsed."""
    import argparse
    import shlex

    text = (ROOT / "benchmarks" / "heldout.sh").read_text().replace("\\\n", " ")
    line = next(x for x in text.splitlines() if x.startswith("exec lapjax bench sample-efficiency"))
    argv = shlex.split(line.replace('"$OUT"', str(out)))[4:]
    p = argparse.ArgumentParser()
    se.add_arguments(p)
    return p.parse_args(argv)


def test_the_heldout_script_reuses_the_committed_peer_results(monkeypatch, tmp_path):
    """benchmarks/heldout.sh is one valid invocation of every validation method, and each
    brax peer result committed in docs/results/heldout records that method's current
    settings and the script's protocol for it: a rerun of the script reuses it (and a peer
    whose defaults changed fails here until its result is rerun).  The SB3 results ran
    on the goal env that ended episodes at success: their settings lack the convention the
    method records now, so a rerun trains them again."""
    from lapjax.bench import sb3_peer

    monkeypatch.setattr(sb3_peer, "require", lambda method: None)  # the suite has no torch
    args = _heldout_args(tmp_path)
    methods, budgets, _ = se._parse(args)
    assert {"efficient", "fast", "sb3-td3-her", "ppo-256"} <= set(methods)
    assert args.seed_offset == 100 and args.lesion_seed == 1
    committed = ROOT / "docs" / "results" / "heldout"
    peers_found = 0
    for m in methods:
        f = committed / f"{m}.json"
        if m not in se.PEER_METHODS or not f.exists():
            continue
        peers_found += 1
        old = json.loads(f.read_text())
        proto = se._protocol(args, m, budgets[m])
        assert old["protocol"] == proto, m
        if m in se.SB3_VARIANTS:  # trained when the goal env ended episodes at success
            assert "goal_env" not in old["settings"], m
            assert se.peer_settings(m, total_steps=budgets[m], eval_every=proto["eval_every"],
                                    smoke=False)["goal_env"].startswith("no termination"), m
            continue
        assert old["settings"] == se.peer_settings(m, total_steps=budgets[m],
                                                   eval_every=proto["eval_every"],
                                                   smoke=False), m
        assert sorted(map(int, old["curves"])) == list(range(100, 100 + proto["seeds"])), m
    assert peers_found == len([m for m in methods if m in se.PEER_METHODS]), "every peer committed"


def test_a_reused_peer_with_other_settings_is_rerun(tmp_path, monkeypatch, capsys):
    calls: list = []

    def peer(method, **kw):
        calls.append(method)
        res = _stub([], lambda o, n: range(o, o + n))(method, **kw)
        res["settings"] = se.peer_settings(method, total_steps=kw["total_steps"],
                                           eval_every=kw["eval_every"], smoke=kw["smoke"])
        return res

    monkeypatch.setattr(se, "run_peer", peer)
    args = lambda: _args(tmp_path, methods="sac", seeds=2)  # noqa: E731
    assert se.run(args()) == 0 and calls == ["sac"]
    assert se.run(args()) == 0 and calls == ["sac"], "same settings: reused"
    f = tmp_path / "sac.json"
    stale = json.loads(f.read_text())
    stale["settings"]["learning_rate"] = 123.0
    f.write_text(json.dumps(stale))
    assert se.run(args()) == 0 and calls == ["sac", "sac"], "other settings: run again"
    assert "sac: " in capsys.readouterr().err
    assert json.loads(f.read_text())["settings"] == se.peer_settings(
        "sac", total_steps=2000, eval_every=1000, smoke=True)


def test_a_reused_result_carries_its_current_name_in_every_file(tmp_path, monkeypatch):
    """A result file of a method under an old name (e.g. ``efficient-utd-1`` for today's
    ``efficient-1-step-utd-1``) is reused under the new one: results.json, curves.csv and
    episodes.csv name only the current method."""
    import csv

    calls: list = []
    monkeypatch.setattr(se, "run_lapjax", _stub(calls, lambda o, n: range(o, o + n)))
    assert se.run(_args(tmp_path, methods="efficient", seeds=2)) == 0
    f = tmp_path / "efficient.json"
    old = json.loads(f.read_text())
    old["method"] = "efficient-old-name"
    old["episodes"] = [["efficient-old-name"] + row[1:] for row in old["episodes"]]
    f.write_text(json.dumps(old))
    assert se.run(_args(tmp_path, methods="efficient", seeds=2)) == 0
    assert len(calls) == 1, "reused, not run again"
    rep = json.loads((tmp_path / "results.json").read_text())
    assert [m["method"] for m in rep["methods"]] == ["efficient"]
    for name in ("curves.csv", "episodes.csv"):
        rows = list(csv.DictReader(open(tmp_path / name)))
        assert rows and {r["method"] for r in rows} == {"efficient"}, name


# ------------------------------------------------------------ Stable-Baselines3 (optional)


def test_sb3_is_refused_with_the_install_hint_when_its_extra_is_absent(tmp_path, monkeypatch,
                                                                        capsys):
    from lapjax.cli import main

    monkeypatch.setitem(sys.modules, "stable_baselines3", None)  # import -> ImportError
    code = main(["bench", "sample-efficiency", "--methods", "efficient,sb3-td3-her", "--smoke",
                 "--out", str(tmp_path)])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sb3-td3-her" in err[0] and "pip install 'lapjax[peers]'" in err[0]
    assert not list(tmp_path.iterdir()), "refused before anything ran"


def test_the_default_methods_leave_sb3_out_without_its_extra(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)
    args = _args(tmp_path)
    methods, _, note = se._parse(args)
    assert methods == [m for m in se.DEFAULT_METHODS if not m.startswith("sb3-")]
    # every SB3 method, the tuned winner too once tuned.json holds it
    assert list(se.SB3_VARIANTS)[:2] == ["sb3-td3-her", "sb3-td3-her-paper"]
    assert note == f"{', '.join(se.SB3_VARIANTS)} left out: pip install 'lapjax[peers]'"
    assert capsys.readouterr().err == "", "printed by run, once every flag is valid"


def test_the_benchmark_and_its_sb3_peer_import_without_torch():
    code = ("import sys; import lapjax.bench.sample_efficiency, lapjax.bench.sb3_peer, "
            "lapjax.bench.peers; from lapjax.bench import sb3_peer; "
            "sb3_peer.settings_of(); assert 'torch' not in sys.modules, 'torch imported'")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]


def test_sb3_settings_refuse_unknown_keys():
    from lapjax.bench import sb3_peer
    from lapjax.errors import InputError

    assert sb3_peer.settings_of({"batch_size": 64})["batch_size"] == 64
    with pytest.raises(InputError, match="unknown nope"):
        sb3_peer.settings_of({"nope": 1})


def test_sb3_evaluation_loop_plays_like_lapjax_evaluation():
    """evaluate_sb3 (host loop, a policy object with SB3's ``predict``) against
    lapjax.train.evaluation.evaluate_policy (jitted while_loop) for the same deterministic
    policy on the goal env's features: the same successes, steps and returns."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from lapjax.bench import sb3_peer
    from lapjax.env.gym_adapter import _core
    from lapjax.train.evaluation import eval_keys, evaluate_policy

    _, base, params = sb3_peer._goal_env(sb3_peer.settings_of())
    features = _core(base, {}).goal()[0]
    w = np.asarray(jax.random.normal(jax.random.PRNGKey(3), (23, 3)), np.float32) * 2.0

    class Policy:  # SB3's predict(obs, deterministic) -> (actions, state)
        def predict(self, obs, deterministic):
            assert deterministic
            x = np.concatenate([obs["observation"], obs["achieved_goal"], obs["desired_goal"]], -1)
            return np.tanh(x @ w), None

    def act(states):
        obs, ach, des, _ = jax.vmap(features)(states.pipeline_state)
        return jnp.tanh(jnp.concatenate([obs, ach, des], -1) @ w)

    keys = eval_keys(0, 16)
    got = sb3_peer.evaluate_sb3(Policy(), base, params, keys, episode_length=120)
    want = jax.jit(lambda k: evaluate_policy(base, params, act, k, 120))(keys)
    np.testing.assert_array_equal(got.success, np.asarray(want.success))
    np.testing.assert_array_equal(got.steps, np.asarray(want.steps))
    np.testing.assert_allclose(got.total_reward, np.asarray(want.total_reward), rtol=1e-4,
                               atol=1e-4)
    np.testing.assert_array_equal(got.min_steps, np.asarray(want.min_steps))
    assert got.success.any() or got.steps.max() == 120


def test_sb3_transition_ids_replay_the_goal_envs_rewards():
    """The SB3 run's env (step info cut to a transition id, rows in a table of the
    buffer's size) against the goal env's own ``compute_reward`` on the full step info:
    the same rewards for the episode's goals and for substituted ones, also after the
    table has wrapped round (capacity 7, 20 steps: only the last 7 ids are live)."""
    import numpy as np

    from lapjax.bench import sb3_peer

    env, _, _ = sb3_peer._goal_env(sb3_peer.settings_of({"buffer_size": 7}))
    twin, _, _ = sb3_peer._goal_env(sb3_peer.settings_of({"buffer_size": 7}))
    goal_env = twin.unwrapped  # the same env, stepped alongside with its full info
    rng = np.random.default_rng(0)
    env.reset(seed=3)
    goal_env.reset(seed=3)
    kept = []  # (slim info, full info, achieved, desired, reward)
    for _ in range(20):
        a = rng.uniform(-1, 1, 3).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(a)
        obs2, reward2, _, _, full = goal_env.step(a)
        assert set(info) == {"transition", "is_success"} and reward == reward2
        kept.append((info, full, obs["achieved_goal"], obs["desired_goal"], reward))
        if terminated or truncated:
            env.reset()
            goal_env.reset()
    live = kept[-7:]
    slim = [k[0] for k in live]
    full = [k[1] for k in live]
    ach = np.stack([k[2] for k in live])
    des = np.stack([k[3] for k in live])
    np.testing.assert_array_equal(env.compute_reward(ach, des, slim),
                                  np.asarray([k[4] for k in live], np.float32))
    other = des[::-1] + rng.normal(0, 0.01, des.shape).astype(np.float32)
    np.testing.assert_array_equal(env.compute_reward(ach, other, slim),
                                  goal_env.compute_reward(ach, other, full))
    assert env.compute_reward(ach[0], other[0], slim[0]) == goal_env.compute_reward(
        ach[0], other[0], full[0])


def test_sb3_fine_features_are_lapjaxs_fine_descriptor():
    """fine_goal_features (NumPy ops here, torch in the SB3 run) on the goal env's dict
    observation against lapjax.env.descriptors.fine of the same mechanism states (JAX),
    on random joints of several planned lesions, and for a relabelled goal against the
    descriptor of the task with that goal (LaparoscopeEnv.with_goal)."""
    import types

    import jax
    import numpy as np

    from lapjax.bench import sb3_peer
    from lapjax.env import descriptors
    from lapjax.env.descriptors import workspace
    from lapjax.env.gym_adapter import _core
    from lapjax.env.laparoscope import measure

    _, base, params = sb3_peer._goal_env(sb3_peer.settings_of())
    features = _core(base, {}).goal()[0]
    ops = types.SimpleNamespace(tanh=np.tanh, sqrt=np.sqrt,
                                cat=lambda xs: np.concatenate(xs, -1),
                                stack=lambda xs: np.stack(xs, -1))
    reach = workspace(params).reach
    rng = np.random.default_rng(1)
    for k in range(6):
        s = base.reset_fn(params, jax.random.PRNGKey(k))
        mech = s.pipeline_state.replace(q=np.asarray(rng.uniform(-np.pi, np.pi, 3), np.float32))
        if k % 2:  # a relabelled goal: another pose's (P_f, P_e)
            other = mech.replace(q=np.asarray(rng.uniform(-np.pi, np.pi, 3), np.float32))
            mech = mech.replace(task=base.with_goal(mech.task, base.achieved_goal(other)))
        obs, ach, des, _ = (np.asarray(x) for x in features(mech))
        got = sb3_peer.fine_goal_features(obs[None], ach[None], des[None], reach, ops)[0]
        want = np.asarray(descriptors.fine(mech, measure(mech, params.tol_fixed_point,
                                                         params.tol_tip)))
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=2e-5)


# ------------------------------------------------------------------ peer variants, --peer-set


def test_peer_variants_train_brax_with_their_keywords_and_task(tmp_path, monkeypatch):
    """Each variant reaches brax's trainer with its keywords and task; the update ratio of
    sac-utd-1 / -2 / -4 is lapjax's definition (updates per env step: 16 envs x k / 16)."""
    from lapjax.bench import peers

    seen = {}

    def fake(trainer, *, seed, hparams, descriptor, reward, action_cost, **kw):
        seen[(trainer, seed)] = (dict(hparams), descriptor, reward, action_cost)
        return {"curve": [{**POINT, "elapsed_s": 1.0}], "params_count": 1, "compile_s": 0.0}

    monkeypatch.setattr(peers, "train_peer", fake)
    for m, ratio in (("sac-utd-1", 1.0), ("sac-utd-2", 2.0), ("sac-utd-4", 4.0)):
        seen.clear()
        res = se.run_peer(m, seeds=1, eval_every=1000, eval_n=16, lesion_seed=0,
                          total_steps=2000, smoke=False)
        (hp, desc, reward, cost), = seen.values()
        assert hp["grad_updates_per_step"] / peers.SAC_DEFAULTS["num_envs"] == ratio
        assert (desc, reward, cost) == ("fine", "log", 0.05)
        assert res["settings"]["reward"] == "log" and res["settings"]["action_cost"] == 0.05
        assert res["settings"]["trainer"] == "sac"
    seen.clear()
    se.run_peer("sac-utd-1-paper", seeds=1, eval_every=1000, eval_n=16, lesion_seed=0,
                total_steps=2000, smoke=False)
    (hp, _, reward, cost), = seen.values()
    assert (hp["grad_updates_per_step"], reward, cost) == (16, "paper", 0.0)
    assert hp["learning_rate"] == se.PEER_VARIANTS["sac-utd-1"][1]["learning_rate"]
    # the plain peers record what they did before the variants existed (no cost, no trainer)
    rec = se.peer_settings("sac", total_steps=2000, eval_every=1000, smoke=False)
    assert "action_cost" not in rec and "trainer" not in rec and rec["reward"] == "paper"
    # ppo-256-paper: ppo-256's keywords, the paper reward without action cost
    _, hp256, task256 = se.peer_config("ppo-256", smoke=False)
    _, hp_p, task_p = se.peer_config("ppo-256-paper", smoke=False)
    assert hp_p == hp256 and task256["reward"] == "log"
    assert (task_p["reward"], task_p["action_cost"]) == ("paper", 0.0)
    rec = se.peer_settings("ppo-256-paper", total_steps=2000, eval_every=1000, smoke=False)
    assert rec["reward"] == "paper" and "action_cost" not in rec and rec["num_envs"] == 256
    # ppo-1024: brax's PPO needs batch_size * num_minibatches divisible by num_envs
    for m, n in (("ppo-256", 256), ("ppo-1024", 1024), ("ppo-256-paper", 256)):
        _, hp, _ = se.peer_config(m, smoke=False)
        assert hp["num_envs"] == n and hp["batch_size"] * hp["num_minibatches"] % n == 0


def test_peer_set_changes_one_peer_and_its_recorded_settings(tmp_path, monkeypatch):
    """--peer-set METHOD:KEY=VALUE reaches that peer's trainer (brax keyword or task key),
    is recorded, and a result recorded without it is run again."""
    from lapjax.bench import peers

    seen = []

    def fake(trainer, *, seed, hparams, reward, action_cost, **kw):
        seen.append((hparams.get("learning_rate"), hparams.get("batch_size"), reward,
                     action_cost))
        return {"curve": [{**POINT, "elapsed_s": 1.0}], "params_count": 1, "compile_s": 0.0}

    monkeypatch.setattr(peers, "train_peer", fake)
    import argparse

    p = argparse.ArgumentParser()
    se.add_arguments(p)
    base = ["--out", str(tmp_path), "--no-plot", "--smoke", "--seeds", "1",
            "--methods", "sac-utd-1"]
    assert se.run(p.parse_args(base)) == 0
    assert seen == [(1e-3, 32, "log", 0.05)]  # the variant's lr, the smoke batch
    tuned = base + ["--peer-set", "sac-utd-1:learning_rate=3e-4",
                    "--peer-set", "sac-utd-1:batch_size=64", "--peer-set", "sac-utd-1:reward=paper"]
    assert se.run(p.parse_args(tuned)) == 0
    assert seen[-1] == (3e-4, 64, "paper", 0.05), "other settings: run again with them"
    rec = json.loads((tmp_path / "sac-utd-1.json").read_text())["settings"]
    assert (rec["learning_rate"], rec["batch_size"], rec["reward"]) == (3e-4, 64, "paper")
    assert se.run(p.parse_args(tuned)) == 0 and len(seen) == 2, "same settings: reused"


def test_the_sb3_paper_variant_trains_and_records_the_paper_reward(tmp_path, monkeypatch):
    """sb3-td3-her-paper is sb3-td3-her's settings with the paper reward and no action
    cost: what reaches train_sb3 and what sb3-td3-her-paper.json records; --peer-set of
    one SB3 method leaves the other's settings alone."""
    from lapjax.bench import sb3_peer

    seen = {}

    def fake(*, seed, hparams, **kw):
        seen.setdefault(seed, []).append(sb3_peer.settings_of(hparams))
        return {"curve": [{**POINT, "elapsed_s": 1.0}], "params_count": 1, "compile_s": 0.0}

    monkeypatch.setattr(sb3_peer, "train_sb3", fake)
    monkeypatch.setattr(sb3_peer, "require", lambda method: None)
    import argparse

    p = argparse.ArgumentParser()
    se.add_arguments(p)
    argv = ["--out", str(tmp_path), "--no-plot", "--seeds", "1", "--seed-offset", "7",
            "--budget", "2000", "--eval-every", "1000", "--eval-n", "16",
            "--methods", "sb3-td3-her,sb3-td3-her-paper",
            "--peer-set", "sb3-td3-her:learning_rate=1e-3"]
    assert se.run(p.parse_args(argv)) == 0
    best, paper = seen[7]
    assert (best["reward"], best["action_cost"], best["learning_rate"]) == ("log", 0.05, 1e-3)
    assert (paper["reward"], paper["action_cost"]) == ("paper", 0.0)
    assert paper["learning_rate"] == sb3_peer.SB3_DEFAULTS["learning_rate"]
    assert {k: v for k, v in paper.items() if k not in ("reward", "action_cost")} == {
        k: v for k, v in sb3_peer.SB3_DEFAULTS.items() if k not in ("reward", "action_cost")}
    rec = json.loads((tmp_path / "sb3-td3-her-paper.json").read_text())
    assert rec["method"] == "sb3-td3-her-paper"
    assert (rec["settings"]["reward"], rec["settings"]["action_cost"]) == ("paper", 0.0)
    rows = {r["method"]: r for r in json.loads((tmp_path / "results.json").read_text())["methods"]}
    assert set(rows) == {"sb3-td3-her", "sb3-td3-her-paper"}


def test_peer_set_reaches_the_sb3_method_and_its_recorded_settings(tmp_path, monkeypatch):
    """--peer-set sb3-td3-her:KEY=VALUE (a key of SB3_DEFAULTS) reaches train_sb3 over the
    smoke sizes, is recorded in sb3-td3-her.json, and a result without it is run again."""
    from lapjax.bench import sb3_peer

    seen = []

    def fake(*, seed, hparams, **kw):
        seen.append(sb3_peer.settings_of(hparams))
        return {"curve": [{**POINT, "elapsed_s": 1.0}], "params_count": 1, "compile_s": 0.0}

    monkeypatch.setattr(sb3_peer, "train_sb3", fake)
    monkeypatch.setattr(sb3_peer, "require", lambda method: None)
    import argparse

    p = argparse.ArgumentParser()
    se.add_arguments(p)
    base = ["--out", str(tmp_path), "--no-plot", "--smoke", "--seeds", "1",
            "--methods", "sb3-td3-her"]
    assert se.run(p.parse_args(base)) == 0
    assert (seen[-1]["learning_rate"], seen[-1]["batch_size"]) == (3e-4, 32)
    tuned = base + ["--peer-set", "sb3-td3-her:learning_rate=1e-3",
                    "--peer-set", "sb3-td3-her:batch_size=64"]
    assert se.run(p.parse_args(tuned)) == 0
    assert (seen[-1]["learning_rate"], seen[-1]["batch_size"]) == (1e-3, 64)
    assert seen[-1]["net_arch"] == [32, 32], "the smoke sizes stay under --peer-set"
    rec = json.loads((tmp_path / "sb3-td3-her.json").read_text())["settings"]
    assert (rec["learning_rate"], rec["batch_size"]) == (1e-3, 64)
    assert se.run(p.parse_args(tuned)) == 0 and len(seen) == 2, "same settings: reused"


def _plain_args(out, **kw):
    """Parsed flags without --smoke (the test split refuses it)."""
    import argparse

    p = argparse.ArgumentParser()
    se.add_arguments(p)
    argv = ["--out", str(out), "--no-plot"]
    for k, v in kw.items():
        argv += [f"--{k.replace('_', '-')}", str(v)]
    return p.parse_args(argv)


def test_the_test_split_is_sealed_and_every_run_is_a_ledger_line(tmp_path, monkeypatch):
    """--split test trains seeds 1000-1009 on lesion seed 2 at each kind's fixed budget
    and appends a started line before each method runs and a finished line after (none
    for a reused result); the flags it fixes are refused beside it, it needs --methods,
    and without it the test seeds and lesions are refused."""
    from lapjax.bench import peers, splits
    from lapjax.errors import InputError

    calls: list = []
    monkeypatch.setattr(se, "run_lapjax", _stub(calls, lambda o, n: range(o, o + n)))
    seen = []
    monkeypatch.setattr(peers, "train_peer", lambda m, *, seed, total_steps, eval_every,
                        lesion_seed, **kw: seen.append((seed, total_steps, eval_every,
                                                        lesion_seed)) or {
        "curve": [{**POINT, "elapsed_s": 1.0}],
        "compile_s": 0.0, "hparams": {}, "wall_s": 1.0, "params_count_total": 1})
    ledger = tmp_path / "ledger.csv"
    out = tmp_path / "out"
    assert se.run(_plain_args(out, methods="efficient,ppo-256", split="test",
                              ledger=ledger)) == 0
    assert calls == [("efficient", 1000, 10)]
    assert seen == [(sd, 1_000_000, 50_000, 2) for sd in range(1000, 1010)]
    lines = splits.read(ledger)
    assert [(ln["status"], ln["method"]) for ln in lines] == [
        ("started", "efficient"), ("finished", "efficient"), ("started", "ppo-256"),
        ("finished", "ppo-256")]
    rep = json.loads((out / "results.json").read_text())
    assert rep["protocol"]["split"] == "test" and rep["protocol"]["lesion_seed"] == 2
    rows = {r["method"]: r for r in rep["methods"]}
    assert rows["efficient"]["protocol"]["budget"] == 30_000
    assert rows["efficient"]["protocol"]["eval_every"] == 5_000
    for ln in lines:
        assert ln["settings_hash"] == rows[ln["method"]]["settings_hash"]
        assert ln["seeds"] == "10" and ln["lesion_seed"] == "2" and ln["smoke"] == "0"
        assert ln["eval_n"] == "1000" and ln["commit"] and ln["machine"]
        assert ln["date"].endswith("Z")
    assert splits.times_run(lines, rows["efficient"]["settings_hash"]) == 1
    # a second invocation into the same folder reuses both: no new line
    assert se.run(_plain_args(out, methods="efficient,ppo-256", split="test",
                              ledger=ledger)) == 0
    assert len(splits.read(ledger)) == 4 and len(calls) == 1
    # the split fixes its seeds, lesions, budgets, evaluation set and settings
    for extra in ({"seeds": 5}, {"lesion_seed": 2}, {"budget_of": "efficient=100"},
                  {"eval_every": 1000}, {"seed_offset": 1000}, {"eval_n": 1000},
                  {"peer_set": "sac:learning_rate=1"}):
        with pytest.raises(InputError, match="allowed only without --split test"):
            se._parse(_plain_args(tmp_path, methods="efficient", split="test", ledger=ledger,
                                  **extra))
    with pytest.raises(InputError, match="--smoke: got True, allowed only without --split test"):
        se._parse(_args(tmp_path, methods="efficient", split="test", ledger=ledger))
    with pytest.raises(InputError, match="--methods: got none"):
        se._parse(_plain_args(tmp_path, split="test", ledger=ledger))
    for sealed in ({"lesion_seed": 2}, {"seed_offset": 1005, "seeds": 2},
                   {"seed_offset": 995, "seeds": 6}):
        with pytest.raises(InputError, match="the sealed test split's"):
            se._parse(_args(tmp_path, methods="efficient", **sealed))
    se._parse(_args(tmp_path, methods="efficient", seed_offset=995, seeds=5))  # 995..999
    with pytest.raises(InputError, match="--ledger"):
        se._parse(_plain_args(tmp_path, methods="efficient", split="test",
                              ledger=tmp_path / "nope" / "ledger.csv"))
    a = _args(tmp_path, methods="efficient", split="validation")
    se._parse(a)
    assert (a.seed_offset, a.lesion_seed, a.seeds) == (100, 1, 5)
    assert "split" not in se._protocol(a, "efficient", 1000), "the validation seeds' files"


def test_an_interrupted_peer_run_goes_on_from_its_next_seed(tmp_path, monkeypatch):
    """A peer's test-split run stopped after 3 seeds: the rerun trains seeds 1003-1009
    only, under a "resumed" ledger line (the split met once), its result keeps the first
    run's seeds as they were, and the per-seed files go once the method's file is
    written.  Other settings do not reuse them."""
    from lapjax.bench import peers, splits

    seen = []

    def train(m, *, seed, **kw):
        if seed == 1003 and not any(s == 1003 for s in seen):
            seen.append(seed)
            raise KeyboardInterrupt  # the machine stops during seed 1003
        seen.append(seed)
        return {"curve": [{**POINT, "success_rate": (seed - 1000) / 10, "elapsed_s": 1.0,
                           "median_steps_to_target": math.nan}],
                "compile_s": 0.0, "hparams": {}, "wall_s": 1.0, "params_count_total": 1}

    monkeypatch.setattr(peers, "train_peer", train)
    ledger, out = tmp_path / "ledger.csv", tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        se.run(_plain_args(out, methods="ppo-256", split="test", ledger=ledger))
    assert sorted(p.name for p in (out / "ppo-256.seeds").iterdir()) == [
        "1000.json", "1001.json", "1002.json"]
    assert se.run(_plain_args(out, methods="ppo-256", split="test", ledger=ledger)) == 0
    assert seen == [1000, 1001, 1002, 1003, *range(1003, 1010)]
    lines = splits.read(ledger)
    assert [ln["status"] for ln in lines] == ["started", "resumed", "finished"]
    assert splits.times_run(lines, lines[0]["settings_hash"]) == 1
    assert not (out / "ppo-256.seeds").exists()
    res = json.loads((out / "ppo-256.json").read_text())
    assert sorted(res["curves"]) == [str(sd) for sd in range(1000, 1010)]
    assert [res["curves"][str(sd)][0]["success_rate"] for sd in range(1000, 1010)] == [
        (sd - 1000) / 10 for sd in range(1000, 1010)]
    # a stored seed of other settings is not reused
    key = {"protocol": {"seeds": 10}, "settings": {"a": 1}}
    d = tmp_path / "seeds"
    d.mkdir()
    (d / "5.json").write_text(json.dumps({"key": key, "result": {"curve": []}}))
    assert list(se.stored_seeds(d, [4, 5], key)) == [5]
    assert list(se.stored_seeds(d, [4, 5], {**key, "settings": {"a": 2}})) == []


def test_seeds_trained_two_at_a_time_each_reach_their_own_seed():
    """train_seeds with 2 workers: every seed once, in spawned processes (the builtin
    ``dict`` stands for the trainer: it returns the keywords it was called with), each
    result handed back under its own seed; with 1 worker in this process, in order."""
    got: dict = {}
    se.train_seeds(dict, [3, 4, 5], lambda sd, r: got.setdefault(sd, r), workers=2, a=1)
    assert got == {sd: {"seed": sd, "a": 1} for sd in (3, 4, 5)}
    order: list = []
    se.train_seeds(lambda *, seed, a: (seed, os.getpid()), [7, 8],
                   lambda sd, r: order.append((sd, r)), workers=1, a=1)
    assert order == [(7, (7, os.getpid())), (8, (8, os.getpid()))]


def test_the_test_split_script_runs_every_tuned_winner_and_nothing_else(tmp_path):
    """benchmarks/test_split.sh: --split test with every method's tuned winner
    (lapjax.bench.tuning.TUNED_NAMES) and no flag that the split fixes itself."""
    import argparse
    import shlex

    from lapjax.bench import tuning

    text = (ROOT / "benchmarks" / "test_split.sh").read_text().replace("\\\n", " ")
    line = next(x for x in text.splitlines() if x.startswith("exec lapjax bench sample-efficiency"))
    argv = shlex.split(line.replace('"$OUT"', str(tmp_path)))[4:]
    p = argparse.ArgumentParser()
    se.add_arguments(p)
    args = p.parse_args(argv)
    assert args.split == "test"
    assert args.methods.split(",") == [tuning.TUNED_NAMES[m] for m in tuning.SPACES]
    assert all(getattr(args, k) in (None, [], False) for k in se._TEST_FIXED)
