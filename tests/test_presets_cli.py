"""Presets as data, --set overrides, sweeps, and CLI error handling (exit 2)."""

import json

import pytest

from lapjax import presets
from lapjax.cli import main
from lapjax.errors import InputError
from tiny_run import sweep_toml


def test_paper_preset_is_design_section_7():
    p = presets.preset("paper")
    assert p["hidden"] == (900, 900, 60) and p["action_layer"] == 2
    assert p["batch_norm"] and p["init"] == "paper" and not p["td3"]
    assert p["actor_lr"] == p["critic_lr"] == 1e-5
    assert (p["critic_l1"], p["critic_l2"], p["gamma"], p["tau"]) == (0.1, 1e-3, 0.9, 0.01)
    assert (p["batch_size"], p["buffer_size"], p["num_envs"], p["seeds"]) == (16, 60000, 1, 10)
    assert (p["exploration"], p["eps_start"], p["eps_end"], p["eps_decay_episodes"]) == \
        ("eps", 1.0, 0.1, 100.0)
    assert p["total_steps"] == 2000 * 600 and p["episode_length"] == 600


def test_overrides_and_validation():
    s = presets.apply_overrides(presets.preset("fast"),
                                presets.parse_sets(["actor_lr=3e-4", "hidden=(64,64)", "td3=false"]))
    assert s["actor_lr"] == 3e-4 and s["hidden"] == (64, 64) and s["td3"] is False
    for bad in (["actor_lr=-1"], ["gamma=1.5"], ["nosuch=1"], ["num_envs=0"], ["hidden=abc"],
                ["env.nosuch=1"], ["exploration=boltzmann"], ["seed_offset=-1"], ["ou_theta=0"],
                ["lr_final=1.5"]):
        with pytest.raises(InputError):
            presets.apply_overrides(presets.preset("fast"), presets.parse_sets(bad))


def test_seed_offset_numbers_the_runs():
    from lapjax.training import run_table

    s = presets.apply_overrides(presets.preset("fast"), {"seeds": 2, "seed_offset": 5})
    rows = run_table(s, [{"actor_lr": 1e-3}, {"actor_lr": 3e-4}])
    assert [(r["run"], r["grid"], r["seed"]) for r in rows] == [(0, 0, 5), (1, 0, 6), (2, 1, 5),
                                                                (3, 1, 6)]


def test_sweep_files_parse(tmp_path):
    for f in ("sweeps/lr_grid.toml", "sweeps/reward_shaping.toml"):
        name, fixed, grid = presets.load_sweep(f)
        assert name == "fast" and len(presets.grid_points(grid)) == 6
        presets.apply_overrides(presets.preset(name), fixed)
    bad = tmp_path / "bad.toml"
    bad.write_text('[grid]\nhidden = [[8], [16]]\n')
    with pytest.raises(InputError, match="static"):
        presets.load_sweep(bad)


@pytest.mark.parametrize("argv, msg", [
    (["train", "--preset", "nosuch", "--out", "x"], "--preset: got 'nosuch'"),
    (["train", "--set", "actor_lr=-0.001", "--out", "x"], "actor_lr: got -0.001"),
    (["train", "--seeds", "0", "--out", "x"], "--seeds: got 0"),
    (["train", "--descriptor", "nope", "--out", "x"], "--descriptor: got 'nope'"),
    (["train", "--sweep", "nosuch.toml", "--out", "x"], "no such file"),
    (["evaluate", "--run", "/nonexistent"], "no run.json"),
])
def test_bad_cli_values_exit_2(argv, msg, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert msg in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_cli_train_sweep_then_evaluate(tmp_path, capsys):
    """A tiny 2-point grid x 1 seed through the CLI, then `lapjax evaluate --json`."""
    sweep = tmp_path / "s.toml"
    # the shared tiny static settings (one compiled program for the suite), one chunk
    sweep.write_text(sweep_toml("actor_lr = [1e-4, 1e-3]", total_steps=160, eval_every=160))
    out = tmp_path / "run"
    assert main(["train", "--sweep", str(sweep), "--no-progress", "--out", str(out)]) == 0
    for f in ("metrics.csv", "eval.csv", "summary.json", "curves.png", "run.json"):
        assert (out / f).exists(), f
    header = (out / "metrics.csv").read_text().splitlines()[0].split(",")
    assert {"seed", "env_steps", "episode", "total_reward", "steps_to_target", "success"} <= set(header)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_runs"] == 2 and [r["actor_lr"] for r in summary["runs"]] == [1e-4, 1e-3]
    assert summary["device"]["backend"] == "cpu" and summary["device"]["count"] >= 1
    for k in ("success_rate", "median_steps_to_target", "env_steps", "updates", "wall_s"):
        assert k in summary["mean"] and k in summary["runs"][0]
    capsys.readouterr()
    assert main(["evaluate", "--run", str(out), "--n", "16", "--lesion-seed", "3", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["n"] == 16 and len(res["runs"]) == 2
    assert main(["evaluate", "--run", str(out), "--n", "16"]) == 0
    table = capsys.readouterr().out.splitlines()[1:]  # header, 2 runs, mean: one column grid
    assert len(table) == 4 and table[-1].lstrip().startswith("mean")
    assert len({len(line) for line in table}) == 1
    assert main(["train", "--sweep", str(sweep), "--no-progress", "--out", str(out)]) == 2
