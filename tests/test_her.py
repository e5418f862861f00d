"""Hindsight relabeling: the env's own transition for the new goal, goals only from the
same episode's future, and the replay's time-major bookkeeping across the ring."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lapjax.agents import her
from lapjax.env.laparoscope import LaparoscopeEnv, task_from_points

EP_LEN = 40


@pytest.fixture(scope="module")
def episode():
    """One real episode of LaparoscopeEnv under random actions, recorded step by step."""
    env = LaparoscopeEnv(descriptor="fine", reward="paper", episode_length=EP_LEN)
    params = env.params
    state = jax.jit(env.reset)(jax.random.PRNGKey(3))
    step = jax.jit(env.step)
    acts = jax.random.uniform(jax.random.PRNGKey(4), (EP_LEN, 3), minval=-1.0, maxval=1.0)
    mechs, states = [], []
    for t in range(EP_LEN):
        mechs.append(state.pipeline_state)
        state = step(state, acts[t])
        states.append(state)
    return env, params, mechs, acts, states


def _stack(trees):
    return jax.tree.map(lambda *x: jnp.stack(x), *trees)


def test_relabeled_transition_equals_env_step_with_goal_replaced(episode):
    env, params, mechs, acts, states = episode
    ts = [0, 5, 17, 30]
    futures = [3, 5, 39, 31]
    rows = her.HERRow(mech=_stack([mechs[t] for t in ts]), action=acts[jnp.array(ts)])
    goal = jnp.stack([env.achieved_goal(states[f].pipeline_state) for f in futures])
    # one relabeled goal reached exactly at the next step: that transition must complete
    sample = her.HERSample(rows=rows, goal=goal, relabeled=jnp.ones((4,), bool),
                           slot=jnp.zeros(4, jnp.int32), env=jnp.zeros(4, jnp.int32),
                           goal_slot=jnp.zeros(4, jnp.int32))
    tr = jax.jit(lambda s: her.transitions(env, params, s))(sample)
    for i, (t, f) in enumerate(zip(ts, futures)):
        m = mechs[t]
        fut = states[f].pipeline_state
        # the reference: the env's own constructors, with the goal replaced by where the
        # fixed point (o4) and the tip (o5) really were at step f
        from lapjax.model import kinematics
        pose = kinematics.forward(fut.q, m.task.base, m.task.links, m.task.scope_length)
        task = task_from_points(m.task.links, m.task.base,
                                jnp.concatenate([pose.fixed_point, m.task.incision3[2:]]),
                                jnp.concatenate([pose.tip, m.task.lesion3[2:]]))
        s0 = env.task_state(params, task, m.q)
        s0 = s0.replace(pipeline_state=s0.pipeline_state.replace(t=m.t))
        s1 = env.step_fn(params, s0, acts[t])
        np.testing.assert_allclose(tr.obs[i], s0.obs, atol=1e-5)
        np.testing.assert_allclose(tr.next_obs[i], s1.obs, atol=1e-5)
        np.testing.assert_allclose(tr.reward[i], s1.reward, atol=1e-5)
        assert float(tr.discount_mask[i]) == 1.0 - float(s1.info["success"])
    # the goal reached at the next step itself (future index = t + 1 ... here t=5 -> f=5
    # is the state after step 5): success, +10, no bootstrap
    assert float(tr.discount_mask[1]) == 0.0
    assert float(tr.reward[1]) == pytest.approx(float(params.success_bonus))


def test_unrelabeled_transition_is_what_the_env_did(episode):
    env, params, mechs, acts, states = episode
    ts = list(range(0, EP_LEN, 7))
    rows = her.HERRow(mech=_stack([mechs[t] for t in ts]), action=acts[jnp.array(ts)])
    junk = jnp.full((len(ts), 4), 0.3)  # ignored where not relabeled
    z = jnp.zeros(len(ts), jnp.int32)
    sample = her.HERSample(rows, junk, jnp.zeros(len(ts), bool), z, z, z)
    tr = her.transitions(env, params, sample)
    for i, t in enumerate(ts):
        prev_obs = states[t - 1].obs if t > 0 else None
        if prev_obs is not None:
            np.testing.assert_allclose(tr.obs[i], prev_obs, atol=1e-6)
        np.testing.assert_allclose(tr.next_obs[i], states[t].obs, atol=1e-6)
        np.testing.assert_allclose(tr.reward[i], states[t].reward, atol=1e-6)


def _synthetic_buffer(n_envs=3, window=5, slots=11, steps=40, seed=0):
    """Fill a HER buffer with integer-labelled rows: row (step, env); episodes of random
    lengths 1..window; achieved goal = (step, env, episode, 0)."""
    rng = np.random.default_rng(seed)
    dummy = her.HERRow(mech=jnp.zeros((2,)), action=jnp.zeros((1,)))
    buf = her.HERReplay(slots * n_envs, n_envs, dummy, 4, 512, window)
    st = buf.init(jax.random.PRNGKey(seed))
    ep = np.zeros(n_envs, int)
    left = rng.integers(1, window + 1, n_envs)
    log = []  # (step, env, episode)
    for t in range(steps):
        done = left == 1
        rows = her.HERRow(mech=jnp.stack([jnp.full((n_envs,), t), jnp.arange(n_envs)], 1)
                          .astype(jnp.float32), action=jnp.zeros((n_envs, 1)))
        ach = jnp.stack([jnp.full((n_envs,), t), jnp.arange(n_envs), jnp.asarray(ep),
                         jnp.zeros(n_envs)], 1).astype(jnp.float32)
        st = buf.insert(st, rows, ach, jnp.asarray(done, jnp.float32))
        log += [(t, e, ep[e]) for e in range(n_envs)]
        ep = ep + done
        left = np.where(done, rng.integers(1, window + 1, n_envs), left - 1)
    return buf, st, log, steps


@pytest.mark.parametrize("steps", [8, 40])  # before and after the ring wraps
def test_relabeled_goals_come_from_the_same_episode_and_later(steps):
    buf, st, log, T = _synthetic_buffer(steps=steps)
    episode_of = {(t, e): k for t, e, k in log}
    last_step = {}
    for t, e, k in log:
        last_step[(e, k)] = max(last_step.get((e, k), -1), t)
    oldest = max(0, T - buf.slots)
    seen_offsets = set()
    sample_fn = jax.jit(buf.sample)
    for _ in range(8):
        st, s = sample_fn(st, jnp.float32(1.0))
        step = np.asarray(s.rows.mech[:, 0]).astype(int)
        env = np.asarray(s.rows.mech[:, 1]).astype(int)
        np.testing.assert_array_equal(env, np.asarray(s.env))
        g = np.asarray(s.goal).astype(int)
        for i in range(len(step)):
            t, e = step[i], env[i]
            assert oldest <= t < T  # only stored rows are sampled
            k = episode_of[(t, e)]
            gt, ge, gk = g[i, 0], g[i, 1], g[i, 2]
            assert ge == e and gk == k, "goal from another env or episode"
            assert t <= gt <= last_step[(e, k)], "goal from the past or beyond the episode"
            seen_offsets.add(gt - t)
    # the future offsets actually vary (0 = the transition's own achieved goal)
    assert 0 in seen_offsets and max(seen_offsets) >= 2


def test_future_goal_is_uniform_over_the_rest_of_the_episode():
    """One env, one stored episode of 5 steps then a new one: from its first step the
    goal index is uniform over its 5 steps (chi-square at a generous level)."""
    dummy = her.HERRow(mech=jnp.zeros((1,)), action=jnp.zeros((1,)))
    buf = her.HERReplay(20, 1, dummy, 4, 4000, 5)
    st = buf.init(jax.random.PRNGKey(0))
    for t in range(8):
        st = buf.insert(st, her.HERRow(jnp.full((1, 1), float(t)), jnp.zeros((1, 1))),
                        jnp.full((1, 4), float(t)), jnp.asarray([1.0 if t == 4 else 0.0]))
    st, s = buf.sample(st, jnp.float32(1.0))
    first = np.asarray(s.rows.mech[:, 0]) == 0
    goals = np.asarray(s.goal[first, 0]).astype(int)
    counts = np.bincount(goals, minlength=8)
    assert counts[5:].sum() == 0  # the next episode is never used
    expected = first.sum() / 5
    chi2 = ((counts[:5] - expected) ** 2 / expected).sum()
    assert chi2 < 20.0  # 4 dof: p ~ 5e-4


def test_her_ratio_is_the_relabeled_fraction():
    buf, st, _, _ = _synthetic_buffer()
    _, s = buf.sample(st, jnp.float32(0.25))
    frac = float(np.mean(np.asarray(s.relabeled)))
    assert abs(frac - 0.25) < 0.06
    _, s0 = buf.sample(st, jnp.float32(0.0))
    assert not np.asarray(s0.relabeled).any()


def test_buffer_too_small_for_her_is_refused():
    dummy = her.HERRow(mech=jnp.zeros((1,)), action=jnp.zeros((1,)))
    with pytest.raises(AssertionError, match="buffer_size"):
        her.HERReplay(10 * 4, 4, dummy, 4, 8, window=5)
    from lapjax.errors import InputError
    from lapjax.train import presets
    with pytest.raises(InputError, match=r"^buffer_size: got 100, allowed >= \(2 \* "):
        presets.apply_overrides(presets.preset("efficient"), {"buffer_size": 100})


def test_nstep_transition_is_the_envs_discounted_return_for_the_goal(episode):
    """n-step returns against a step-by-step reference built from the env's own
    constructors (task_state / step_fn on the recorded mechanism states, goal replaced
    where relabeled): the sum runs to the first completion for the goal or the episode's
    last stored step, and the bootstrap carries gamma^m (0 after a completion)."""
    from lapjax.model import kinematics

    env, params, mechs, acts, states = episode
    n, gamma = 4, 0.9
    replay = her.HERReplay((2 * EP_LEN + 1) * 1, 1, her.dummy_row(env, params),
                           env.goal_size, 4, EP_LEN)
    st = replay.init(jax.random.PRNGKey(0))
    for t in range(EP_LEN):  # the recorded episode, then 2 steps of a next one
        st = replay.insert(st, her.HERRow(jax.tree.map(lambda x: x[None], mechs[t]), acts[t][None]),
                           env.achieved_goal(states[t].pipeline_state)[None],
                           jnp.asarray([1.0 if t == EP_LEN - 1 else 0.0]))
    for t in range(2):
        st = replay.insert(st, her.HERRow(jax.tree.map(lambda x: x[None], mechs[t]), acts[t][None]),
                           env.achieved_goal(states[t].pipeline_state)[None], jnp.zeros((1,)))
    cases = [(5, None), (37, None), (10, 12), (20, 20), (30, 36)]  # (t, goal step or own)
    ts = jnp.asarray([t for t, _ in cases], jnp.int32)
    goal = jnp.stack([env.achieved_goal(states[f if f is not None else 0].pipeline_state)
                      for _, f in cases])
    relabeled = jnp.asarray([f is not None for _, f in cases])
    sample = her.HERSample(rows=None, goal=goal, relabeled=relabeled, slot=ts,
                           env=jnp.zeros_like(ts), goal_slot=ts)
    tr = jax.jit(lambda s: her.nstep_transitions(env, params, replay, st, s, n,
                                                 jnp.float32(gamma)))(sample)
    for i, (t, f) in enumerate(cases):
        m0 = mechs[t]
        if f is None:
            task = m0.task
        else:
            fut = states[f].pipeline_state
            pose = kinematics.forward(fut.q, m0.task.base, m0.task.links, m0.task.scope_length)
            task = task_from_points(m0.task.links, m0.task.base,
                                    jnp.concatenate([pose.fixed_point, m0.task.incision3[2:]]),
                                    jnp.concatenate([pose.tip, m0.task.lesion3[2:]]))
        ret, mask, last_obs = 0.0, None, None
        for k in range(n):
            if t + k >= EP_LEN:  # the episode ended (time limit) at the previous step
                break
            mk = mechs[t + k]
            s0 = env.task_state(params, task, mk.q)
            ps = s0.pipeline_state.replace(t=mk.t, hold=mk.hold if f is None else 0)
            s0 = s0.replace(pipeline_state=ps)
            if k == 0:
                np.testing.assert_allclose(tr.obs[i], s0.obs, atol=1e-5)
            s1 = env.step_fn(params, s0, acts[t + k])
            ret += gamma ** k * float(s1.reward)
            last_obs, mask = s1.obs, gamma ** k
            if float(s1.info["success"]) > 0.5:
                mask = 0.0
                break
        assert float(tr.reward[i]) == pytest.approx(ret, rel=1e-5, abs=1e-5), (t, f)
        assert float(tr.discount_mask[i]) == pytest.approx(mask, rel=1e-6), (t, f)
        np.testing.assert_allclose(tr.next_obs[i], last_obs, atol=1e-5)
    # the goal reached at the sampled step itself completes at once: one step, no bootstrap
    assert float(tr.discount_mask[3]) == 0.0
    assert float(tr.discount_mask[1]) == pytest.approx(gamma ** 2)  # 37, 38, 39: episode end
    # n = 1 is the one-step transition
    one = her.nstep_transitions(env, params, replay, st, sample, 1, jnp.float32(gamma))
    rows = jax.vmap(replay._unflatten)(st.data[ts, 0])
    ref = her.transitions(env, params, sample._replace(rows=rows))
    for a, b in zip(one, ref):
        np.testing.assert_allclose(a, b, atol=1e-6)


def test_nstep_needs_her_replay():
    from lapjax.train import presets
    from lapjax.errors import InputError

    with pytest.raises(InputError, match="n_step"):
        presets.apply_overrides(presets.preset("fast"), {"n_step": 3})
    s = presets.apply_overrides(presets.preset("efficient"), {"n_step": 3})
    assert s["n_step"] == 3


@pytest.mark.parametrize("window,ends_p,steps", [(7, 0.3, 50), (7, 0.0, 23), (16, 0.1, 200)])
def test_later_steps_is_the_count_of_the_same_episode_ahead(window, ends_p, steps):
    """The binary search over the ring against a direct count (NumPy) of the slots after
    each slot that hold the same episode, for every slot and env, through ring wrap-around,
    episodes cut at the window length and unfilled slots."""
    n_env = 3
    dummy = her.HERRow(mech=jnp.zeros((1,)), action=jnp.zeros((1,)))
    replay = her.HERReplay((2 * window + 3) * n_env, n_env, dummy, 1, 4, window)
    st = replay.init(jax.random.PRNGKey(0))
    rng = np.random.default_rng(window + steps)
    run = np.zeros(n_env, int)
    insert = jax.jit(replay.insert)
    for _ in range(steps):
        run += 1
        done = (rng.random(n_env) < ends_p) | (run >= window)  # a time limit at the window
        st = insert(st, her.HERRow(jnp.zeros((n_env, 1)), jnp.zeros((n_env, 1))),
                    jnp.zeros((n_env, 1)), jnp.asarray(done, jnp.float32))
        run[done] = 0
    ep = np.asarray(st.ep_id)
    slots = replay.slots
    slot, env = np.meshgrid(np.arange(slots), np.arange(n_env), indexing="ij")
    slot, env = slot.ravel(), env.ravel()
    own = ep[slot, env]
    ref = np.array([sum(ep[(s + j) % slots, e] == o for j in range(1, window + 1))
                    for s, e, o in zip(slot, env, own)])
    got = replay._later_steps(st.ep_id, jnp.asarray(slot), jnp.asarray(env), jnp.asarray(own))
    filled = own >= 0
    np.testing.assert_array_equal(np.asarray(got)[filled], ref[filled])
