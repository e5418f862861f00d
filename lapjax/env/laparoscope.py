"""The planar telecentric mechanism environment (paper 4.1, 4.3, 4.4, 5.1) as a brax Env.

Each episode (``reset``) draws a lesion in a box inside the abdomen, plans it with the
jitted planner (infeasible draws are redrawn in a ``lax.while_loop``) and draws the
initial joints; each ``step`` adds the clipped, scaled action to the joints.  Termination
is completion (both distances within tolerance for ``hold_steps`` steps), truncation the
``episode_length``-th step; the env never auto-resets (the done step's ``State.obs`` is the
terminal observation, also in ``info["terminal_obs"]``).  ``episode_length=None`` hands the
step limit to brax's ``EpisodeWrapper`` (what the registry entry ``"laparoscope"`` builds).

Static choices (descriptor, reward, episode length, planner resolution) are
constructor arguments; everything tunable is an :class:`EnvParams` pytree leaf, so
``reset_fn``/``step_fn`` can be vmapped over params as well as over keys.  The episode in
full (the lesion box, the two completion readings, termination vs truncation, the brax
convention): docs/MODEL.md, "The episode in detail".
"""

from __future__ import annotations

import functools

import copy
import math

import jax
import jax.numpy as jnp
import lapjax._brax  # noqa: F401  (first: brax import noise -> stderr)
from brax import envs as brax_envs
from brax.envs.base import Env, State
from flax import struct

from lapjax.env import descriptors as _descriptors
from lapjax.model import kinematics
from lapjax.env import rewards as _rewards
from lapjax.errors import InputError
from lapjax.model.planner import PlannerParams, plan
from lapjax.env.task import MechState, Task, distance_bound, measure

_MIN_SCOPE_LENGTH = 1e-3  # m; below this the goal heading is ill-defined


@struct.dataclass
class EnvParams:
    """Tunable env parameters (all array leaves; vmappable / randomisable)."""

    planner: PlannerParams
    lesion_low: jax.Array  # (3,) m
    lesion_high: jax.Array  # (3,) m
    init_low: jax.Array  # initial joint angles lower bound (rad)
    init_high: jax.Array
    max_step: jax.Array  # rad per control step for each joint
    tol_fixed_point: jax.Array  # m
    tol_tip: jax.Array  # m
    hold_steps: jax.Array  # int32 consecutive on-target steps to complete
    success_bonus: jax.Array
    distance_weight: jax.Array
    on_target_bonus: jax.Array
    shaping_gamma: jax.Array
    step_cost: jax.Array
    action_cost: jax.Array  # every step: - action_cost * mean(a^2), a the clipped action

    @classmethod
    def create(
        cls,
        *,
        planner: PlannerParams | None = None,
        lesion_low=(-0.08, -0.08, 0.0),
        lesion_high=(0.08, 0.08, 0.08),
        init_low=-math.pi,
        init_high=math.pi,
        max_step=0.05,
        tol_fixed_point=0.005,
        tol_tip=0.005,
        hold_steps=1,
        success_bonus=10.0,
        distance_weight=1.0,
        on_target_bonus=1.0,
        shaping_gamma=0.9,
        step_cost=0.0,
        action_cost=0.0,
    ) -> "EnvParams":
        """Task defaults (5 mm, 0.05 rad/step, joints in [-pi, pi]^3, the paper patient; docs/MODEL.md)."""
        f = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
        return cls(
            planner=PlannerParams.paper() if planner is None else planner,
            lesion_low=f(lesion_low), lesion_high=f(lesion_high),
            init_low=f(init_low), init_high=f(init_high), max_step=f(max_step),
            tol_fixed_point=f(tol_fixed_point), tol_tip=f(tol_tip),
            hold_steps=jnp.asarray(hold_steps, jnp.int32), success_bonus=f(success_bonus),
            distance_weight=f(distance_weight), on_target_bonus=f(on_target_bonus),
            shaping_gamma=f(shaping_gamma), step_cost=f(step_cost),
            action_cost=f(action_cost),
        )


def task_from_points(links, base, incision3, lesion3, planner_feasible=True) -> Task:
    """The episode task for given base ``(2,)``, incision and lesion ``(3,)`` points.

    The goal pose puts o4 on ``proj(P_i)`` with heading ``proj(P_l) - proj(P_i)``;
    both IK branches are stored.  Used by reset (with the planner's points) and to
    build hand-made episodes in tests and plots.
    """
    links = jnp.asarray(links, jnp.float32)
    base = jnp.asarray(base, jnp.float32)
    incision3 = jnp.asarray(incision3, jnp.float32)
    lesion3 = jnp.asarray(lesion3, jnp.float32)
    incision, lesion2 = incision3[:2], lesion3[:2]
    offset = lesion2 - incision
    scope_length = jnp.linalg.norm(offset)
    heading = jnp.arctan2(offset[1], offset[0])
    ik = kinematics.inverse(incision, heading, base, links)
    feasible = jnp.asarray(planner_feasible) & ik.reachable & (scope_length > _MIN_SCOPE_LENGTH)
    return Task(
        lesion3=lesion3, incision3=incision3, base=base, lesion=lesion2, incision=incision,
        scope_length=scope_length, target_heading=heading, links=links,
        distance_norm=distance_bound(base, incision, links, scope_length),
        q_target=ik.q, feasible=feasible,
    )


@functools.partial(jax.jit, static_argnames=("n_azimuth", "curve"))
def _task_for_lesion(params: EnvParams, lesion, n_azimuth: int, curve: str) -> Task:
    """The task of one lesion: plan it, then the mechanism's goal.  Jitted so that its
    trace is made once per shape and reused: a program traces it several times (reset,
    task pool, evaluation; and again each time vmap batches a while_loop around it), and
    the planner's trace is most of a training program's trace time."""
    pp = params.planner
    res = plan(pp, lesion, n_azimuth=n_azimuth, curve=curve)
    links = jnp.stack([pp.a2, pp.a3, pp.a4])
    return task_from_points(links, res.base[:2], res.incision, res.lesion, res.feasible)


@functools.partial(jax.jit, static_argnames=("n_azimuth", "curve", "max_tries"))
def _sample_task(params: EnvParams, rng, n_azimuth: int, curve: str, max_tries: int) -> Task:
    """Draw a lesion and plan it, redrawing infeasible draws (at most ``max_tries``).
    Jitted, like :func:`_task_for_lesion`, so that a program tracing and batching it
    at several places (reset, task pool, evaluation) does so once."""

    def draw(key):
        return jax.random.uniform(key, (3,), jnp.float32, params.lesion_low, params.lesion_high)

    def task_of(lesion):
        return _task_for_lesion(params, lesion, n_azimuth, curve)

    def cond(c):
        i, _, task = c
        return (~task.feasible) & (i < max_tries)

    def body(c):
        i, key, _ = c
        key, sub = jax.random.split(key)
        return i + 1, key, task_of(draw(sub))

    # the planner is traced once (in the body); the carry starts as an all-zero,
    # infeasible placeholder, so the loop always runs at least one draw
    shapes = jax.eval_shape(task_of, params.lesion_low)
    init = (jnp.int32(0), rng, jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), shapes))
    return jax.lax.while_loop(cond, body, init)[2]


class LaparoscopeEnv(Env):
    """Brax env of the planar 3-R telecentric mechanism; see the module docstring."""

    def __init__(
        self,
        descriptor: str = "paper20",
        reward: str = "paper",
        episode_length: int | None = 600,
        params: EnvParams | None = None,
        *,
        n_azimuth: int = 720,
        curve: str = "exact",
        max_lesion_tries: int = 64,
    ):
        self._descriptor = _descriptors.get(descriptor)
        self._reward = _rewards.get(reward)
        if episode_length is not None and (not isinstance(episode_length, int) or episode_length < 1):
            raise InputError(f"episode_length: got {episode_length!r}, allowed a positive int or None")
        if curve not in ("exact", "ellipse"):
            raise InputError(f"curve: got {curve!r}, allowed 'exact' or 'ellipse'")
        if int(max_lesion_tries) < 1:
            raise InputError(f"max_lesion_tries: got {max_lesion_tries!r}, allowed >= 1")
        self.descriptor_name = descriptor
        self.reward_name = reward
        self.episode_length = episode_length
        self.n_azimuth = int(n_azimuth)
        self.curve = curve
        self.max_lesion_tries = int(max_lesion_tries)
        self.params = EnvParams.create() if params is None else params

    def with_episode_length(self, episode_length: int | None) -> "LaparoscopeEnv":
        """The same env (descriptor, reward, params, planner) with another step limit:
        training may truncate its episodes earlier than the evaluation horizon."""
        if episode_length == self.episode_length:
            return self
        if episode_length is not None and (not isinstance(episode_length, int) or episode_length < 1):
            raise InputError(f"episode_length: got {episode_length!r}, allowed a positive int or None")
        env = copy.copy(self)
        env.episode_length = episode_length
        return env

    # ------------------------------------------------------------------ brax API
    @property
    def observation_size(self) -> int:
        return self._descriptor.dim

    @property
    def action_size(self) -> int:
        return 3

    @property
    def backend(self) -> str:
        return "jax"

    def reset(self, rng: jax.Array) -> State:
        return self.reset_fn(self.params, rng)

    def step(self, state: State, action: jax.Array) -> State:
        return self.step_fn(self.params, state, action)

    # ------------------------------------------------------------------ pure core
    def sample_task(self, params: EnvParams, rng: jax.Array) -> Task:
        """Draw a lesion and plan it, redrawing infeasible draws inside jit."""
        return _sample_task(params, rng, self.n_azimuth, self.curve, self.max_lesion_tries)

    def observe(self, params: EnvParams, mech: MechState) -> jax.Array:
        """The descriptor's observation of a mechanism state."""
        return self._descriptor.fn(mech, measure(mech, params.tol_fixed_point, params.tol_tip))

    # ------------------------------------------------------------------ goals (HER)
    # The goal of an episode is the projected pair (P_i, P_l): where the fixed point and
    # the laparoscope tip must be.  Success and reward are functions of the achieved pair
    # (P_f, P_e) against it, which is what hindsight relabeling (lapjax.agents.her) needs.
    goal_size = 4

    def achieved_goal(self, mech: MechState) -> jax.Array:
        """``(P_f, P_e)`` (4,) of a mechanism state: the goal this pose achieves exactly."""
        task = mech.task
        pose = kinematics.forward(mech.q, task.base, task.links, task.scope_length)
        return jnp.concatenate([pose.fixed_point, pose.tip])

    def desired_goal(self, mech: MechState) -> jax.Array:
        """``(P_i, P_l)`` (4,), the projected incision and lesion of the episode."""
        return jnp.concatenate([mech.task.incision, mech.task.lesion])

    def with_goal(self, task: Task, goal: jax.Array) -> Task:
        """The task with its goal replaced by ``goal = (P_i', P_l')`` (projected points),
        built by :func:`task_from_points` exactly as ``reset`` builds one from the
        planner's points (same base, links; the heights of the original points are kept:
        they do not enter the planar task).  For a goal achieved by the mechanism the
        scope length ``|P_l' - P_i'|`` is the episode's own ``L``."""
        incision3 = jnp.concatenate([goal[:2], task.incision3[2:]])
        lesion3 = jnp.concatenate([goal[2:], task.lesion3[2:]])
        return task_from_points(task.links, task.base, incision3, lesion3, task.feasible)

    def goal_transition(self, params: EnvParams, mech: MechState, action: jax.Array,
                        goal: jax.Array, relabeled: jax.Array):
        """``(obs, next_obs, reward, terminal)`` of taking ``action`` in ``mech`` with the
        episode's goal replaced by ``goal``: the observation and :meth:`step_fn`'s result
        for the relabeled task.  A relabeled state starts its hold count at 0 (the count
        under the new goal is not stored), so relabeling is exact for ``hold_steps = 1``
        (the paper's reading; ``lapjax.train.presets`` refuses HER otherwise)."""
        task = jax.tree.map(lambda a, b: jnp.where(relabeled, a, b),
                            self.with_goal(mech.task, goal), mech.task)
        mech = mech.replace(task=task, hold=jnp.where(relabeled, 0, mech.hold).astype(jnp.int32))
        m = measure(mech, params.tol_fixed_point, params.tol_tip)
        obs = self._descriptor.fn(mech, m)
        zero = jnp.float32(0.0)
        state = State(pipeline_state=mech, obs=obs, reward=zero, done=zero,
                      metrics=self._metrics(m, zero),
                      info={"t": mech.t.astype(jnp.float32), "truncation": zero,
                            "success": zero, "terminal_obs": obs})
        nxt = self.step_fn(params, state, action)
        return obs, nxt.obs, nxt.reward, nxt.info["success"]

    def task_state(self, params: EnvParams, task: Task, q0: jax.Array) -> State:
        """The initial State for a given task and initial joints (used by reset and tests)."""
        mech = MechState(q=kinematics.wrap_angle(jnp.asarray(q0, jnp.float32)), t=jnp.int32(0),
                         hold=jnp.int32(0), task=task)
        m = measure(mech, params.tol_fixed_point, params.tol_tip)
        obs = self._descriptor.fn(mech, m)
        steps, _ = kinematics.min_steps(mech.q, task.incision, task.target_heading, task.base,
                                        task.links, params.max_step)
        bound = kinematics.lower_bound_steps(mech.q, task.incision, task.target_heading, task.base,
                                             task.links, task.scope_length, params.max_step,
                                             params.tol_fixed_point, params.tol_tip)
        zero = jnp.float32(0.0)
        info = {
            "t": zero,  # the env's own step counter (brax's EpisodeWrapper owns "steps")
            "truncation": zero,
            "success": zero,
            "task_feasible": task.feasible.astype(jnp.float32),
            "min_steps": steps.astype(jnp.float32),  # exact-pose steps (the IK controller's)
            "lower_bound_steps": bound.astype(jnp.float32),  # strict bound for completion
            "terminal_obs": obs,
        }
        return State(pipeline_state=mech, obs=obs, reward=zero, done=zero,
                     metrics=self._metrics(m, zero), info=info)

    def reset_fn(self, params: EnvParams, rng: jax.Array) -> State:
        k_task, k_q = jax.random.split(rng)
        task = self.sample_task(params, k_task)
        q0 = jax.random.uniform(k_q, (3,), jnp.float32, params.init_low, params.init_high)
        return self.task_state(params, task, q0)

    def step_fn(self, params: EnvParams, state: State, action: jax.Array) -> State:
        mech: MechState = state.pipeline_state
        prev = measure(mech, params.tol_fixed_point, params.tol_tip)
        a = jnp.clip(jnp.nan_to_num(jnp.asarray(action, jnp.float32), nan=0.0), -1.0, 1.0)
        q = kinematics.wrap_angle(mech.q + params.max_step * a)
        t = mech.t + 1
        nxt_mech = mech.replace(q=q, t=t)
        nxt = measure(nxt_mech, params.tol_fixed_point, params.tol_tip)
        hold = jnp.where(nxt.on_target, mech.hold + 1, 0).astype(jnp.int32)
        nxt_mech = nxt_mech.replace(hold=hold)
        success = hold >= params.hold_steps
        reward = self._reward(params, prev, nxt, success, success).astype(jnp.float32)
        # control effort, added to every reward (0 = the paper): discourages chattering
        reward = reward - params.action_cost * jnp.mean(a * a)
        obs = self._descriptor.fn(nxt_mech, nxt)
        successf = success.astype(jnp.float32)
        info = {**state.info, "success": successf, "terminal_obs": obs}
        if self.episode_length is None:
            done = successf  # brax's EpisodeWrapper truncates and owns steps/truncation
        else:
            truncation = ((t >= self.episode_length) & ~success).astype(jnp.float32)
            done = jnp.maximum(successf, truncation)
            info["truncation"] = truncation
            info["t"] = t.astype(jnp.float32)
        return state.replace(pipeline_state=nxt_mech, obs=obs, reward=reward, done=done,
                             metrics={**state.metrics, **self._metrics(nxt, successf)}, info=info)

    @staticmethod
    def _metrics(m, successf):
        return {
            "distance_fixed_point": m.d_fixed.astype(jnp.float32),
            "distance_tip": m.d_tip.astype(jnp.float32),
            "on_target": m.on_target.astype(jnp.float32),
            "success": successf,
        }


def _brax_factory(**kwargs) -> LaparoscopeEnv:
    """Registry entry: brax convention (the wrapper owns the step limit) by default."""
    kwargs.setdefault("episode_length", None)
    return LaparoscopeEnv(**kwargs)


brax_envs.register_environment("laparoscope", _brax_factory)
