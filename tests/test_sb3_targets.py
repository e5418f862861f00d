"""Stable-Baselines3's TD3 + HER learns from the right targets on lapjax's goal env.

A hand-built episode (the IK controller: it reaches the target and holds it until the
step limit) and a random one go through SB3's own collection path into its
``HerReplayBuffer``; one real ``TD3.train`` step is run with target noise 0 and its
critic target is captured.  The reference for every sampled row is lapjax's own HER
target: the reward and the completion flag of
:meth:`lapjax.env.laparoscope.LaparoscopeEnv.goal_transition` (what
:func:`lapjax.agents.her.nstep_transitions` computes for a relabelled goal) and
``r + gamma * mask * Q'`` with Q' SB3's own target critics.  With the goal env's default
(no termination on success) SB3 bootstraps every row, as that MDP demands: it agrees with
lapjax's target on every relabelled row that is not a completion and exceeds it by
``gamma * Q'`` on a relabelled completion, where lapjax's own MDP ends.  With
``terminate_on_success=True`` a relabelled completion is bootstrapped by SB3 although
that MDP ends there: the defect the default removes.  Needs the ``peers`` extra.
"""

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
torch = pytest.importorskip("torch")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from jax import flatten_util  # noqa: E402

from lapjax.bench import sb3_peer  # noqa: E402

LENGTH = 120  # steps per episode: the IK controller needs fewer from this seed's reset


@pytest.fixture(autouse=True)
def _no_persistent_cache():
    """This file's programs compile in-process beside torch: once, reading a cached
    executable back there aborted the process (a C++ abort in deserialisation, not
    reproduced alone), so they skip JAX's persistent cache."""
    old = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)
    yield
    jax.config.update("jax_enable_compilation_cache", old)
GAMMA = 0.98


def _collect(terminate_on_success: bool):
    """A TD3 + HER model whose buffer holds one IK episode and one random one, gathered
    by SB3's ``learn`` (its actions replaced by the IK controller's for the first)."""
    from stable_baselines3 import TD3, HerReplayBuffer

    from lapjax.model.baseline import ik_action

    s = sb3_peer.settings_of({"batch_size": 512, "learning_starts": 10 ** 6})
    env, base, params = sb3_peer._goal_env(s, episode_length=LENGTH,
                                           terminate_on_success=terminate_on_success)
    model = TD3("MultiInputPolicy", env, gamma=GAMMA, learning_starts=10 ** 6,
                batch_size=512, target_policy_noise=0.0, buffer_size=4 * LENGTH,
                replay_buffer_class=HerReplayBuffer,
                replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future",
                                          copy_info_dict=True),
                policy_kwargs=dict(net_arch=[32, 32]), seed=1, device="cpu")
    goal_env = model.env.envs[0].unwrapped
    ik = jax.jit(ik_action)
    sample = model._sample_action
    episodes = {"n": 0}

    def first_episode_ik(learning_starts, action_noise=None, n_envs=1):
        if episodes["n"] == 0:  # the hand-built episode
            a = np.asarray(ik(goal_env.params, goal_env._state), np.float32)[None]
            return a, a
        return sample(learning_starts, action_noise, n_envs)

    model._sample_action = first_episode_ik

    def count(locals_, globals_):
        if locals_["dones"][0]:
            episodes["n"] += 1
        return episodes["n"] < 2

    model.learn(total_timesteps=10 * LENGTH, callback=count)
    return model, env, base, params


def _targets(model, env, base, params):
    """SB3's sampled rows, its critic target for each (one real train step), and lapjax's
    reward, completion flag and relabelled flag of the same rows."""
    from stable_baselines3.td3 import td3

    got = {}
    sample = model.replay_buffer.sample

    def keep_sample(*a, **k):
        got["data"] = sample(*a, **k)
        return got["data"]

    old = td3.F.mse_loss  # td3.F is torch.nn.functional itself

    def keep_target(current, target):
        got["target"] = target.detach().numpy()[:, 0]
        return old(current, target)

    np.random.seed(0)  # SB3 samples with NumPy's global generator
    model.replay_buffer.sample = keep_sample
    td3.F.mse_loss = keep_target
    try:
        with torch.no_grad():  # Q' before the update changes the target nets
            data = model.replay_buffer.sample(512)
            nxt = data.next_observations
            q_next = torch.min(torch.cat(model.critic_target(nxt, model.actor_target(nxt)), 1),
                               1).values.numpy()
        np.random.seed(0)
        model.train(gradient_steps=1, batch_size=512)
    finally:
        td3.F.mse_loss = old
        model.replay_buffer.sample = sample
    assert np.array_equal(got["data"].actions.numpy(), data.actions.numpy()), "same draw"

    # a sampled row's transition: the one with its goal-free observation and action (the
    # IK controller holding its pose repeats both, with the same reward for every goal)
    n = env._n
    rows = env._rows[:n]
    k = env._split
    buf = model.replay_buffer
    stored = {buf.observations["observation"][i, 0].tobytes()
              + buf.actions[i, 0].astype(np.float32).tobytes(): i for i in range(n)}
    actions = data.actions.numpy()
    ids = np.array([stored[o.tobytes() + a.astype(np.float32).tobytes()] for o, a in zip(
        data.observations["observation"].numpy(), actions)])
    assert np.array_equal(rows[ids, k:], actions), "SB3's row i is the env's transition i"
    like = jax.eval_shape(base.reset_fn, params, jax.random.PRNGKey(0)).pipeline_state
    _, unravel = flatten_util.ravel_pytree(jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype),
                                                        like))

    @jax.jit
    @jax.vmap
    def lapjax_row(flat, action, goal):
        mech = unravel(flat)
        relabeled = jnp.any(goal != base.desired_goal(mech))
        _, _, reward, success = base.goal_transition(params, mech, action, goal, relabeled)
        return reward, success, relabeled

    goals = data.observations["desired_goal"].numpy()
    r, success, relabeled = map(np.asarray, lapjax_row(rows[ids, :k], rows[ids, k:], goals))
    return {"ids": ids, "reward": data.rewards.numpy()[:, 0], "done": data.dones.numpy()[:, 0],
            "target": got["target"], "q_next": q_next, "lapjax_reward": r,
            "lapjax_terminal": success, "relabeled": relabeled,
            "stored": (buf.dones[:n, 0], buf.timeouts[:n, 0]),
            "env_reward": buf.rewards[ids, 0]}


def test_sb3_targets_agree_with_lapjax_her_on_the_default_goal_env():
    model, env, base, params = _collect(terminate_on_success=False)
    t = _targets(model, env, base, params)
    np.testing.assert_allclose(t["reward"], t["lapjax_reward"], rtol=1e-6, atol=1e-6)
    relabeled, success = t["relabeled"], t["lapjax_terminal"] > 0.5
    # the episode's own goal: the reward the env's step returned (SB3 stored it)
    np.testing.assert_array_equal(t["reward"][~relabeled], t["env_reward"][~relabeled])
    assert relabeled.sum() > 300 and (relabeled & success).sum() > 0
    assert (relabeled & ~success).sum() > 50
    done, timeout = t["stored"]
    assert done[LENGTH - 1] and timeout[LENGTH - 1], "the step limit is stored as a timeout"
    assert not (done * (1 - timeout)).any() and not t["done"].any(), "no terminal state"
    # SB3's own train step: its target is r + gamma * Q' on every row
    np.testing.assert_allclose(t["target"], t["reward"] + GAMMA * t["q_next"], rtol=1e-5,
                               atol=1e-5)
    # lapjax's HER target for the same rows: no bootstrap only at a completion
    mask = 1.0 - t["lapjax_terminal"]
    lapjax_target = t["lapjax_reward"] + GAMMA * mask * t["q_next"]
    keep = relabeled & ~success
    np.testing.assert_allclose(t["target"][keep], lapjax_target[keep], rtol=1e-5, atol=1e-5)
    # a relabelled completion: lapjax's MDP ends there, this env's goes on, so SB3's
    # target is lapjax's plus the bootstrap gamma * Q'
    done = relabeled & success
    np.testing.assert_allclose(t["target"][done] - lapjax_target[done],
                               GAMMA * t["q_next"][done], rtol=1e-5, atol=1e-5)
    # the IK episode reached its target and held it: real successes, no real terminal
    assert (t["lapjax_terminal"][~relabeled & (t["ids"] < LENGTH)] > 0.5).any()


def test_with_terminate_on_success_sb3_bootstraps_a_relabelled_completion():
    """The old goal env (episodes end at success): SB3 keeps dones = 0 on a relabelled
    completion of a step that did not end its episode, so its target bootstraps where
    lapjax's HER target (that MDP's) does not."""
    model, env, base, params = _collect(terminate_on_success=True)
    t = _targets(model, env, base, params)
    np.testing.assert_allclose(t["reward"], t["lapjax_reward"], rtol=1e-6, atol=1e-6)
    wrong = t["relabeled"] & (t["lapjax_terminal"] > 0.5) & (t["done"] < 0.5)
    assert wrong.any()
    lapjax_target = t["lapjax_reward"] + GAMMA * (1.0 - t["lapjax_terminal"]) * t["q_next"]
    assert not np.allclose(t["target"][wrong], lapjax_target[wrong], rtol=1e-3)
