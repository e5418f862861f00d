"""Presets as data, --set overrides, and CLI error handling (exit 2)."""

import pytest

from lapjax.train import presets, settings
from lapjax.cli import main
from lapjax.errors import InputError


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


def test_action_smoothing_settings_are_checked():
    """The CAPS weights need their static switch, and the switch needs batch_norm off."""
    on = presets.apply_overrides(presets.preset("fast"), {"action_smoothing": True,
                                                          "smooth_temporal": 0.5})
    assert on["smooth_temporal"] == 0.5 and on["action_smoothing"] is True
    with pytest.raises(InputError, match="smooth_temporal: got 0.5, allowed 0 unless action_smoothing"):
        presets.apply_overrides(presets.preset("fast"), {"smooth_temporal": 0.5})
    with pytest.raises(InputError, match="smooth_spatial: got"):
        settings.validate({**presets.preset("fast"), "smooth_spatial": [0.0, 0.1]})  # a grid
    with pytest.raises(InputError, match="action_smoothing: got true with batch_norm"):
        presets.apply_overrides(presets.preset("paper"), {"action_smoothing": True})


def test_settings_without_later_keys_get_the_preset_defaults():
    """A run.json written before the smoothing keys existed still builds its HParams."""
    from lapjax.train.program import build_hparams, program_for, run_table

    s = presets.apply_overrides(presets.preset("fast"), {"seeds": 2})
    old = {k: v for k, v in s.items() if not k.startswith("smooth_")}
    env, _, _ = program_for(s)
    hp = build_hparams(old, env, run_table(old, [{}]))
    assert hp.update.smooth_temporal.tolist() == [0.0, 0.0]
    assert hp.update.smooth_sigma.tolist() == pytest.approx([0.05, 0.05])


def test_seed_offset_numbers_the_runs():
    from lapjax.train.program import run_table

    s = presets.apply_overrides(presets.preset("fast"), {"seeds": 2, "seed_offset": 5})
    rows = run_table(s, [{"actor_lr": 1e-3}, {"actor_lr": 3e-4}])
    assert [(r["run"], r["grid"], r["seed"]) for r in rows] == [(0, 0, 5), (1, 0, 6), (2, 1, 5),
                                                                (3, 1, 6)]


def test_train_has_no_sweep_flag(capsys):
    """One way to sweep: ``lapjax sweep FILE`` (tests/test_sweep.py); ``train --sweep`` is gone."""
    with pytest.raises(SystemExit) as e:
        main(["train", "--sweep", "sweeps/lr_grid.toml", "--out", "x"])
    assert e.value.code == 2 and "unrecognized arguments: --sweep" in capsys.readouterr().err


@pytest.mark.parametrize("argv, msg", [
    (["train", "--preset", "nosuch", "--out", "x"], "--preset: got 'nosuch'"),
    (["train", "--set", "actor_lr=-0.001", "--out", "x"], "actor_lr: got -0.001"),
    (["train", "--seeds", "0", "--out", "x"], "--seeds: got 0"),
    (["train", "--descriptor", "nope", "--out", "x"], "--descriptor: got 'nope'"),
    (["sweep", "nosuch.toml", "--out", "x"], "no such file"),
    (["evaluate", "--run", "/nonexistent"], "no run.json"),
])
def test_bad_cli_values_exit_2(argv, msg, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert msg in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
