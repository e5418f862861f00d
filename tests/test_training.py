"""Training loop: vmap == separate runs, truncation bootstrapping, schedule, learning."""

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lapjax.agents.ddpg import DDPGSpec, NetworkSpec, UpdateHParams
from lapjax.train.evaluation import eval_keys, summarize_eval
from lapjax.train import program
from lapjax.train.program import HParams, TrainConfig, make_train
from toy_env import ToyParams, ToyReach


def _hp(env, B, lrs=None, taus=None):
    f = lambda v: jnp.full((B,), v, jnp.float32)  # noqa: E731
    upd = UpdateHParams(
        actor_lr=jnp.asarray(lrs if lrs is not None else [1e-3] * B, jnp.float32),
        critic_lr=f(1e-3), tau=jnp.asarray(taus if taus is not None else [0.005] * B, jnp.float32),
        gamma=f(0.95), critic_l1=f(0.0), critic_l2=f(0.0), actor_l2=f(0.0), target_noise=f(0.2),
        target_noise_clip=f(0.5), smooth_temporal=f(0.0), smooth_spatial=f(0.0), smooth_sigma=f(0.05))
    envp = jax.tree.map(lambda x: jnp.broadcast_to(x, (B,)), env.params)
    return HParams(update=upd, eps_start=f(1.0), eps_end=f(0.1), eps_decay_episodes=f(10.0),
                   noise_std=f(0.2), lr_final=f(1.0), noise_final=f(1.0),
                   gamma_gap_final=f(1.0), ou_theta=f(0.15), horizon=f(CFG.total_iters),
                   env=envp, her_ratio=f(0.0))


# One toy configuration for every toy test: one trace/compile of init, chunk and evaluate
# per batch size (1 and 3), shared through the module-scoped ``toy`` fixture.
NET = NetworkSpec(hidden=(64, 64), action_layer=0, batch_norm=False, init="lecun", td3=True,
                  policy_delay=2)
CFG = TrainConfig(network=DDPGSpec(NET, exploration="gaussian"), num_envs=16,
                  batch_size=128, buffer_size=20000,
                  replay="ring", updates_per_iter=2, warmup_steps=512, chunk_iters=50,
                  n_chunks=1)
EVAL_LEN = 40
LEARN_CHUNKS = 15  # 750 iterations: 12,000 env steps, 1,500 updates


class _Toy(NamedTuple):
    env: ToyReach
    init: Any
    chunk: Any
    evaluate: Any


@pytest.fixture(scope="module")
def toy():
    env = ToyReach(episode_length=40)
    tr = make_train(CFG, env)
    return _Toy(env, jax.jit(jax.vmap(tr.init)),
                jax.jit(jax.vmap(tr.chunk, in_axes=(0, 0, None))),
                jax.jit(jax.vmap(tr.evaluate, in_axes=(0, 0, None, None)), static_argnums=3))


def _slice(tree, i):
    return jax.tree.map(lambda x: x[i:i + 1], tree)


def _keys(seeds):
    return jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds))


def test_vmapped_batch_equals_separate_runs(toy):
    lrs, taus, seeds = [1e-3, 3e-4, 1e-3], [0.005, 0.05, 0.01], [0, 1, 2]
    hp = _hp(toy.env, 3, lrs, taus)
    keys = _keys(seeds)
    ts, out = toy.chunk(toy.init(keys, hp), hp, jnp.int32(0))
    for i in range(3):
        ts_i, out_i = toy.chunk(toy.init(keys[i:i + 1], _slice(hp, i)), _slice(hp, i),
                                jnp.int32(0))
        np.testing.assert_array_equal(out.done[i], out_i.done[0])
        np.testing.assert_allclose(out.ep_return[i], out_i.ep_return[0], rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(out.critic_loss[i], out_i.critic_loss[0], rtol=1e-4, atol=1e-6)
        for a, b in zip(jax.tree.leaves(ts.agent.actor), jax.tree.leaves(ts_i.agent.actor)):
            np.testing.assert_allclose(a[i], b[0], rtol=1e-4, atol=1e-6)
    # the settings really differ
    assert not np.allclose(out.critic_loss[0], out.critic_loss[1])
    assert np.asarray(out.done).any()  # episodes ended inside the compared chunk
    # warm-up: 512 env steps = 32 iterations without updates, then 2 per iteration
    warm_iters = CFG.warmup_steps // CFG.num_envs
    assert int(ts.updates[0]) == (CFG.chunk_iters - warm_iters + 1) * CFG.updates_per_iter


def test_lr_schedule_reaches_its_final_fraction(toy):
    """lr_final = 0.1: the last update of the run (iteration total_iters - 1) used
    0.1 x the learning rate; with lr_final = 1 the rate stays constant."""
    hp = _hp(toy.env, 2, lrs=[1e-3, 1e-3])
    hp = hp.replace(lr_final=jnp.asarray([1.0, 0.1], jnp.float32))
    ts, _ = toy.chunk(toy.init(_keys([0, 0]), hp), hp, jnp.int32(0))
    assert CFG.total_iters == CFG.chunk_iters  # the chunk is the whole run
    lr_c = np.asarray(ts.agent.critic_opt.hyperparams["learning_rate"])
    lr_a = np.asarray(ts.agent.actor_opt.hyperparams["learning_rate"])
    np.testing.assert_allclose(lr_c, [1e-3, 1e-4], rtol=1e-5)
    np.testing.assert_allclose(lr_a, [1e-3, 1e-4], rtol=1e-5)


def test_discount_schedule_equals_the_closed_form_discount():
    """gamma_gap_final = f: the updates of iteration i use the discount
    gamma + (1 - gamma)(1 - f) i / (H - 1), H the run's iterations.  Reference: the same
    update phase with that discount (float64 closed form) as a constant, f = 1; at f = 1
    the discount is gamma exactly (bit-identical to the constant run)."""
    env = ToyReach(episode_length=40)
    tr = make_train(CFG, env)
    phase, _ = program._updates(CFG, tr.agent, program._transition_replay(CFG, env))
    hp = jax.tree.map(lambda x: x[0], _hp(env, 1))
    ts = tr.init(jax.random.PRNGKey(3), hp)
    ts, _ = tr.chunk(ts, hp, jnp.int32(0))  # a buffer with rows, past the warm-up
    H = float(CFG.total_iters)
    run = jax.jit(phase)
    key, frozen = jax.random.PRNGKey(7), jnp.asarray(False)

    def critic(hp_, i):
        ts_i, _, _ = run(ts, hp_, jnp.int32(i), key, frozen)
        return jax.tree.leaves(ts_i.agent.critic)

    g0, f = 0.9, 0.2
    sched = hp.replace(update=hp.update.replace(gamma=jnp.float32(g0)),
                       gamma_gap_final=jnp.float32(f))
    for i in (0, 20, CFG.total_iters - 1):
        g_ref = g0 + (1 - g0) * (1 - f) * i / (H - 1)  # float64
        const = hp.replace(update=hp.update.replace(gamma=jnp.float32(g_ref)))
        for a, b in zip(critic(sched, i), critic(const, i)):
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)
    last = CFG.total_iters - 1
    assert abs(g0 + (1 - g0) * (1 - f) - 0.98) < 1e-12  # the schedule ends at 0.98
    # the discount matters in this update, so the comparison above can fail
    flat = hp.replace(update=hp.update.replace(gamma=jnp.float32(g0)))
    assert not all(np.allclose(a, b) for a, b in zip(critic(sched, last), critic(flat, last)))
    # f = 1: the constant discount, bit for bit, at any iteration
    for a, b in zip(critic(flat, last), critic(flat, 0)):
        np.testing.assert_array_equal(a, b)


def test_bootstrap_on_truncation_not_termination(toy):
    limit = 3
    for tol, expect_mask in ((0.0, 1.0), (10.0, 0.0)):  # never / always reach the goal
        hp = _hp(toy.env, 1)
        hp = hp.replace(env=hp.env.replace(tol=jnp.full((1,), tol, jnp.float32),
                                           max_steps=jnp.full((1,), limit, jnp.int32)))
        ts, out = toy.chunk(toy.init(_keys([0]), hp), hp, jnp.int32(0))
        n = CFG.chunk_iters * CFG.num_envs
        data = np.asarray(ts.buffer.data[0, :n])
        mask = data[:, -1]  # discount_mask is the last flattened field
        np.testing.assert_array_equal(mask, expect_mask)
        done = np.asarray(out.done[0])
        if tol == 0:
            assert done.sum() == (CFG.chunk_iters // limit) * CFG.num_envs
        else:
            assert done.all()


def test_learns_toy_reaching(toy):
    hp = _hp(toy.env, 1)
    ts = toy.init(_keys([0]), hp)
    keys = eval_keys(0, 1000)

    def score(ts):
        return summarize_eval(jax.tree.map(lambda x: x[0], toy.evaluate(ts.agent.actor, hp,
                                                                          keys, EVAL_LEN)))

    before = score(ts)
    for c in range(LEARN_CHUNKS):
        ts, _ = toy.chunk(ts, hp, jnp.int32(c * CFG.chunk_iters))
    after = score(ts)
    assert before["success_rate"] < 0.3
    assert after["success_rate"] > 0.9
    assert 1.0 <= after["median_ratio_to_min"] < 2.0


def test_laparoscope_env_chunk_and_eval_smoke():
    """The real env: task pool resets, eval reports the kinematic minimum.

    Uses the suite's shared tiny setting and its cached program (one compile for all
    real-env tests), called directly: init, one chunk, evaluate."""
    from tiny_run import tiny_settings

    settings = tiny_settings()
    env, cfg, prog = program.program_for(settings)
    assert cfg.task_pool == 8 and cfg.num_envs == 4
    runs = program.run_table(settings, [{}])
    B = len(runs)
    hp = program.build_hparams(settings, env, runs)
    ts = prog.init(jax.vmap(jax.random.PRNGKey)(jnp.arange(B)), hp)
    ts, out = prog.chunk(ts, hp, jnp.int32(0))
    assert np.isfinite(np.asarray(out.critic_loss)).all()
    assert np.asarray(out.critic_loss).any()  # past warm-up: real updates happened
    assert int(ts.env_steps[0]) == cfg.chunk_iters * cfg.num_envs
    ep_len = settings["episode_length"]
    ev = prog.evaluate(ts.agent.actor, hp, eval_keys(0, settings["eval_n"]), ep_len)
    ms = np.asarray(ev.min_steps)
    assert ms.shape == (B, settings["eval_n"]) and np.all(ms >= 1) and np.all(np.isfinite(ms))
    assert np.all(np.asarray(ev.steps) <= ep_len)
