"""The tuning protocol (lapjax.bench.tuning): the same seeded Sobol draw for every method,
each configuration a valid setting of its method, the committed sweep files are the
draw's, and the score and the winner follow the rule written before the runs."""

import importlib.util
import json
import math
from pathlib import Path

import pytest

from lapjax.bench import tuning

ROOT = Path(__file__).parents[1]


def _inverse(d: tuning.Dim, v) -> tuple[float, float]:
    """The interval of [0, 1) that a Dim maps onto the value v (its share)."""
    if d.kind == "choice":
        k = d.choices.index(v)
        return k / len(d.choices), (k + 1) / len(d.choices)
    if d.kind == "gap":
        a, b = math.log(1 - d.hi), math.log(1 - d.lo)
        u = (math.log(1 - v) - a) / (b - a)
    elif d.kind == "log":
        u = (math.log(v) - math.log(d.lo)) / (math.log(d.hi) - math.log(d.lo))
    else:
        u = (v - d.lo) / (d.hi - d.lo)
    return u - 1e-3, u + 1e-3  # the values are rounded to 3-6 digits


@pytest.mark.parametrize("method", list(tuning.SPACES))
def test_every_method_gets_eight_sobol_configurations_in_its_space(method):
    """Eight configurations, the same for the same seed; every value inside its range;
    the Sobol property: each knob's eight values fall in eight different eighths of its
    range (a continuous knob) or split as evenly as they can (a choice)."""
    cfgs = tuning.draw(method)
    assert len(cfgs) == tuning.N_CONFIGS == 8 and cfgs == tuning.draw(method)
    assert tuning.draw(method, seed=7) != cfgs
    for d in tuning.SPACES[method]:
        vals = [c[d.name] for c in cfgs]
        if d.kind == "choice":  # one point per eighth: a choice's share bounds its count
            for k, c in enumerate(d.choices):
                lo, hi = 8 * k / len(d.choices), 8 * (k + 1) / len(d.choices)
                inside, touched = math.floor(hi) - math.ceil(lo), math.ceil(hi) - math.floor(lo)
                assert inside <= vals.count(c) <= touched, (d.name, c, vals)
            continue
        assert all(d.lo - 1e-9 <= v <= d.hi + 1e-9 for v in vals), d.name
        eighths = {int(sum(_inverse(d, v)) / 2 * 8) for v in vals}
        assert len(eighths) == 8, (d.name, vals)
    names = [d.name for d in tuning.SPACES[method]]
    assert names[:2] == ["gamma", "lr"], "the discount and learning rate for every method"


@pytest.mark.parametrize("agent", tuning.LAPJAX_AGENTS)
def test_the_committed_sweep_files_are_the_draw_and_valid_settings(agent):
    """sweeps/tune/<agent>/cN.toml are what `benchmarks/tune.py plan` writes now; each is
    one static group of two development seeds whose setting validates for its agent."""
    from lapjax.runs import sweep

    for i, cfg in enumerate(tuning.draw(agent)):
        path = ROOT / "sweeps" / "tune" / agent / f"c{i}.toml"
        assert path.read_text() == tuning.sweep_text(agent, i, cfg)
        spec = sweep.load(path)
        (s,) = sweep.groups(spec)
        assert s["agent"] == agent and s["seeds"] == 2 and s["seed_offset"] == 0
        assert s["lesion_seed"] == 0 and s["total_steps"] == 20_000
        # every chunk of whole vector steps ends with an evaluation: 4,992, 9,984, ...
        assert s["eval_every"] == s["chunk_steps"] == 4992 and 4992 % s["num_envs"] == 0
        assert s["gamma"] == cfg["gamma"] and s["critic_lr"] == cfg["lr"]
        assert s["updates_per_iter"] == 16 * cfg["utd"] and s["n_step"] == cfg["n_step"]
        assert tuple(s["hidden"]) == (cfg["width"],) * 2


def test_every_peer_configuration_is_a_valid_setting_of_its_base():
    from lapjax.bench import sample_efficiency as se
    from lapjax.bench import sb3_peer

    for m, base in tuning.PEER_BASE.items():
        budget, every = tuning.BUDGET[tuning.kind(m)]
        for cfg in tuning.draw(m):
            ov = tuning.overrides(m, cfg)
            if m == "sb3-td3-her":
                s = sb3_peer.settings_of(ov)
                assert s["gamma"] == cfg["gamma"] and s["gradient_steps"] == cfg["utd"]
                continue
            rec = se.peer_settings(base, total_steps=budget, eval_every=every, smoke=False,
                                   overrides=ov)
            assert rec["discounting"] == cfg["gamma"] and rec["reward"] == "log"
            if m == "brax-ppo":  # brax: batch_size * num_minibatches a multiple of envs
                assert rec["batch_size"] * rec["num_minibatches"] % rec["num_envs"] == 0
    assert tuning.BUDGET == {"off-policy": (20_000, 5_000), "ppo": (1_000_000, 50_000)}


def test_the_score_is_the_mean_success_at_four_checkpoints_and_the_winner_its_best():
    # evaluations of a 16-env run: every 4,992 env steps (within 5 % of 5k)
    a = {0: [(0, 0.0), (4992, 0.2), (9984, 0.4), (14976, 0.6), (19968, 0.8)],
         1: [(0, 0.0), (4992, 0.0), (9984, 0.2), (14976, 0.2), (19968, 1.0)]}
    sc = tuning.score(a, 20_000)
    # linear between the evaluations: seed 0 at 5k is 0.2 + 8/4992 * 0.2, ...
    want0 = [0.2 + 0.2 * 8 / 4992, 0.4 + 0.2 * 16 / 4992, 0.6 + 0.2 * 24 / 4992, 0.8]
    want1 = [0.0 + 0.2 * 8 / 4992, 0.2, 0.2 + 0.8 * 24 / 4992, 1.0]
    assert sc["per_seed"] == pytest.approx([sum(want0) / 4, sum(want1) / 4])
    assert sc["final"] == pytest.approx(0.9)
    # brax's evaluation steps (its epochs, not round numbers): read between them
    brax = {0: [(0, 0.0), (7056, 0.7), (12064, 0.8), (17072, 0.9), (22080, 1.0)]}
    got = tuning.score(brax, 20_000)["per_seed"][0]
    assert got == pytest.approx((0.7 * 5000 / 7056 + 0.8 - 0.1 * 2064 / 5008
                                 + 0.9 - 0.1 * 2072 / 5008 + 0.9 + 0.1 * 2928 / 5008) / 4)
    with pytest.raises(ValueError, match="within 5 %"):
        tuning.score({0: [(0, 0.0), (10_000, 1.0)]}, 20_000)  # never evaluated near 20k
    b = {"score": sc["score"], "final": 0.95}
    c = {"score": 0.3, "final": 1.0}
    assert tuning.winner([sc, b, c]) == 1, "a tie on the score: the higher final success"
    assert tuning.winner([sc, dict(sc), c]) == 0, "then the lower index"


def test_winners_file_gives_the_benchmarks_tuned_methods(tmp_path):
    from lapjax.train import presets

    cfgs = {m: tuning.draw(m)[3] for m in tuning.SPACES}
    path = tmp_path / "tuned.json"
    path.write_text(json.dumps({m: {"config": c, "index": 3, "score": 0.5}
                                for m, c in cfgs.items()}))
    got = tuning.tuned_methods(path)
    assert set(got) == {f"{m}-tuned" for m in tuning.SPACES}
    for name, (m, ov) in got.items():
        assert ov == tuning.overrides(m, cfgs[m])
        if m in tuning.LAPJAX_AGENTS:
            s = presets.apply_overrides(presets.preset("efficient"), ov)
            assert s["agent"] == m
    assert tuning.tuned_methods(tmp_path / "absent.json") == {}


def test_the_tune_script_scores_finished_configurations(tmp_path, monkeypatch):
    """`benchmarks/tune.py score` reads each configuration's curves and writes a winner
    only for a method whose every configuration has finished."""
    spec = importlib.util.spec_from_file_location("tune", ROOT / "benchmarks" / "tune.py")
    tune = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tune)
    monkeypatch.setattr(tune, "RESULTS", tmp_path / "results")
    monkeypatch.setattr(tuning, "WINNERS", tmp_path / "tuned.json")
    out = tmp_path / "runs"
    for i, cfg in enumerate(tuning.draw("td3")):
        d = out / "td3" / f"c{i}"
        d.mkdir(parents=True)
        y = 0.1 * i if i != 5 else 0.99
        curves = {s: [[0, 0.0], [4992, y], [9984, y], [14976, y], [19968, y]] for s in (0, 1)}
        (d / "curves.json").write_text(json.dumps({"settings": cfg, "curves": curves}))
    (out / "sac" / "c0").mkdir(parents=True)  # one sac configuration only
    (out / "sac" / "c0" / "curves.json").write_text(json.dumps(
        {"settings": tuning.draw("sac")[0],
         "curves": {"0": [[4992, 1.0], [9984, 1.0], [14976, 1.0], [19968, 1.0]]}}))
    tune.score(out, write=True)
    won = json.loads((tmp_path / "tuned.json").read_text())
    assert set(won) == {"td3"} and won["td3"]["index"] == 5
    assert won["td3"]["config"] == tuning.draw("td3")[5]
    rows = (tmp_path / "results" / "scores.csv").read_text().splitlines()
    assert len(rows) == 1 + 8 + 1
    md = (tmp_path / "results" / "scores.md").read_text()
    assert "## `td3` (8 of 8 finished)" in md and "## `sac` (1 of 8 finished)" in md
    bold = [line for line in md.splitlines() if line.startswith("| **")]
    assert len(bold) == 1 and bold[0].startswith("| **c5** |") and "**0.990**" in bold[0]
    # a result of another draw (the space or the seed changed since) is refused
    (out / "sac" / "c0" / "curves.json").write_text(json.dumps(
        {"settings": tuning.draw("sac")[1], "curves": {}}))
    with pytest.raises(SystemExit, match="the protocol's configuration is now"):
        tune.score(out, write=False)


def test_the_tune_script_resumes_from_the_committed_record(tmp_path, monkeypatch):
    """`run` skips a configuration whose curves the record holds (no training starts) and
    refuses a record of another draw."""
    spec = importlib.util.spec_from_file_location("tune", ROOT / "benchmarks" / "tune.py")
    tune = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tune)

    def no_training(*a, **k):
        raise AssertionError("a recorded configuration was trained again")

    monkeypatch.setattr(tune.subprocess, "run", no_training)
    record = tmp_path / "record"
    (record / "td3" / "c2").mkdir(parents=True)
    (record / "td3" / "c2" / "curves.json").write_text(json.dumps(
        {"settings": tuning.draw("td3")[2], "curves": {"0": [[19968, 0.5]]}}))
    tune.run("td3", [2], tmp_path / "runs", record=record)
    assert not (tmp_path / "runs" / "td3" / "c2" / "sweep").exists()
    (record / "td3" / "c2" / "curves.json").write_text(json.dumps(
        {"settings": tuning.draw("td3")[3], "curves": {}}))
    with pytest.raises(SystemExit, match="the protocol's configuration is now"):
        tune.run("td3", [2], tmp_path / "runs", record=record)
