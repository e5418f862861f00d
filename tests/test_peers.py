"""lapjax.bench.peers: the fresh-lesion auto-reset wrapper and brax's SAC/PPO on lapjax.

Compilation dominates (the env's reset runs the planner, which XLA compiles into every
program that resets): the wrapper tests share one jitted rollout (both wrappers in one
program), and the trainer runs use tiny budgets, ``min_replay_size=0`` (SAC: no prefill
program) and JAX's ``disable_most_optimizations`` (restored afterwards).
"""

from __future__ import annotations

import contextlib
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.wrappers import training as brax_training

from lapjax.bench.peers import KEY_INFO, FreshLesionAutoReset, train_peer, wrap_fresh
from lapjax.env.laparoscope import LaparoscopeEnv

L = 4  # episode_length of the wrapper tests
N = 2  # envs
T = 2 * L + 1  # steps: two truncations, then the first step of the third episode


@contextlib.contextmanager
def _fast_compile():
    """Cheaper XLA compiles (slower code): these tests are compile-bound."""
    old = jax.config.read("jax_disable_most_optimizations")
    jax.config.update("jax_disable_most_optimizations", True)
    try:
        yield
    finally:
        jax.config.update("jax_disable_most_optimizations", old)


@pytest.fixture
def fast_compile():
    with _fast_compile():
        yield


@pytest.fixture(scope="module")
def rollout():
    """Zero actions for T steps under wrap_fresh and brax's wrap (one program)."""
    env = LaparoscopeEnv(descriptor="fine", reward="paper", episode_length=None)
    fresh, brax = wrap_fresh(env, L), brax_training.wrap(env, L)

    def run(keys):
        def roll(w):
            s0 = w.reset(keys)

            def f(s, _):
                s = w.step(s, jnp.zeros((N, 3)))
                return s, (s.pipeline_state.task.lesion3, s.info["steps"],
                           s.info["truncation"], s.done, s.info["min_steps"])

            s1, ys = jax.lax.scan(f, s0, None, length=T)
            return s0, ys, s1

        return roll(fresh), roll(brax)

    # zero actions never complete the task from a random start in L steps
    keys = jax.random.split(jax.random.PRNGKey(3), N)
    with _fast_compile():
        return jax.tree.map(np.asarray, jax.jit(run)(keys))


def test_fresh_reset_draws_new_lesions_brax_repeats_the_first(rollout):
    (s0f, (lesf, _, _, donef, msf), _), (s0b, (lesb, _, _, doneb, msb), _) = rollout
    assert donef[L - 1].all() and doneb[L - 1].all()  # forced done: the step limit
    first = s0f.pipeline_state.task.lesion3
    np.testing.assert_array_equal(first, s0b.pipeline_state.task.lesion3)  # same reset
    # brax's AutoResetWrapper: every episode of a slot is the first one's lesion
    for t in range(T):
        np.testing.assert_array_equal(lesb[t], first)
    # FreshLesionAutoReset: the same slot gets a new lesion at every reset
    np.testing.assert_array_equal(lesf[L - 2], first)  # unchanged before the done step
    ep2, ep3 = lesf[L - 1], lesf[2 * L - 1]  # the done step already carries the new one
    assert (np.abs(ep2 - first).max(axis=-1) > 1e-4).all()
    assert (np.abs(ep3 - ep2).max(axis=-1) > 1e-4).all()
    assert (np.abs(ep2[0] - ep2[1]).max() > 1e-4)  # slots differ from each other too
    # the new episode's per-episode info (kinematic minimum) follows its lesion
    np.testing.assert_array_equal(msb[L], s0b.info["min_steps"])
    assert not np.array_equal(msf[L], s0f.info["min_steps"])


def test_episode_bookkeeping_matches_brax(rollout):
    (s0f, (_, stepsf, truncf, donef, _), _), (_, (_, stepsb, truncb, doneb, _), _) = rollout
    # exactly brax's EpisodeWrapper/AutoReset bookkeeping: steps 1..L, truncation and
    # done on step L, then the counter restarts (0 at the next step's start, so 1 after)
    want_steps = np.array([1, 2, 3, 4, 1, 2, 3, 4, 1], np.float32)[:, None] * np.ones(N)
    want_trunc = (want_steps == L).astype(np.float32)
    for steps, trunc, done in ((stepsf, truncf, donef), (stepsb, truncb, doneb)):
        np.testing.assert_array_equal(steps, want_steps)
        np.testing.assert_array_equal(trunc, want_trunc)
        np.testing.assert_array_equal(done, want_trunc)
    # the carried key: present at reset, one per env, distinct
    k = s0f.info[KEY_INFO]
    assert k.shape == (N, 2) and not np.array_equal(k[0], k[1])


def test_wrapper_keeps_state_structure(rollout):
    (s0, _, s1), _ = rollout
    assert jax.tree.structure(s0) == jax.tree.structure(s1)
    assert jax.tree.map(lambda a: (a.shape, a.dtype), s0) == \
        jax.tree.map(lambda a: (a.shape, a.dtype), s1)
    assert set(s0.metrics) == set(s1.metrics)
    assert {"steps", "truncation", "episode_done", "episode_metrics", KEY_INFO} <= set(s0.info)
    assert "first_pipeline_state" not in s0.info
    env = LaparoscopeEnv(descriptor="fine", reward="paper", episode_length=None)
    assert isinstance(wrap_fresh(env, L), FreshLesionAutoReset)


def _check_run(res, method, total, n_rows):
    assert res["method"] == method
    curve = res["curve"]
    assert len(curve) == n_rows and curve[0]["env_steps"] == 0 and curve[0]["updates"] == 0
    assert curve[-1]["env_steps"] >= total and curve[-1]["updates"] > 0
    for row in curve:
        assert row["n"] == 8
        assert math.isfinite(row["success_rate"]) and 0.0 <= row["success_rate"] <= 1.0
        assert math.isfinite(row["mean_total_reward"])
    assert res["params_count"] > 0 and res["params_count_total"] > res["params_count"]
    assert res["wall_s"] >= res["compile_s"] > 0 and res["eval_s"] >= 0


def test_train_peer_sac_tiny(fast_compile):
    # 2048 env steps: 32 training steps of 64 envs x 2 updates, one per epoch (an epoch
    # scan of trip count 1 compiles cheaply), evaluated on 8 lesions after each
    hp = dict(num_envs=64, batch_size=32, grad_updates_per_step=2, min_replay_size=0,
              hidden=(32, 32))
    res = train_peer("sac", seed=0, total_steps=2048, eval_every=64, lesion_seed=0,
                     eval_n=8, episode_length=20, hparams=hp)
    _check_run(res, "sac", 2048, 33)
    assert [r["env_steps"] for r in res["curve"]] == list(range(0, 2049, 64))
    assert [r["updates"] for r in res["curve"]] == list(range(0, 65, 2))


def test_train_peer_ppo_tiny(fast_compile):
    # 2560 env steps: one PPO iteration of 128 envs x 20 steps (batch 64 x 2 minibatches
    # = one unroll), 2 x 2 updates; one epoch (brax compiles its PPO epoch again on the
    # second call, whatever the wrapper, so more epochs would double the compile time)
    hp = dict(num_envs=128, batch_size=64, num_minibatches=2, unroll_length=20,
              num_updates_per_batch=2, hidden=(32, 32))
    res = train_peer("ppo", seed=0, total_steps=2560, eval_every=2560, lesion_seed=0,
                     eval_n=8, episode_length=20, hparams=hp)
    _check_run(res, "ppo", 2560, 2)
    assert [r["env_steps"] for r in res["curve"]] == [0, 2560]
    assert [r["updates"] for r in res["curve"]] == [0, 4]


def test_train_peer_rejects_bad_input():
    from lapjax.errors import InputError

    with pytest.raises(InputError):
        train_peer("ddpg", seed=0, total_steps=10, eval_every=10, lesion_seed=0, eval_n=1)
    with pytest.raises(InputError):
        train_peer("sac", seed=0, total_steps=10, eval_every=10, lesion_seed=0, eval_n=1,
                   hparams={"seed": 3})


def test_train_peer_trains_and_evaluates_with_the_action_cost(monkeypatch):
    """``action_cost`` reaches the env brax trains on (its reward pays -cost * mean(a^2))
    and the one lapjax evaluates on; a negative cost is refused in one line."""
    import jax.numpy as jnp

    from lapjax.bench import peers
    from lapjax.errors import InputError

    seen = {}

    class Stop(Exception):
        pass

    def capture(module, evaluator_cls, train_kw, kw):
        seen["env"] = kw["environment"]
        raise Stop

    monkeypatch.setattr(peers, "_run_patched", capture)
    with pytest.raises(Stop):
        peers.train_peer("sac", seed=0, total_steps=1000, eval_every=1000, lesion_seed=0,
                         eval_n=4, reward="log", action_cost=0.05, hparams={"hidden": (8,)})
    env = seen["env"]
    assert env.reward_name == "log" and float(env.params.action_cost) == pytest.approx(0.05)
    # the reward difference of the same step with and without the cost: -0.05 * mean(a^2)
    import jax

    s0 = env.reset(jax.random.PRNGKey(3))
    a = jnp.array([0.5, -1.0, 0.25])
    free = type(env)(descriptor="fine", reward="log", episode_length=None)
    r_cost = float(env.step(s0, a).reward)
    r_free = float(free.step(s0, a).reward)
    assert r_cost - r_free == pytest.approx(-0.05 * float(jnp.mean(a * a)), abs=1e-6)
    with pytest.raises(InputError, match="action_cost"):
        peers.train_peer("sac", seed=0, total_steps=1000, eval_every=1000, lesion_seed=0,
                         eval_n=4, action_cost=-1.0)
