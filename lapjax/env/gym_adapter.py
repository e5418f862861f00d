"""gymnasium views of :class:`lapjax.env.laparoscope.LaparoscopeEnv` (optional extra ``gym``).

Peers such as Stable-Baselines3 train on exactly the same task: the same jitted
``reset_fn``/``step_fn`` and params, NumPy in and out.  Registered with gymnasium by
``import lapjax`` (:mod:`lapjax.env._gymreg`)::

    gymnasium.make("lapjax/Laparoscope-v0", descriptor="fine", reward="paper")
    gymnasium.make_vec("lapjax/Laparoscope-v0", num_envs=64, vectorization_mode="vector_entry_point")
    gymnasium.make("lapjax/LaparoscopeGoal-v0")                     # dict observation, HER

:class:`LaparoscopeGymEnv` is one env, :class:`LaparoscopeVectorEnv` ``num_envs`` envs
stepped by one jitted call (``NEXT_STEP`` auto-reset), :class:`LaparoscopeGoalEnv` the
goal-conditioned form for hindsight relabeling.  Keyword arguments, spaces, seeding and
the goal env's observation: docs/CONTRACTS.md, "gymnasium".  Every env caches its jitted
programs per static choice in the process.  Requires ``pip install 'lapjax[gym]'``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

try:
    import gymnasium as gym
    from gymnasium import spaces
    from gymnasium.vector import AutoresetMode, VectorEnv
    from gymnasium.vector.utils import batch_space
except ImportError as e:  # pragma: no cover - optional extra
    raise ImportError("lapjax.env.gym_adapter needs gymnasium: pip install 'lapjax[gym]'") from e

from lapjax.env import _gymreg

_gymreg.register()

_INFO_KEYS = ("t", "success", "truncation", "min_steps", "lower_bound_steps", "task_feasible")
_CORES: dict = {}


class _Core:
    """One LaparoscopeEnv and its jitted programs (built on first use, shared)."""

    def __init__(self, env):
        import jax

        self.env = env
        self.reset = jax.jit(env.reset_fn)
        self.step = jax.jit(env.step_fn)
        self._v = None
        self._goal = None

    # ------------------------------------------------------------------ vector
    def vector(self):
        if self._v is None:
            import jax
            import jax.numpy as jnp

            env = self.env

            def v_step(params, states, keys, needs, actions):
                """Step every env; those flagged in ``needs`` reset instead (next key and
                episode key split from their own key, as LaparoscopeGymEnv.reset does)."""
                stepped = jax.vmap(env.step_fn, in_axes=(None, 0, 0))(params, states, actions)

                def with_reset(_):
                    ks = jax.vmap(jax.random.split)(keys)  # (N, 2, 2)
                    fresh = jax.vmap(env.reset_fn, in_axes=(None, 0))(params, ks[:, 1])
                    pick = lambda a, b: jnp.where(  # noqa: E731
                        needs.reshape(needs.shape + (1,) * (a.ndim - 1)), a, b)
                    return pick(ks[:, 0], keys), jax.tree.map(pick, fresh, stepped)

                return jax.lax.cond(jnp.any(needs), with_reset, lambda _: (keys, stepped), None)

            v_step = jax.jit(v_step)
            like = jax.eval_shape(env.reset_fn, env.params, jax.random.PRNGKey(0))

            def v_reset(params, keys):
                """Reset all: ``v_step`` with every env flagged (one compiled program)."""
                n = keys.shape[0]
                zeros = jax.tree.map(lambda x: np.zeros((n,) + x.shape, x.dtype), like)
                return v_step(params, zeros, keys, np.ones(n, bool),
                              np.zeros((n, env.action_size), np.float32))

            self._v = (v_reset, v_step)
        return self._v

    # ------------------------------------------------------------------ goal env
    def goal(self):
        if self._goal is None:
            import jax
            import jax.numpy as jnp
            from jax import flatten_util

            from lapjax.model import kinematics

            env = self.env
            like = jax.eval_shape(env.reset_fn, env.params, jax.random.PRNGKey(0)).pipeline_state
            dummy = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), like)
            _, unravel = flatten_util.ravel_pytree(dummy)

            def features(mech):
                task = mech.task
                pose = kinematics.forward(mech.q, task.base, task.links, task.scope_length)
                r = jnp.sum(task.links)
                rel = lambda p: (p - task.base) / r  # noqa: E731
                obs = jnp.concatenate([
                    jnp.cos(mech.q), jnp.sin(mech.q), rel(pose.elbow1), rel(pose.elbow2),
                    rel(pose.fixed_point), rel(pose.tip), (task.scope_length / r)[None]])
                flat = flatten_util.ravel_pytree(mech)[0].astype(jnp.float32)
                return (obs.astype(jnp.float32), env.achieved_goal(mech).astype(jnp.float32),
                        env.desired_goal(mech).astype(jnp.float32), flat)

            def rewards(params, flat, action, goal):
                def one(f, a, g):
                    mech = unravel(f)
                    relabeled = jnp.any(g != env.desired_goal(mech))
                    return env.goal_transition(params, mech, a, g, relabeled)[2]

                return jax.vmap(one)(flat, action, goal)

            self._goal = (jax.jit(features), jax.jit(rewards))
        return self._goal


def _core(env, env_kwargs: dict) -> _Core:
    from lapjax.env.laparoscope import LaparoscopeEnv

    if env is not None:
        key = ("env", id(env))
        if key not in _CORES or _CORES[key].env is not env:
            _CORES[key] = _Core(env)
        return _CORES[key]
    kw = dict(env_kwargs)
    kw.setdefault("episode_length", 600)
    key = tuple(sorted(kw.items()))
    if key not in _CORES:
        env = LaparoscopeEnv(**kw)
        if env.episode_length is None:
            raise ValueError("the gymnasium envs need a step limit (episode_length int)")
        _CORES[key] = _Core(env)
    return _CORES[key]


def _render_state(state, params) -> np.ndarray:
    """An RGB frame (H, W, 3) uint8 of one State (the lapjax.env.render drawing, Agg canvas,
    no pyplot: the caller's matplotlib backend is left alone)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from lapjax.env.render import draw_state

    fig = Figure(figsize=(4, 4), dpi=80)
    canvas = FigureCanvasAgg(fig)
    draw_state(fig.add_subplot(), state, params)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def _check_render_mode(render_mode):
    if render_mode not in (None, "rgb_array"):
        raise ValueError(f"render_mode: got {render_mode!r}, allowed None or 'rgb_array'")
    return render_mode


class LaparoscopeGymEnv(gym.Env):
    """Gymnasium view of one :class:`LaparoscopeEnv` (default: paper20, paper reward, 600 steps)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, env=None, params=None, render_mode: str | None = None, **env_kwargs):
        import jax

        from lapjax.env.descriptors import bounds

        self._core = _core(env, env_kwargs)
        self.env = self._core.env
        self.params = self.env.params if params is None else params
        self.render_mode = _check_render_mode(render_mode)
        self._reset = self._core.reset
        self._step = self._core.step
        low, high = bounds(self.env.descriptor_name, self.params)
        self.observation_space = spaces.Box(low, high, (self.env.observation_size,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (self.env.action_size,), np.float32)
        self._key = jax.random.PRNGKey(0)
        self._state = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        import jax

        super().reset(seed=seed)
        if seed is not None:
            self._key = jax.random.PRNGKey(seed)
        self._key, sub = jax.random.split(self._key)
        self._state = self._reset(self.params, sub)
        return np.array(self._state.obs, np.float32), self._info(self._state)

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        s = self._step(self.params, self._state, np.asarray(action, np.float32))
        self._state = s
        terminated = bool(s.info["success"] > 0)
        truncated = bool(s.info["truncation"] > 0)
        return np.array(s.obs, np.float32), float(s.reward), terminated, truncated, self._info(s)

    @staticmethod
    def _info(s) -> dict[str, Any]:
        out = {k: float(s.info[k]) for k in _INFO_KEYS}
        out.update({k: float(v) for k, v in s.metrics.items()})
        out["is_success"] = out["success"]  # Stable-Baselines3's name
        return out

    def render(self):
        if self.render_mode != "rgb_array" or self._state is None:
            return None
        return _render_state(self._state, self.params)


class LaparoscopeVectorEnv(VectorEnv):
    """``num_envs`` :class:`LaparoscopeEnv` episodes in one jitted vmapped step, auto-reset
    in ``NEXT_STEP`` mode (see the module docstring)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20,
                "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, env=None, params=None, render_mode: str | None = None,
                 **env_kwargs):
        from lapjax.env.descriptors import bounds

        if int(num_envs) < 1:
            raise ValueError(f"num_envs: got {num_envs!r}, allowed >= 1")
        self._core = _core(env, env_kwargs)
        self.env = self._core.env
        self.params = self.env.params if params is None else params
        self.num_envs = int(num_envs)
        self.render_mode = _check_render_mode(render_mode)
        low, high = bounds(self.env.descriptor_name, self.params)
        self.single_observation_space = spaces.Box(low, high, (self.env.observation_size,),
                                                   np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, (self.env.action_size,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._keys = None
        self._state = None
        self._needs = np.zeros(self.num_envs, bool)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        import jax
        import jax.numpy as jnp

        super().reset(seed=seed)
        v_reset, _ = self._core.vector()
        if seed is not None or self._keys is None:
            first = 0 if seed is None else int(seed)
            self._keys = jax.vmap(jax.random.PRNGKey)(
                jnp.arange(first, first + self.num_envs, dtype=jnp.uint32))
        self._keys, self._state = v_reset(self.params, self._keys)
        self._needs = np.zeros(self.num_envs, bool)
        return np.array(self._state.obs, np.float32), self._infos(self._state)

    def step(self, actions):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        _, v_step = self._core.vector()
        actions = np.asarray(actions, np.float32).reshape(self.num_envs, self.env.action_size)
        self._keys, self._state = v_step(self.params, self._state, self._keys,
                                         np.asarray(self._needs), actions)
        s = self._state
        terminated = np.asarray(s.info["success"]) > 0
        truncated = np.asarray(s.info["truncation"]) > 0
        self._needs = terminated | truncated
        return (np.array(s.obs, np.float32), np.array(s.reward, np.float32), terminated,
                truncated, self._infos(s))

    def _infos(self, s) -> dict[str, Any]:
        out = {k: np.asarray(s.info[k], np.float32) for k in _INFO_KEYS}
        out.update({k: np.asarray(v, np.float32) for k, v in s.metrics.items()})
        out["is_success"] = out["success"]
        mask = np.ones(self.num_envs, bool)
        return {**out, **{f"_{k}": mask for k in out}}

    def render(self):
        if self.render_mode != "rgb_array" or self._state is None:
            return None
        import jax

        return tuple(_render_state(jax.tree.map(lambda x, i=i: x[i], self._state), self.params)
                     for i in range(self.num_envs))


class LaparoscopeGoalEnv(LaparoscopeGymEnv):
    """Goal-conditioned :class:`LaparoscopeGymEnv` (dict observation, ``compute_reward``).

    ``compute_reward(achieved_goal, desired_goal, info)`` is the env's own reward of the
    transition ``info`` describes, for the goal ``desired_goal``: it replays the step with
    :meth:`LaparoscopeEnv.goal_transition` (the code path lapjax's own HER uses: the
    pre-step mechanism state with the task's goal replaced, then ``step_fn``), so it
    equals the reward ``step`` returned when ``desired_goal`` is the episode's goal and
    the reward an episode with that goal would have paid otherwise.  ``info`` is the
    step's info dict (it carries ``prev_state``, the flattened pre-step mechanism state,
    and ``action``), or an array / list of them matching the goals' batch shape
    (Stable-Baselines3: ``HerReplayBuffer(..., copy_info_dict=True)``);
    ``achieved_goal`` must be that transition's (HER passes it; the replay recomputes it).
    Needs ``hold_steps = 1`` (the paper's reading; relabeled states start their hold count
    at 0, as in :mod:`lapjax.agents.her`).

    Episodes follow the Gymnasium-Robotics convention: a success does not terminate
    (``terminated`` is always False; the mechanism keeps moving and ``info["is_success"]``
    says whether it is on target), the episode is truncated at its ``episode_length``-th
    step.  A replay that keeps stored ``dones`` and recomputes only rewards (SB3's
    ``HerReplayBuffer``) is then exact for every relabelled goal.
    ``terminate_on_success=True`` ends an episode at its success, as
    :class:`LaparoscopeGymEnv` and lapjax's own learners do; such a replay would then
    bootstrap a relabelled success and not bootstrap a relabelled miss of the success step.
    """

    def __init__(self, env=None, params=None, render_mode: str | None = None,
                 terminate_on_success: bool = False, **env_kwargs):
        from lapjax.env.descriptors import workspace

        super().__init__(env, params, render_mode, **env_kwargs)
        self.terminate_on_success = bool(terminate_on_success)
        if int(np.asarray(self.params.hold_steps)) != 1:
            raise ValueError(f"hold_steps: got {int(np.asarray(self.params.hold_steps))}, "
                             "allowed 1 (hindsight goals are exact only then)")
        self._features, self._rewards = self._core.goal()
        ws = workspace(self.params)
        pad = 1.01
        r = ws.reach
        high = np.array([1.0] * 6 + [pad * ws.a2 / r] * 2 + [pad * ws.a23 / r] * 2 + [pad] * 2 +
                        [pad * (r + ws.scope) / r] * 2 + [pad * ws.scope / r], np.float32)
        low = -high
        low[-1] = 0.0
        b = ws.base
        f_lo = np.minimum(b - pad * r, -pad * ws.wall)
        f_hi = np.maximum(b + pad * r, pad * ws.wall)
        e_lo = np.minimum(b - pad * (r + ws.scope), -pad * ws.lesion)
        e_hi = np.maximum(b + pad * (r + ws.scope), pad * ws.lesion)
        goal = spaces.Box(np.concatenate([f_lo, e_lo]).astype(np.float32),
                          np.concatenate([f_hi, e_hi]).astype(np.float32), (4,), np.float32)
        self.observation_space = spaces.Dict({
            "observation": spaces.Box(low, high, (15,), np.float32),
            "achieved_goal": goal, "desired_goal": goal})

    def _obs(self, s) -> tuple[dict, np.ndarray]:
        obs, achieved, desired, flat = self._features(s.pipeline_state)
        return ({"observation": np.array(obs, np.float32),
                 "achieved_goal": np.array(achieved, np.float32),
                 "desired_goal": np.array(desired, np.float32)}, np.array(flat, np.float32))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        _, info = super().reset(seed=seed, options=options)
        obs, _ = self._obs(self._state)
        return obs, info

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action, np.float32)
        _, prev = self._obs(self._state)
        _, reward, terminated, truncated, info = super().step(action)
        if not self.terminate_on_success:
            terminated = False
            truncated = bool(info["t"] >= self.env.episode_length)
            info["truncation"] = float(truncated)
        obs, _ = self._obs(self._state)
        info["prev_state"] = prev
        info["action"] = action.copy()
        return obs, reward, terminated, truncated, info

    def compute_reward(self, achieved_goal, desired_goal, info):
        """The env's reward of each transition in ``info`` for ``desired_goal`` (float for
        one transition, float32 array of the goals' batch shape otherwise)."""
        desired = np.asarray(desired_goal, np.float32)
        shape = desired.shape[:-1]
        if isinstance(info, dict):
            infos = [info]
        else:
            infos = list(np.asarray(info, dtype=object).reshape(-1))
        n = int(np.prod(shape, dtype=np.int64))
        if len(infos) != n:
            raise ValueError(f"compute_reward: got {len(infos)} info dicts for {n} goals")
        try:
            flat = [np.asarray(i["prev_state"], np.float32) for i in infos]
            act = [np.asarray(i["action"], np.float32) for i in infos]
        except (KeyError, TypeError):
            raise ValueError("compute_reward needs each step's info (its 'prev_state' and "
                             "'action'); Stable-Baselines3: HerReplayBuffer with "
                             "replay_buffer_kwargs=dict(copy_info_dict=True)") from None
        if n == 0:
            return np.zeros(shape, np.float32)
        return self.replay_rewards(np.stack(flat), np.stack(act), desired)

    def replay_rewards(self, prev_state, action, desired_goal):
        """:meth:`compute_reward` on stacked arrays: ``prev_state`` (n, k) and ``action``
        (n, 3) of n transitions, ``desired_goal`` (..., 4) with n goals."""
        desired = np.asarray(desired_goal, np.float32)
        shape = desired.shape[:-1]
        n = len(prev_state)
        goals = desired.reshape(n, -1)
        m = 1 << (n - 1).bit_length()  # the batch padded to a power of two: few compiles
        pad = lambda x: np.concatenate([x, np.repeat(x[-1:], m - n, 0)])  # noqa: E731
        out = np.asarray(self._rewards(self.params, pad(np.asarray(prev_state, np.float32)),
                                       pad(np.asarray(action, np.float32)), pad(goals)))[:n]
        out = out.astype(np.float32).reshape(shape)
        return float(out) if shape == () else out
