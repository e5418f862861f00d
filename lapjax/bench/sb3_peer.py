"""Stable-Baselines3 as a peer: TD3 with its ``HerReplayBuffer`` on the goal env.

The library most users would reach for.  It trains on :class:`lapjax.env.gym_adapter.
LaparoscopeGoalEnv` (the same jitted ``reset_fn``/``step_fn`` as lapjax's learners;
``compute_reward`` replays :meth:`~lapjax.env.laparoscope.LaparoscopeEnv.goal_transition`,
as lapjax's own HER does) in its default convention, where a success does not end an
episode, so ``HerReplayBuffer``'s stored dones hold for every relabelled goal.  It is
evaluated like every other method (:func:`evaluate_sb3`).  Settings: :data:`SB3_DEFAULTS` (each in words: docs/CONTRACTS.md,
"Benchmarks"; how they were tuned: docs/results/peers_tuning.md); each ``updates`` count
is SB3's own ``_n_updates``.

Needs the ``peers`` extra (``pip install 'lapjax[peers]'``: stable-baselines3 and torch);
:func:`require` refuses the method with that hint when they are missing.  Nothing here
imports torch before a run starts, so the suite never needs it.
"""

from __future__ import annotations

import functools
import math
import time
from typing import Callable

from lapjax.errors import InputError

INSTALL_HINT = "pip install 'lapjax[peers]'"

#: the settings of the SB3 method (every one is recorded in its result file)
SB3_DEFAULTS: dict = {
    # learning rate and features tuned on the development seed: docs/results/peers_tuning.md
    "algo": "td3", "learning_rate": 3e-4, "batch_size": 256, "gamma": 0.98, "tau": 0.005,
    "buffer_size": 100_000, "learning_starts": 2_000, "train_freq": 1, "gradient_steps": 1,
    "policy_delay": 2, "action_noise_std": 0.2, "net_arch": [128, 128],
    "n_sampled_goal": 4, "goal_selection_strategy": "future",
    "reward": "log", "action_cost": 0.05, "features": "fine",
}

FEATURES = ("fine", "flat")
#: how the goal env SB3 trains on ends an episode (recorded in the method's settings)
GOAL_ENV_CONVENTION = "no termination on success; truncation at 600 steps"


def fine_goal_features(obs, achieved, desired, reach: float, ops):
    """lapjax's ``fine`` descriptor (:func:`lapjax.env.descriptors.fine`, 20-d) computed
    from the goal env's dict observation, for a batch: ``obs`` (..., 15) with cos q and
    sin q first, ``achieved`` = (P_f, P_e) and ``desired`` = (P_i, P_l) (..., 4).

    ``ops`` names the array functions (``tanh``, ``cat`` along the last axis, ``stack``
    along the last axis, ``sqrt``), so the same code runs on NumPy (the test against the
    JAX descriptor) and on torch (:func:`_fine_extractor`, the SB3 run).  Only
    ``desired_goal`` carries the goal, so a relabelled goal changes the features as it
    changes lapjax's own descriptor."""
    from lapjax.env.descriptors import _FINE_SCALE, _TOL_SCALE

    off_f = desired[..., 0:2] - achieved[..., 0:2]
    off_e = desired[..., 2:4] - achieved[..., 2:4]
    u = achieved[..., 2:4] - achieved[..., 0:2]  # scope heading P_f -> P_e
    v = desired[..., 2:4] - desired[..., 0:2]  # target heading P_i -> P_l
    nu = ops.sqrt(u[..., 0] ** 2 + u[..., 1] ** 2)
    nv = ops.sqrt(v[..., 0] ** 2 + v[..., 1] ** 2)
    sin_dh = (u[..., 1] * v[..., 0] - u[..., 0] * v[..., 1]) / (nu * nv)
    cos_dh = (u[..., 0] * v[..., 0] + u[..., 1] * v[..., 1]) / (nu * nv)
    return ops.cat([obs[..., 0:6], off_f / reach, ops.tanh(off_f / _FINE_SCALE),
                    off_e / reach, ops.tanh(off_e / _FINE_SCALE),
                    ops.stack([sin_dh, cos_dh]), ops.tanh(off_f / _TOL_SCALE),
                    ops.tanh(off_e / _TOL_SCALE)])


def _fine_extractor(reach: float):
    """An SB3 features extractor (torch) that gives the policy and critics the ``fine``
    descriptor, as lapjax's learners see it, instead of SB3's flat concatenation of the
    dict (its ``CombinedExtractor``): the goal env's goals are absolute positions in
    metres, where a 5 mm error is an input of 0.005."""
    import types

    import torch
    from gymnasium import spaces
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

    ops = types.SimpleNamespace(tanh=torch.tanh, sqrt=torch.sqrt,
                                cat=lambda xs: torch.cat(xs, dim=-1),
                                stack=lambda xs: torch.stack(xs, dim=-1))

    class FineGoalFeatures(BaseFeaturesExtractor):
        def __init__(self, observation_space: spaces.Dict):
            super().__init__(observation_space, features_dim=20)

        def forward(self, obs):
            return fine_goal_features(obs["observation"], obs["achieved_goal"],
                                      obs["desired_goal"], reach, ops)

    return FineGoalFeatures


def available() -> bool:
    """Stable-Baselines3 and torch can be imported."""
    try:
        import stable_baselines3  # noqa: F401
        import torch  # noqa: F401
    except ImportError:
        return False
    return True


def require(method: str) -> None:
    if not available():
        raise InputError(f"--methods: {method} needs Stable-Baselines3 and torch, which are "
                         f"not installed: {INSTALL_HINT}")


def settings_of(hparams: dict | None = None) -> dict:
    """The method's settings: :data:`SB3_DEFAULTS` with ``hparams`` over them."""
    s = {**SB3_DEFAULTS, **(hparams or {})}
    unknown = sorted(set(s) - set(SB3_DEFAULTS))
    if unknown:
        raise InputError(f"sb3 hparams: got unknown {', '.join(unknown)}, allowed "
                         f"{', '.join(SB3_DEFAULTS)}")
    return s


def _goal_env(s: dict, episode_length: int = 600, terminate_on_success: bool = False):
    """The goal env SB3 trains on (Gymnasium-Robotics' convention by default: a success
    does not end the episode, so HerReplayBuffer's stored dones hold for every relabelled
    goal; tests/test_sb3_targets.py), its LaparoscopeEnv and params."""
    import gymnasium
    import numpy as np

    from lapjax.env.gym_adapter import LaparoscopeGoalEnv
    from lapjax.env.laparoscope import LaparoscopeEnv

    class TransitionIds(gymnasium.Wrapper):
        """The goal env whose step info is ``{"transition": id, "is_success": flag}``;
        the transition's ``prev_state`` and ``action`` (what ``compute_reward`` replays)
        stay in a NumPy table of the replay buffer's size, written in step order like
        SB3's ring, so an id is valid while its transition is in the buffer.

        ``HerReplayBuffer(copy_info_dict=True)`` deep-copies the stored info of every
        sampled transition at every gradient step.  With the goal env's own info (its
        diagnostics, metrics and two arrays) that copy took 10 of a 3,000-step run's
        26 s of training (docs/results/peers_tuning.md); an int copies in a fraction of
        that.  Learning is unchanged: the rewards are the goal env's, from the same rows."""

        def __init__(self, env, capacity: int):
            super().__init__(env)
            self._capacity, self._rows, self._n, self._split = capacity, None, 0, 0

        def step(self, action):
            obs, reward, terminated, truncated, info = self.env.step(action)
            row = np.concatenate([info["prev_state"], info["action"]]).astype(np.float32)
            if self._rows is None:
                self._rows = np.zeros((self._capacity, row.size), np.float32)
                self._split = info["prev_state"].size
            i = self._n % self._capacity
            self._rows[i] = row
            self._n += 1
            return obs, reward, terminated, truncated, {"transition": i,
                                                        "is_success": info["is_success"]}

        def compute_reward(self, achieved_goal, desired_goal, info):
            infos = [info] if isinstance(info, dict) else list(
                np.asarray(info, dtype=object).reshape(-1))
            rows = self._rows[[int(i["transition"]) for i in infos]]
            k = self._split
            return self.env.unwrapped.replay_rewards(rows[:, :k], rows[:, k:], desired_goal)

    base = LaparoscopeEnv(descriptor="fine", reward=s["reward"], episode_length=episode_length)
    params = base.params.replace(action_cost=float(s["action_cost"]))
    goal_env = LaparoscopeGoalEnv(env=base, params=params,
                                  terminate_on_success=terminate_on_success)
    return TransitionIds(goal_env, int(s["buffer_size"])), base, params


@functools.lru_cache(maxsize=4)
def _eval_programs(base):
    """Jitted, once per env: ``reset(params, keys) -> (states, min_steps, goal obs)`` and
    ``step(params, states, actions, active) -> (states, reward, success, done, goal obs)``
    (finished episodes keep their state, as in :func:`lapjax.train.evaluation.evaluate_policy`)."""
    import jax

    from lapjax.env.gym_adapter import _core
    from lapjax.train.evaluation import _where_tree, min_steps_fn

    features = jax.vmap(_core(base, {}).goal()[0])
    get_min = jax.vmap(min_steps_fn(base), in_axes=(None, 0))

    def obs_of(s):
        obs, achieved, desired, _ = features(s.pipeline_state)
        return {"observation": obs, "achieved_goal": achieved, "desired_goal": desired}

    def reset(params, keys):
        s = jax.vmap(base.reset_fn, in_axes=(None, 0))(params, keys)
        return s, get_min(params, s), obs_of(s)

    def step(params, s, act, active):
        s2 = jax.vmap(base.step_fn, in_axes=(None, 0, 0))(params, s, act)
        kept = _where_tree(active & (s2.done < 0.5), s2, s)
        return kept, s2.reward, s2.info["success"], s2.done, obs_of(kept)

    return jax.jit(reset), jax.jit(step)


def evaluate_sb3(model, base, params, lesion_keys, episode_length: int = 600):
    """The deterministic policy of ``model`` on every lesion key's reset, as
    :func:`lapjax.train.evaluation.evaluate_policy` plays it (an episode stops at its
    success; a lesion's steps are its episode length), with the policy on the host."""
    import numpy as np

    from lapjax.train.evaluation import EvalOut

    reset, step = _eval_programs(base)
    s, min_steps, obs = reset(params, lesion_keys)
    m = lesion_keys.shape[0]
    ret = np.zeros(m, np.float32)
    steps = np.zeros(m, np.int32)
    succ = np.zeros(m, bool)
    active = np.ones(m, bool)
    for _ in range(episode_length):
        if not active.any():
            break
        act, _ = model.predict({k: np.asarray(v) for k, v in obs.items()}, deterministic=True)
        s, r, ok, done, obs = step(params, s, np.asarray(act, np.float32), active)
        ret += np.where(active, np.asarray(r), 0.0)
        steps += active
        succ |= active & (np.asarray(ok) > 0.5)
        active &= np.asarray(done) < 0.5
    return EvalOut(succ, steps, ret, np.asarray(min_steps, np.float32))


def train_sb3(*, seed: int, total_steps: int, eval_every: int, lesion_seed: int, eval_n: int,
              hparams: dict | None = None, method: str = "sb3-td3-her",
              progress: Callable[[dict], None] | None = None) -> dict:
    """Train SB3's TD3 + HER for ``total_steps`` env steps, evaluating every
    ``eval_every``; the result has :func:`lapjax.bench.peers.train_peer`'s keys
    (``curve`` rows with ``env_steps``, ``updates``, ``elapsed_s`` and the evaluation)."""
    require(method)
    import numpy as np
    import torch
    from stable_baselines3 import TD3, HerReplayBuffer
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise

    from lapjax.train.evaluation import eval_keys, summarize_eval

    s = settings_of(hparams)
    if s["algo"] != "td3":
        raise InputError(f"sb3 algo: got {s['algo']!r}, allowed 'td3'")
    if s["features"] not in FEATURES:
        raise InputError(f"sb3 features: got {s['features']!r}, allowed {', '.join(FEATURES)}")
    torch.manual_seed(seed)
    # One intra-op thread: at 128x128 and batch 256 the matmuls are too small to share, and
    # with another process on the 2-core machine torch's spinning OpenMP workers slowed
    # a 30k-step run over 4x (docs/results/peers_tuning.md).
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    env, base, params = _goal_env(s)
    env.reset(seed=seed)
    keys = eval_keys(lesion_seed, eval_n)
    policy_kwargs = dict(net_arch=list(s["net_arch"]))
    if s["features"] == "fine":
        from lapjax.env.descriptors import workspace

        policy_kwargs["features_extractor_class"] = _fine_extractor(workspace(params).reach)
    model = TD3(
        "MultiInputPolicy", env, learning_rate=s["learning_rate"], batch_size=s["batch_size"],
        gamma=s["gamma"], tau=s["tau"], buffer_size=s["buffer_size"],
        learning_starts=s["learning_starts"], train_freq=s["train_freq"],
        gradient_steps=s["gradient_steps"], policy_delay=s["policy_delay"],
        action_noise=NormalActionNoise(np.zeros(3), s["action_noise_std"] * np.ones(3)),
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs=dict(n_sampled_goal=s["n_sampled_goal"],
                                  goal_selection_strategy=s["goal_selection_strategy"],
                                  copy_info_dict=True),
        policy_kwargs=policy_kwargs, seed=seed, device="cpu", verbose=0)
    curve: list = []
    timing = {"eval_s": 0.0}
    t0 = time.time()

    def evaluate(n_steps: int) -> None:
        t = time.time()
        row = summarize_eval(evaluate_sb3(model, base, params, keys))
        timing["eval_s"] += time.time() - t
        # elapsed_s and the evaluations' eval_s so far, as brax's curve rows
        row = {"env_steps": n_steps, "updates": int(model._n_updates),
               "elapsed_s": time.time() - t0, "eval_s": timing["eval_s"], **row}
        curve.append(row)
        if progress:
            progress(row)

    class _Every(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % eval_every == 0 or self.num_timesteps == total_steps:
                evaluate(self.num_timesteps)
            return True

    try:
        evaluate(0)
        model.learn(total_timesteps=total_steps, callback=_Every())
        if curve[-1]["env_steps"] != total_steps:
            evaluate(total_steps)
    finally:
        torch.set_num_threads(threads)
    wall = time.time() - t0
    n_params = sum(int(p.numel()) for p in model.policy.parameters())
    return {"method": method, "curve": curve, "params_count": n_params,
            "params_count_total": n_params, "hparams": s, "wall_s": wall,
            "compile_s": 0.0, "eval_s": timing["eval_s"],
            "train_s": wall - timing["eval_s"], "brax_walltime_s": math.nan}
