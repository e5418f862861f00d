"""Gymnasium adapter: the same transitions as the jax env, the registered ids pass
gymnasium's checker with no warning, bounded observation spaces that sampled states stay
in, the vector env equals N single envs, and the goal env's ``compute_reward`` is the
env's own reward for its own and for substituted goals.

Every env here shares one set of static choices (``KW``), so each jitted program (single
reset / step, the vmapped ones, the reward replay) is compiled once for the file.
"""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

gym = pytest.importorskip("gymnasium")

import lapjax  # noqa: E402,F401  (registers the gymnasium ids)
from lapjax.env.gym_adapter import (  # noqa: E402
    LaparoscopeGoalEnv,
    LaparoscopeGymEnv,
    LaparoscopeVectorEnv,
)

KW = {"descriptor": "fine", "reward": "paper", "episode_length": 8, "n_azimuth": 180}
N_VEC = 64  # one vmapped program for the vector and the bounds tests


def test_gym_env_matches_jax_env_and_flags_truncation():
    genv = LaparoscopeGymEnv(**KW)
    obs, info = genv.reset(seed=5)
    assert genv.observation_space.contains(obs) and info["task_feasible"] == 1.0
    # same first observation as the (jitted) jax env with the same key stream
    _, sub = jax.random.split(jax.random.PRNGKey(5))
    ref = jax.jit(genv.env.reset_fn)(genv.params, sub)
    np.testing.assert_allclose(obs, np.asarray(ref.obs), atol=1e-6)
    a = np.array([0.3, -1.0, 0.5], np.float32)
    ref = jax.jit(genv.env.step_fn)(genv.params, ref, a)
    obs, r, term, trunc, info = genv.step(a)
    np.testing.assert_allclose(obs, np.asarray(ref.obs), atol=1e-5)
    assert r == pytest.approx(float(ref.reward), abs=1e-6)
    out = [genv.step(np.zeros(3, np.float32))[2:4] for _ in range(7)]
    assert out == [(False, False)] * 6 + [(False, True)]
    assert genv.render() is None


def _no_warnings(fn):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = fn()
    assert [str(w.message) for w in caught] == []
    return out


@pytest.mark.parametrize("env_id", ["lapjax/Laparoscope-v0", "lapjax/LaparoscopeGoal-v0"])
def test_registered_env_passes_the_checker_with_no_warning(env_id):
    from gymnasium.utils.env_checker import check_env

    def run():
        env = gym.make(env_id, render_mode="rgb_array", **KW)  # with the passive checker
        env.reset(seed=0)
        env.step(env.action_space.sample())
        frame = env.render()
        assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
        check_env(env.unwrapped)  # render check included: the spec makes rgb_array envs
        env.close()

    _no_warnings(run)


def test_registration_needs_no_gymnasium_at_import():
    import subprocess
    import sys

    code = ("import sys, lapjax; assert 'gymnasium' not in sys.modules and 'jax' not in "
            "sys.modules; import gymnasium; assert 'lapjax/Laparoscope-v0' in gymnasium.registry "
            "and 'lapjax/LaparoscopeGoal-v0' in gymnasium.registry; assert 'jax' not in "
            "sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_sampled_states_stay_inside_every_descriptors_bounds():
    """Random tasks (the env's own lesion draws and plans) and random joints, then random
    steps: every feature of every descriptor, and of the goal env's observation, inside
    its box -- and the boxes are finite."""
    from lapjax.env import descriptors
    from lapjax.env.gym_adapter import _core
    from lapjax.env.task import measure

    venv = LaparoscopeVectorEnv(num_envs=N_VEC, **KW)
    rng = np.random.default_rng(0)
    mechs = []
    for seed in range(0, 8 * N_VEC, N_VEC):  # 512 tasks
        venv.reset(seed=seed)
        mechs.append(venv._state.pipeline_state)
        for _ in range(2):
            venv.step(rng.uniform(-1, 1, (N_VEC, 3)).astype(np.float32))
            mechs.append(venv._state.pipeline_state)
    cat = lambda ms: jax.tree.map(lambda *x: jnp.concatenate(x), *ms)  # noqa: E731
    tasks = cat(mechs[::3])
    q = jnp.asarray(rng.uniform(-np.pi, np.pi, (8, 8 * N_VEC, 3)), jnp.float32)
    mech = cat(mechs + [tasks.replace(q=qi) for qi in q])  # + 4096 random poses of the tasks
    params = venv.params
    for name in descriptors.names():
        d = descriptors.get(name)
        obs = np.asarray(jax.jit(jax.vmap(lambda m: d.fn(m, measure(
            m, params.tol_fixed_point, params.tol_tip))))(mech))
        low, high = descriptors.bounds(name, params)
        assert np.isfinite(low).all() and np.isfinite(high).all()
        bad = ~((obs >= low) & (obs <= high)).all(0)
        assert not bad.any(), (name, np.flatnonzero(bad), obs.min(0), obs.max(0))
    goal_space = LaparoscopeGoalEnv(**KW).observation_space
    obs, achieved, desired, _ = (np.asarray(x) for x in
                                 jax.jit(jax.vmap(_core(None, KW).goal()[0]))(mech))
    for key, x in (("observation", obs), ("achieved_goal", achieved), ("desired_goal", desired)):
        box = goal_space[key]
        assert ((x >= box.low) & (x <= box.high)).all(), key


def test_vector_env_matches_single_envs_with_the_same_keys():
    n = N_VEC
    venv = _no_warnings(lambda: gym.make_vec("lapjax/Laparoscope-v0", num_envs=n,
                                             vectorization_mode="vector_entry_point", **KW))
    assert isinstance(venv.unwrapped, LaparoscopeVectorEnv)
    singles = [LaparoscopeGymEnv(**KW) for _ in range(n)]
    vobs, _ = venv.reset(seed=7)
    np.testing.assert_allclose(vobs, [e.reset(seed=7 + i)[0] for i, e in enumerate(singles)],
                               atol=1e-5)
    rng = np.random.default_rng(3)
    needs = [False] * n
    resets = 0
    for _ in range(20):  # 8-step episodes: every env auto-resets at least twice
        a = rng.uniform(-1, 1, (n, 3)).astype(np.float32)
        vo, vr, vterm, vtrunc, vinfo = venv.step(a)
        assert venv.observation_space.contains(vo)
        for i, e in enumerate(singles):
            if needs[i]:
                o, _ = e.reset()
                r, term, trunc = 0.0, False, False
                resets += 1
            else:
                o, r, term, trunc, _ = e.step(a[i])
            np.testing.assert_allclose(vo[i], o, atol=1e-5)
            assert vr[i] == pytest.approx(r, abs=1e-5)
            assert (bool(vterm[i]), bool(vtrunc[i])) == (term, trunc)
            needs[i] = term or trunc
    assert resets >= 2 * n
    venv.close()


@pytest.fixture(scope="module")
def goal_episode():
    """A goal env and one episode's (obs, reward, info, next obs) transitions."""
    env = LaparoscopeGoalEnv(**KW)
    obs, _ = env.reset(seed=11)
    rng = np.random.default_rng(5)
    steps = []
    for _ in range(8):
        nxt, r, term, trunc, info = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
        steps.append((obs, r, info, nxt))
        obs = nxt
        if term or trunc:
            break
    return env, steps


def test_compute_reward_is_the_step_reward_for_the_episodes_own_goal(goal_episode):
    env, steps = goal_episode
    ach = np.stack([n["achieved_goal"] for _, _, _, n in steps])
    des = np.stack([n["desired_goal"] for _, _, _, n in steps])
    infos = np.array([i for _, _, i, _ in steps], dtype=object)
    got = env.compute_reward(ach, des, infos)
    assert got.shape == (len(steps),) and got.dtype == np.float32
    assert got.tolist() == [np.float32(r) for _, r, _, _ in steps]  # exact
    assert env.compute_reward(ach[0], des[0], steps[0][2]) == np.float32(steps[0][1])
    with pytest.raises(ValueError, match="copy_info_dict"):
        env.compute_reward(ach, des, [{} for _ in steps])


_REFERENCE = {}


def _reference_reward(env, info, goal) -> float:
    """The env's own step reward from the transition's pre-step state in an episode whose
    goal is ``goal``: its task rebuilt for the goal as reset builds one (with_goal), the
    hold count at 0, one ``step_fn`` (jitted once)."""
    from jax import flatten_util

    core_env, params = env.env, env.params
    if core_env not in _REFERENCE:
        like = jax.eval_shape(core_env.reset_fn, params, jax.random.PRNGKey(0))
        mech0 = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), like.pipeline_state)
        unravel = flatten_util.ravel_pytree(mech0)[1]

        def reward(params, flat, action, goal):
            mech = unravel(flat)
            task = core_env.with_goal(mech.task, goal)
            state = core_env.task_state(params, task, mech.q)
            state = state.replace(pipeline_state=mech.replace(task=task, hold=jnp.int32(0)))
            return core_env.step_fn(params, state, action).reward

        _REFERENCE[core_env] = jax.jit(reward)
    return float(_REFERENCE[core_env](params, jnp.asarray(info["prev_state"]),
                                      jnp.asarray(info["action"]),
                                      jnp.asarray(goal, jnp.float32)))


@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_compute_reward_is_the_envs_reward_for_substituted_goals(goal_episode, data):
    env, steps = goal_episode
    _, _, info, nxt = steps[data.draw(st.integers(0, len(steps) - 1))]
    box = env.observation_space["desired_goal"]
    kind = data.draw(st.sampled_from(["random", "achieved", "reached"]))
    if kind == "random":
        goal = np.array([data.draw(st.floats(float(lo), float(hi), width=32))
                         for lo, hi in zip(box.low, box.high)], np.float32)
    elif kind == "achieved":  # a hindsight goal: where the episode got to later
        goal = steps[data.draw(st.integers(0, len(steps) - 1))][3]["achieved_goal"]
    else:  # the transition's own next pose: completes the task, the success bonus
        goal = nxt["achieved_goal"]
    got = env.compute_reward(goal, goal, info)  # achieved_goal is replayed, not read
    assert got == _reference_reward(env, info, goal)  # exact
    if kind == "reached":
        assert got == float(env.params.success_bonus)


def _ik_goal_episode(terminate_on_success: bool, length: int = 200, seed: int = 3):
    """(terminated, truncated, is_success) of every step of the IK controller's episode in
    a goal env (the controller holds the pose once there: its action is then 0)."""
    from lapjax.env.laparoscope import LaparoscopeEnv
    from lapjax.model.baseline import ik_action

    base = LaparoscopeEnv(descriptor="fine", reward="paper", episode_length=length,
                          n_azimuth=180)
    env = LaparoscopeGoalEnv(env=base, terminate_on_success=terminate_on_success)
    env.reset(seed=seed)
    ik = jax.jit(ik_action)
    flags = []
    while True:
        _, _, term, trunc, info = env.step(np.asarray(ik(env.params, env._state)))
        flags.append((term, trunc, info["is_success"]))
        if term or trunc:
            return flags


def test_goal_env_success_does_not_terminate_unless_asked():
    """Gymnasium-Robotics' convention by default: the success step and every step on
    target after it are flagged by is_success, nothing terminates, the episode is
    truncated at its 200th step; terminate_on_success=True ends it at the success."""
    flags = _ik_goal_episode(False)
    first = next(i for i, f in enumerate(flags) if f[2] > 0.5)
    assert 0 < first < 150
    assert len(flags) == 200 and not any(f[0] for f in flags)
    assert [f[1] for f in flags] == [False] * 199 + [True]
    assert all(f[2] > 0.5 for f in flags[first:]), "the controller stays on target"
    ended = _ik_goal_episode(True)
    assert len(ended) == first + 1 and ended[-1][:2] == (True, False)
    assert not any(f[0] or f[1] for f in ended[:-1])
