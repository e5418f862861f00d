"""``train_episode_length``: training truncates its episodes earlier than the evaluation
horizon, and evaluation still runs ``episode_length`` steps -- checked against the env's own
step counter and against an evaluation built directly on a 600-step env."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lapjax.train import presets, settings
from lapjax.env.laparoscope import LaparoscopeEnv
from lapjax.errors import InputError
from lapjax.train.evaluation import eval_keys, evaluate_policy
from lapjax.train.program import build_hparams, program_for, run_keys

from tiny_run import tiny_settings

TRAIN_LEN = 12


@pytest.fixture(scope="module")
def trained():
    s = tiny_settings(train_episode_length=TRAIN_LEN, seeds=1, total_steps=240,
                      chunk_steps=240)
    settings.validate(s)
    env, cfg, prog = program_for(s)
    runs = [{"seed": 0}]
    hp = jax.tree.map(lambda x: x[0], build_hparams(s, env, runs))
    key = run_keys(runs)[0]
    tr = prog.trainer
    state = jax.jit(tr.init)(key, hp)
    state, out = jax.jit(tr.chunk)(state, hp, jnp.int32(0))
    return s, env, tr, hp, state, out


def test_training_episodes_end_at_the_training_limit(trained):
    s, env, tr, hp, state, out = trained
    assert env.episode_length == TRAIN_LEN
    done = np.asarray(out.done)
    steps = np.asarray(out.ep_steps)[done]
    succ = np.asarray(out.success)[done]
    iters = done.shape[0]
    # 60 iterations x 4 envs, every episode at most 12 steps: >= 4 * (60 // 12) ends
    assert done.sum() >= 4 * (iters // TRAIN_LEN)
    assert steps.max() <= TRAIN_LEN
    np.testing.assert_array_equal(steps[~succ], TRAIN_LEN)  # a failure is truncated at 12
    # each env's episodes tile its iterations: the ends of env e are 12 steps apart unless
    # it succeeded earlier, so the episode lengths sum to the step of its last end
    for e in range(done.shape[1]):
        ends = np.flatnonzero(done[:, e])
        np.testing.assert_array_equal(np.asarray(out.ep_steps)[ends, e],
                                      np.diff(np.concatenate([[-1], ends])))


def test_metrics_rows_count_a_failure_at_the_training_limit(trained):
    """metrics.csv's ``steps_to_target`` of a failed training episode is the training
    step limit (``train_episode_length``), not the evaluation horizon."""
    from lapjax.runs.driver import episode_rows

    s, env, tr, hp, state, out = trained
    batched = jax.tree.map(lambda x: None if x is None else np.asarray(x)[None], out)
    rows = episode_rows(batched, [{"run": 0, "seed": 0}], 0, s["num_envs"], [0])
    failed = [r[5] for r in rows if r[6] == 0]
    assert failed and set(failed) == {TRAIN_LEN} != {s["episode_length"]}


def test_evaluation_runs_the_full_horizon(trained):
    """The program's evaluation of the trained actor equals evaluate_policy on a separate
    600-step LaparoscopeEnv; the 12-step env would cut every episode at 12."""
    s, env, tr, hp, state, out = trained
    keys = eval_keys(0, 16)
    actor = state.agent.actor
    got = jax.jit(tr.evaluate, static_argnums=3)(actor, hp, keys, 600)
    ref_env = LaparoscopeEnv(descriptor=s["descriptor"], reward=s["reward"], episode_length=600)
    act = lambda st: tr.agent.policy(actor, st.obs)  # noqa: E731
    ref = jax.jit(lambda k: evaluate_policy(ref_env, hp.env, act, k, 600))(keys)
    for f in ("success", "steps", "min_steps"):
        np.testing.assert_array_equal(np.asarray(getattr(got, f)), np.asarray(getattr(ref, f)))
    # returns: the same steps summed in another compiled program (float32 rounding)
    np.testing.assert_allclose(got.total_reward, ref.total_reward, rtol=1e-5)
    assert int(np.max(np.asarray(got.steps))) > TRAIN_LEN  # an untrained actor fails some
    short = jax.jit(lambda k: evaluate_policy(env, hp.env, act, k, 600))(keys)
    assert int(np.max(np.asarray(short.steps))) == TRAIN_LEN


def test_train_episode_length_is_checked():
    with pytest.raises(InputError, match=r"train_episode_length: got 700, allowed 0 .*"
                                         r"1 \.\. episode_length \(600\)"):
        settings.validate(presets.apply_overrides(presets.preset("fast"),
                                                 {"train_episode_length": 700}))
    with pytest.raises(InputError, match=r"n_step: got 8, allowed 1 \.\. train_episode_length \(5\)"):
        settings.validate(presets.apply_overrides(presets.preset("efficient"),
                                                 {"train_episode_length": 5, "n_step": 8}))
    ok = presets.apply_overrides(presets.preset("efficient"), {"train_episode_length": 100,
                                                               "buffer_size": 3216})
    settings.validate(ok)  # (2 * 100 + 1) * 16 = 3216: the training length sizes the buffer
