"""Every agent through the one training loop: selected by ``agent``, its keys refused
for another agent, resumed bitwise, frozen on divergence beside healthy runs that keep
their bytes; and an agent written outside lapjax (tests/example_agent.py) trains there."""

import contextlib
import io

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lapjax.agents import registry
from lapjax.errors import InputError
from lapjax.runs import driver
from lapjax.train import presets, settings
from lapjax.train.evaluation import eval_keys, summarize_eval
from lapjax.train.program import HParams, TrainConfig, make_train
from tiny_run import TINY, tiny_settings
from toy_env import ToyReach

# the new agents on the efficient recipe's replay (HER, 3-step returns); td3 (the alias)
# on the tiny setting's ring buffer
AGENT_SETTINGS = {
    "sac": {"agent": "sac", "replay": "her", "n_step": 3, "her_ratio": 0.5,
            "alpha_lr": 1e-3},
    "crossq": {"agent": "crossq", "replay": "her", "n_step": 3, "her_ratio": 0.5,
               "crossq_renorm_warmup": 8},
    "td3": {"agent": "td3"},
}
HEALTHY, DIVERGING = 1e-3, 1e20


def _train(name, out, grid, **kw):
    s = presets.apply_overrides(tiny_settings(total_steps=480), AGENT_SETTINGS[name])
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        summary = driver.run_training(s, grid, out, progress=False, plot=False, **kw)
    return summary, err.getvalue()


def _lines(path, runs_kept):
    lines = path.read_text().split("\n")
    return [ln for ln in lines[1:] if ln and int(ln.split(",")[0]) in runs_kept]


@pytest.mark.parametrize("name", sorted(AGENT_SETTINGS))
def test_every_agent_resumes_bitwise_and_freezes_alone(name, tmp_path):
    healthy, _ = _train(name, tmp_path / "healthy", {"critic_lr": [HEALTHY]})
    assert all(p["diverged_at"] is None for p in healthy["runs"])
    assert healthy["mean"]["updates"] > 0
    # resumed after its first chunk: the same bytes
    _train(name, tmp_path / "resumed", {"critic_lr": [HEALTHY]}, max_chunks=1)
    _train(name, tmp_path / "resumed", {"critic_lr": [HEALTHY]}, resume=True)
    for f in ("metrics.csv", "eval.csv"):
        assert (tmp_path / "resumed" / f).read_bytes() == (tmp_path / "healthy" / f).read_bytes()
    # beside a diverging grid point: that run is frozen, the healthy ones keep their bytes
    mixed, err = _train(name, tmp_path / "mixed", {"critic_lr": [HEALTHY, DIVERGING]})
    assert [p["diverged_at"] is None for p in mixed["runs"]] == [True, True, False, False]
    assert err.count("warning") == 2
    for f in ("metrics.csv", "eval.csv"):
        assert _lines(tmp_path / "mixed" / f, {0, 1}) == _lines(tmp_path / "healthy" / f, {0, 1})


def test_the_agent_key_picks_the_agent_and_its_spec():
    from lapjax.train.program import build_config

    base = tiny_settings()
    for name, cls in (("sac", "SAC"), ("crossq", "CrossQ"), ("ddpg", "DDPGAgent")):
        cfg = build_config(presets.apply_overrides(base, {"agent": name}))
        agent = registry.build(cfg.agent, 20, 3, cfg.network)
        assert type(agent).__name__ == cls and cfg.network.hidden == TINY["hidden"]
    td3 = presets.apply_overrides(presets.preset("paper"), {"agent": "td3"})
    assert td3["td3"] is True and build_config(td3).network.network.td3


def test_a_key_of_another_agent_is_refused_with_one_line():
    base = tiny_settings()
    with pytest.raises(InputError, match=r"^target_noise: got it \(--set\) with agent 'sac', "
                                         r"allowed only with agent 'ddpg' or 'td3'$"):
        presets.apply_overrides(base, {"agent": "sac", "target_noise": 0.1})
    with pytest.raises(InputError, match=r"^alpha_lr: got it \(--set\) with agent 'ddpg'"):
        presets.apply_overrides(base, {"alpha_lr": 1e-3})
    with pytest.raises(InputError, match=r"^tau: got it \(--set\) with agent 'crossq'"):
        presets.apply_overrides(base, {"agent": "crossq", "tau": 0.01})
    with pytest.raises(InputError, match=r"^agent: got 'ppo', allowed ddpg, td3, sac, crossq$"):
        presets.apply_overrides(base, {"agent": "ppo"})
    assert settings.keys_to("update", "crossq") == ("actor_lr", "critic_lr", "gamma",
                                                    "alpha_lr", "init_alpha")


def test_a_sweep_grid_vmaps_an_agents_numeric_key(tmp_path):
    """SAC's temperature learning rate as a [grid] axis: one program, two settings."""
    from lapjax.runs import sweep

    f = tmp_path / "s.toml"
    f.write_text('preset = "fast"\nseeds = 1\n[set]\nagent = "sac"\n[grid]\n'
                 'alpha_lr = [1e-4, 1e-3]\n')
    spec = sweep.load(f)
    (g,) = sweep.groups(spec)
    assert g["agent"] == "sac" and spec.axes == {"alpha_lr": [1e-4, 1e-3]}
    f.write_text('preset = "fast"\nseeds = 1\n[set]\nagent = "sac"\n[grid]\n'
                 'noise_std = [0.1, 0.2]\n')
    with pytest.raises(InputError, match=r"^noise_std: got it \(\[grid\]\) with agent 'sac'"):
        sweep.groups(sweep.load(f))


def test_an_agent_written_outside_lapjax_trains_through_the_loop(monkeypatch):
    import example_agent

    monkeypatch.setitem(registry.AGENTS, "example", "example_agent")
    cfg = TrainConfig(network=example_agent.Spec(), agent="example", num_envs=16,
                      batch_size=128, buffer_size=20000, replay="ring", updates_per_iter=2,
                      warmup_steps=512, chunk_iters=50, n_chunks=1)
    env = ToyReach(episode_length=40)
    tr = make_train(cfg, env)
    f = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
    hp = HParams(update=example_agent.HParams(actor_lr=f(1e-3), critic_lr=f(1e-3),
                                              tau=f(0.005), gamma=f(0.95)),
                 eps_start=f(1.0), eps_end=f(0.1), eps_decay_episodes=f(10.0),
                 noise_std=f(0.2), lr_final=f(1.0), noise_final=f(1.0),
                 gamma_gap_final=f(1.0), ou_theta=f(0.15), horizon=f(15 * 50),
                 env=env.params, her_ratio=f(0.0))
    chunk = jax.jit(tr.chunk)
    ts = jax.jit(tr.init)(jax.random.PRNGKey(0), hp)
    keys = eval_keys(0, 500)
    score = lambda ts: summarize_eval(tr.evaluate(ts.agent["pi"], hp, keys, 40))  # noqa: E731
    before = score(ts)
    for c in range(15):
        ts, out = chunk(ts, hp, jnp.int32(c * 50))
    after = score(ts)
    assert np.isfinite(np.asarray(out.critic_loss)).all()
    assert before["success_rate"] < 0.3 and after["success_rate"] > 0.8, (before, after)
