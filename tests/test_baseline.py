"""The IK baseline completes every feasible random episode, at the kinematic lower bound."""

import jax
import jax.numpy as jnp
import numpy as np

from lapjax.model.baseline import evaluate_ik, ik_action, rollout
from lapjax.env.laparoscope import LaparoscopeEnv, task_from_points


def test_ik_baseline_completes_1000_random_episodes_under_default_limits():
    env = LaparoscopeEnv()  # task defaults (docs/MODEL.md §6): 5 mm, 0.05 rad/step, 600 steps, q0 in [-pi, pi]^3
    st = evaluate_ik(env, env.params, jax.random.PRNGKey(2026), 1000)
    feasible = np.asarray(st.feasible)
    assert feasible.all()
    assert np.asarray(st.success).all()
    n, lower = np.asarray(st.steps_to_target), np.asarray(st.min_steps)
    # completion needs the pose within 5 mm: never later than the exact pose, and the
    # exact-pose bound is at most ceil(pi / 0.05) = 63 steps
    assert np.all(n <= lower) and np.all(lower <= 63) and np.all(n >= 1)
    # paper reward: n - 1 intermediate penalties in [-1, 0], then +10 on completion
    ret = np.asarray(st.episode_return)
    assert np.all(ret <= 10.0 + 1e-5) and np.all(ret >= 10.0 - (n - 1) - 1e-4)


def test_ik_action_moves_each_joint_by_at_most_one_step_toward_the_nearer_branch():
    env = LaparoscopeEnv()
    task = task_from_points((0.22, 0.22, 0.15), (0.23, -0.02), (0.10, 0.0, 0.15), (0.02, 0.03, 0.05))
    goal = np.asarray(task.q_target[1], np.float64)
    q0 = goal + np.array([0.12, -0.02, 0.5])
    s = env.task_state(env.params, task, jnp.asarray(q0, jnp.float32))
    a = np.asarray(ik_action(env.params, s))
    np.testing.assert_allclose(a, [-1.0, 0.4, -1.0], atol=1e-4)
    stats, states = rollout(env, env.params, s, ik_action, 12, keep_states=True)
    # exact pose after ceil(0.5 / 0.05) = 10 steps (float64 count), completion no later
    assert int(stats.min_steps) == 10 and bool(stats.success) and int(stats.steps_to_target) <= 10
    q10 = np.asarray(states.pipeline_state.q[9], np.float64)
    assert np.max(np.abs(np.angle(np.exp(1j * (q10 - goal))))) < 1e-5


def test_no_policy_beats_the_strict_lower_bound():
    """lower_bound_steps bounds completion (5 mm) for the IK controller and for any policy."""
    env = LaparoscopeEnv()
    st = evaluate_ik(env, env.params, jax.random.PRNGKey(7), 300)
    n, bound, exact = (np.asarray(x) for x in (st.steps_to_target, st.lower_bound_steps, st.min_steps))
    assert np.all(np.asarray(st.success))
    assert np.all(bound <= n) and np.all(bound <= exact)
    assert np.median(bound) >= 5  # not vacuous

    # a greedy random-search policy: from 64 random joint moves, take the one closest to the goal
    def greedy(params, s, key):
        cand = jax.random.uniform(key, (64, 3), minval=-1.0, maxval=1.0)
        nxt = jax.vmap(lambda a: env.step_fn(params, s, a))(cand)
        cost = nxt.metrics["distance_fixed_point"] + nxt.metrics["distance_tip"]
        return cand[jnp.argmin(cost)]

    @jax.jit
    def run(key):
        s0 = env.reset_fn(env.params, key)

        def body(c, k):
            s, first = c
            s2 = env.step_fn(env.params, s, greedy(env.params, s, k))
            first = jnp.where((first == 0) & (s2.info["success"] > 0), s2.info["t"], first)
            return (s2, first), None

        (_, first), _ = jax.lax.scan(body, (s0, jnp.float32(0)), jax.random.split(key, 120))
        return first, s0.info["lower_bound_steps"]

    first, lb = jax.vmap(run)(jax.random.split(jax.random.PRNGKey(8), 64))
    first, lb = np.asarray(first), np.asarray(lb)
    done = first > 0
    assert done.sum() >= 8  # the greedy policy completes some episodes
    assert np.all(first[done] >= lb[done])
