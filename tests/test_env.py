"""LaparoscopeEnv: batched == unbatched, flags on constructed trajectories, brax wrappers/trainer."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax import envs as brax_envs

from lapjax.model.abdomen import wall_value
from lapjax.env.laparoscope import EnvParams, LaparoscopeEnv, task_from_points
from lapjax.errors import InputError

LINKS = (0.22, 0.22, 0.15)
STEP = 0.05

@pytest.fixture(scope="module")
def env():
    return LaparoscopeEnv(n_azimuth=180)

@pytest.fixture(scope="module")
def batch(env):
    keys = jax.random.split(jax.random.PRNGKey(3), 8)
    return jax.jit(jax.vmap(env.reset))(keys)

def _constructed(env, params, offset_steps=3):
    """Goal pose (branch 0) with joint 1 rotated back by ``offset_steps`` steps."""
    task = task_from_points(LINKS, (0.23, -0.02), (0.10, 0.0, 0.15), (0.02, 0.03, 0.05))
    assert bool(task.feasible)
    q0 = task.q_target[0] - jnp.array([offset_steps * STEP, 0.0, 0.0])
    return env.task_state(params, task, q0)

def test_reset_is_a_feasible_planned_task(env, batch):
    p = env.params.planner
    task = batch.pipeline_state.task
    assert np.all(np.asarray(batch.info["task_feasible"]) == 1.0)
    lesion = np.asarray(task.lesion3)
    assert np.all(lesion >= np.asarray(env.params.lesion_low) - 1e-7)
    assert np.all(lesion <= np.asarray(env.params.lesion_high) + 1e-7)
    # incision on the wall, base as planned, L is the projected distance
    from lapjax.model.abdomen import solve_c_p
    c_p = float(solve_c_p(p.a_p, p.b_p, p.h, p.gas_volume))
    np.testing.assert_allclose(np.asarray(wall_value(p.a_p, p.b_p, c_p, task.incision3)), 1.0, atol=1e-4)
    np.testing.assert_allclose(np.asarray(task.base), np.tile(np.asarray(p.base_xy), (8, 1)), atol=1e-7)
    np.testing.assert_allclose(np.asarray(task.scope_length),
                               np.linalg.norm(np.asarray(task.incision3)[:, :2] - lesion[:, :2], axis=1), atol=1e-6)
    q = np.asarray(batch.pipeline_state.q)
    assert np.all(np.abs(q) <= np.pi + 1e-6) and np.all(np.isfinite(np.asarray(batch.obs)))
    assert batch.obs.shape == (8, 20) and env.observation_size == 20 and env.action_size == 3

def test_infeasible_draws_are_redrawn_and_flagged_vmapped_over_params():
    """One program, vmapped over two lesion boxes (EnvParams is a pytree)."""
    # box 0: half lies outside the abdomen (x > a_p = 0.155): those draws are redrawn;
    # box 1: entirely outside: bounded tries, flag 0, finite placeholders
    boxes = [EnvParams.create(lesion_low=(0.0, -0.05, 0.0), lesion_high=(0.3, 0.05, 0.05)),
             EnvParams.create(lesion_low=(0.2, 0.2, 0.0), lesion_high=(0.3, 0.3, 0.05))]
    params = jax.tree.map(lambda *x: jnp.stack(x), *boxes)
    env = LaparoscopeEnv(n_azimuth=180, max_lesion_tries=8)
    keys = jax.random.split(jax.random.PRNGKey(0), 8)
    s = jax.jit(jax.vmap(jax.vmap(env.reset_fn, (None, 0)), (0, None)))(params, keys)
    feasible = np.asarray(s.info["task_feasible"])
    assert np.all(feasible[0] == 1.0) and np.all(feasible[1] == 0.0)
    assert np.all(np.asarray(s.pipeline_state.task.lesion3)[0, :, 0] < 0.155)
    assert np.all(np.isfinite(np.asarray(s.obs)))

def test_step_under_jit_vmap_equals_unbatched(env, batch):
    actions = jax.random.uniform(jax.random.PRNGKey(1), (8, 3), minval=-1.5, maxval=1.5)
    batched = jax.jit(jax.vmap(env.step))(batch, actions)
    for i in range(8):
        s_i = jax.tree.map(lambda x: x[i], batch)
        one = env.step(s_i, actions[i])  # not jitted, not vmapped
        for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(jax.tree.map(lambda x: x[i], batched))):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    # the step moved every joint by clip(a) * 0.05 (float64 reference)
    dq = np.angle(np.exp(1j * (np.asarray(batched.pipeline_state.q, np.float64)
                               - np.asarray(batch.pipeline_state.q, np.float64))))
    np.testing.assert_allclose(dq, np.clip(np.asarray(actions), -1, 1) * STEP, atol=1e-5)

def test_action_cost_is_mean_square_of_the_clipped_action(env, batch):
    """reward(action_cost = c) = reward(0) - c * mean(clip(a, -1, 1)^2), nothing else moves."""
    actions = jax.random.uniform(jax.random.PRNGKey(5), (8, 3), minval=-1.5, maxval=1.5)
    step = jax.jit(jax.vmap(env.step_fn, in_axes=(None, 0, 0)))
    base = step(env.params, batch, actions)
    costly = step(env.params.replace(action_cost=jnp.float32(0.3)), batch, actions)
    a = np.clip(np.asarray(actions, np.float64), -1, 1)
    np.testing.assert_allclose(np.asarray(costly.reward),
                               np.asarray(base.reward) - 0.3 * np.mean(a * a, axis=1), atol=1e-6)
    np.testing.assert_array_equal(costly.obs, base.obs)
    np.testing.assert_array_equal(costly.done, base.done)


def test_completion_on_constructed_trajectory():
    env = LaparoscopeEnv()
    s = _constructed(env, env.params)
    assert float(s.info["min_steps"]) == 3.0
    step = jax.jit(env.step)
    flags = []
    for _ in range(3):
        s = step(s, jnp.array([1.0, 0.0, 0.0]))
        flags.append((float(s.done), float(s.info["success"]), float(s.info["truncation"]), float(s.reward)))
    assert [f[:3] for f in flags] == [(0, 0, 0), (0, 0, 0), (1, 1, 0)]
    assert flags[0][3] < 0 and flags[1][3] < 0 and flags[2][3] == pytest.approx(10.0)
    assert float(s.info["t"]) == 3.0 and float(s.metrics["distance_fixed_point"]) < 1e-4
    np.testing.assert_array_equal(np.asarray(s.info["terminal_obs"]), np.asarray(s.obs))

def test_hold_length_and_tutorial_reward():
    p = EnvParams.create(hold_steps=3)
    env = LaparoscopeEnv(reward="tutorial", params=p)
    s = _constructed(env, p, offset_steps=1)
    step = jax.jit(env.step)
    s = step(s, jnp.array([1.0, 0.0, 0.0]))  # arrives on target: hold 1
    out = []
    for _ in range(2):
        s = step(s, jnp.zeros(3))  # stays: hold 2, 3
        out.append((float(s.done), float(s.reward)))
    d = (float(s.metrics["distance_fixed_point"]) + float(s.metrics["distance_tip"])) / float(
        s.pipeline_state.task.distance_norm)
    assert out[0] == (0.0, pytest.approx(1.0 - d, abs=1e-6))
    assert out[1] == (1.0, pytest.approx(11.0 - d, abs=1e-6))

def test_truncation_on_constructed_trajectory():
    env = LaparoscopeEnv(episode_length=5)
    s = _constructed(env, env.params, offset_steps=10)
    step = jax.jit(env.step)
    done = []
    for _ in range(5):
        s = step(s, jnp.zeros(3))
        done.append(float(s.done))
    assert done == [0, 0, 0, 0, 1]
    assert float(s.info["truncation"]) == 1.0 and float(s.info["success"]) == 0.0
    # completing on the last allowed step is termination, not truncation
    s = _constructed(env, env.params, offset_steps=5)
    for _ in range(5):
        s = step(s, jnp.array([1.0, 0.0, 0.0]))
    assert float(s.done) == 1.0 and float(s.info["success"]) == 1.0 and float(s.info["truncation"]) == 0.0

def test_nan_action_never_nan(env, batch):
    s = jax.jit(jax.vmap(env.step))(batch, jnp.full((8, 3), jnp.nan))
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(s))

def test_bad_constructor_input():
    with pytest.raises(InputError, match="descriptor"):
        LaparoscopeEnv(descriptor="pixels")
    with pytest.raises(InputError, match="episode_length"):
        LaparoscopeEnv(episode_length=0)

@pytest.mark.parametrize("own_limit", [False, True], ids=["registry", "env-owns-600"])
def test_brax_registry_and_training_wrap(own_limit):
    # an env that keeps its own 600-step limit must not shift brax's step counter
    if own_limit:
        env = LaparoscopeEnv(episode_length=600, n_azimuth=180)
    else:
        env = brax_envs.get_environment("laparoscope", n_azimuth=180)
        assert isinstance(env, LaparoscopeEnv) and env.episode_length is None
    wrapped = brax_envs.training.wrap(env, episode_length=7)
    keys = jax.random.split(jax.random.PRNGKey(0), 4)

    @jax.jit
    def run(keys):
        s0 = wrapped.reset(keys)

        def body(s, _):
            s = wrapped.step(s, jnp.zeros((4, 3)))
            return s, (s.done, s.info["truncation"], s.obs)

        return s0, jax.lax.scan(body, s0, None, length=16)[1]

    s0, (done, trunc, obs) = run(keys)
    done, trunc = np.asarray(done), np.asarray(trunc)
    assert np.all(done[6] == 1) and np.all(trunc[6] == 1) and np.all(done[:6] == 0)
    assert np.all(done[13] == 1) and np.all(done[7:13] == 0)
    # auto-reset put the first observation back after the truncated step
    np.testing.assert_allclose(np.asarray(obs[6]), np.asarray(s0.obs), atol=1e-6)
    # brax.envs.create builds the same wrapper stack around this env
    created = brax_envs.create("laparoscope", episode_length=7, batch_size=2, n_azimuth=180)
    assert isinstance(created.unwrapped, LaparoscopeEnv) and created.unwrapped.episode_length is None

def test_brax_ppo_trains_a_few_hundred_steps():
    from brax.training.agents.ppo import train as ppo

    env = brax_envs.get_environment("laparoscope", n_azimuth=90)
    metrics = []
    make_inference_fn, params, _ = ppo.train(
        environment=env, num_timesteps=640, episode_length=20, num_envs=8, batch_size=8,
        unroll_length=5, num_minibatches=1, num_updates_per_batch=1, num_evals=2,
        num_eval_envs=4, learning_rate=3e-4, seed=0, progress_fn=lambda step, m: metrics.append((step, m)),
    )
    assert metrics and metrics[-1][0] >= 640
    assert np.isfinite(float(metrics[-1][1]["eval/episode_reward"]))
