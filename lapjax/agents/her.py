"""Hindsight experience replay, "future" strategy (Andrychowicz et al. 2017), jitted.

The positioning task is goal-conditioned: the goal is the projected pair (incision P_i,
lesion P_l), and success and reward are functions of where the fixed point and the tip
*are* (P_f, P_e) against it, so a transition that missed its goal is also a correct
transition for a goal the mechanism reached later in the same episode.  With probability
``her_ratio`` a sampled transition gets such a goal, and its observation, reward and
termination are *recomputed by the env* for it (``env.goal_transition``), so no reward
formula is written twice.  The buffer is time-major, ``(capacity // num_envs, num_envs,
row)``, every slot tagged with its env's episode id; sampling is uniform with replacement.
How the storage keeps each episode in order and how the new goal is drawn:
docs/MODEL.md, "Hindsight relabeling in detail".
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct
from jax import flatten_util

from lapjax.agents.ddpg import Transition

Array = jax.Array
PyTree = Any


class HERRow(NamedTuple):
    """One stored step: the pre-step mechanism state, the action, the achieved goal."""

    mech: PyTree
    action: Array


@struct.dataclass
class HERState:
    data: Array  # (slots, num_envs, D) float32, flattened HERRow
    achieved: Array  # (slots, num_envs, goal_size) achieved goal after the step
    ep_id: Array  # (slots, num_envs) int32 episode id; -1 = never written
    ep_count: Array  # (num_envs,) int32 current episode id of each env
    pos: Array  # () int32 next slot to write
    filled: Array  # () int32 number of written slots (<= slots)
    key: Array


class HERSample(NamedTuple):
    rows: HERRow  # (batch, ...)
    goal: Array  # (batch, goal_size) the chosen future achieved goal
    relabeled: Array  # (batch,) bool
    slot: Array  # (batch,) sampled slot (for tests)
    env: Array  # (batch,) sampled env
    goal_slot: Array  # (batch,) slot whose achieved goal was taken


class HERReplay:
    """Time-major replay with in-jit "future" goal relabeling; see the module docstring."""

    def __init__(self, max_replay_size: int, num_envs: int, dummy_row: HERRow,
                 goal_size: int, batch_size: int, window: int):
        self.slots = max_replay_size // num_envs
        # validated at the boundary (lapjax.train.settings); this names the settings row
        assert self.slots >= 2 * window + 1, (
            "settings row buffer_size: >= (2 * episode_length + 1) * num_envs with replay her")
        flat, self._unflatten = flatten_util.ravel_pytree(dummy_row)
        self.row_size = flat.shape[0]
        self.num_envs, self.goal_size = num_envs, goal_size
        self.batch_size, self.window = batch_size, window

    def init(self, key: Array) -> HERState:
        s, n = self.slots, self.num_envs
        return HERState(
            data=jnp.zeros((s, n, self.row_size), jnp.float32),
            achieved=jnp.zeros((s, n, self.goal_size), jnp.float32),
            ep_id=jnp.full((s, n), -1, jnp.int32),
            ep_count=jnp.zeros((n,), jnp.int32),
            pos=jnp.zeros((), jnp.int32), filled=jnp.zeros((), jnp.int32), key=key)

    def insert(self, state: HERState, rows: HERRow, achieved: Array, done: Array,
               keep: Array | None = None) -> HERState:
        """Write one step of every env (leading axis num_envs); ``done`` ends episodes.
        ``keep`` (a bool scalar, may be traced): where true the buffer is left as it was
        (the slot it would overwrite is written back, the positions stay)."""
        flat = jax.vmap(lambda r: flatten_util.ravel_pytree(r)[0])(rows).astype(jnp.float32)
        achieved = achieved.astype(jnp.float32)
        p = state.pos
        ep_id, ended, step = state.ep_count, (done > 0.5).astype(jnp.int32), 1
        if keep is not None:
            flat = jnp.where(keep, state.data[p], flat)
            achieved = jnp.where(keep, state.achieved[p], achieved)
            ep_id = jnp.where(keep, state.ep_id[p], ep_id)
            ended = jnp.where(keep, 0, ended)
            step = jnp.where(keep, 0, 1)
        return state.replace(
            data=state.data.at[p].set(flat),
            achieved=state.achieved.at[p].set(achieved),
            ep_id=state.ep_id.at[p].set(ep_id),
            ep_count=state.ep_count + ended,
            pos=(p + step) % self.slots,
            filled=jnp.minimum(state.filled + step, self.slots))

    def revert(self, old: HERState, new: HERState, now: Array) -> HERState:
        """``old`` where ``now`` (a bool scalar, may be traced), else ``new``, for a
        ``new`` that is ``old`` plus one :meth:`insert`: the written slot and the
        counters are selected, not the whole storage."""
        p = old.pos
        sel = lambda a, b: jnp.where(now, a, b)  # noqa: E731
        return new.replace(
            data=new.data.at[p].set(sel(old.data[p], new.data[p])),
            achieved=new.achieved.at[p].set(sel(old.achieved[p], new.achieved[p])),
            ep_id=new.ep_id.at[p].set(sel(old.ep_id[p], new.ep_id[p])),
            ep_count=sel(old.ep_count, new.ep_count), pos=sel(old.pos, new.pos),
            filled=sel(old.filled, new.filled), key=sel(old.key, new.key))

    def sample(self, state: HERState, her_ratio: Array) -> tuple[HERState, HERSample]:
        key, k_slot, k_env, k_off, k_rel = jax.random.split(state.key, 5)
        b = self.batch_size
        slot = jax.random.randint(k_slot, (b,), 0, jnp.maximum(state.filled, 1))
        env = jax.random.randint(k_env, (b,), 0, self.num_envs)
        own = state.ep_id[slot, env]
        later = self._later_steps(state.ep_id, slot, env, own)
        off = jnp.floor(jax.random.uniform(k_off, (b,)) * (later + 1)).astype(jnp.int32)
        goal_slot = (slot + jnp.minimum(off, later)) % self.slots
        rows = jax.vmap(self._unflatten)(state.data[slot, env])
        sample = HERSample(rows=rows, goal=state.achieved[goal_slot, env],
                           relabeled=jax.random.uniform(k_rel, (b,)) < her_ratio,
                           slot=slot, env=env, goal_slot=goal_slot)
        return state.replace(key=key), sample

    def _later_steps(self, ep_id: Array, slot: Array, env: Array, own: Array) -> Array:
        """How many slots after ``slot`` hold the same episode of ``env``.

        An episode's steps are consecutive slots (it is at most ``window`` steps long and
        the ring holds more than twice that), so ``ep_id[slot + j] == own`` holds exactly
        for ``j = 1 .. later``: a binary search finds ``later`` with ``ceil(log2(window +
        1))`` gathers per row instead of counting the matches over the whole window (the
        same number, faster: measured in docs/results/cheap_learning/01_profile.md)."""
        lo = jnp.zeros_like(slot)
        for k in reversed(range(max(1, int(self.window).bit_length()))):
            cand = lo + (1 << k)
            hit = (cand <= self.window) & (ep_id[(slot + cand) % self.slots, env] == own)
            lo = jnp.where(hit, cand, lo)
        return lo

    def size(self, state: HERState) -> Array:
        return state.filled * self.num_envs


def dummy_row(env, params) -> HERRow:
    """A zero HERRow of the env's shapes (no reset is run)."""
    shapes = jax.eval_shape(env.reset_fn, params, jax.random.PRNGKey(0)).pipeline_state
    mech = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), shapes)
    return HERRow(mech=mech, action=jnp.zeros((env.action_size,), jnp.float32))


def transitions(env, params, sample: HERSample) -> Transition:
    """The learner's batch: every sampled row's transition recomputed by the env, for
    the relabeled goal where ``sample.relabeled`` and for the episode's own goal
    elsewhere (``discount_mask`` = 0 on completion, as in the training loop)."""
    obs, next_obs, reward, success = jax.vmap(
        env.goal_transition, in_axes=(None, 0, 0, 0, 0))(
        params, sample.rows.mech, sample.rows.action, sample.goal, sample.relabeled)
    return Transition(obs=obs, action=sample.rows.action, reward=reward.astype(jnp.float32),
                      next_obs=next_obs, discount_mask=1.0 - success.astype(jnp.float32))


def nstep_transitions(env, params, replay: HERReplay, state: HERState, sample: HERSample,
                      n: int, gamma: Array) -> Transition:
    """n-step returns over the stored episode, for the goal of :func:`transitions`.

    For a sampled slot ``t`` and its goal ``g`` (relabeled or the episode's own), the
    env recomputes the transitions of slots ``t .. t + n - 1`` *for g* (so a hindsight
    goal gets its own rewards all along the way), and the batch row is the n-step
    transition ``(o_t, a_t, R, o_{t+m})`` with ``R = sum_{k<m} gamma^k r_k``.  ``m <= n``
    stops early at the first completion for ``g`` (no bootstrap: ``discount_mask`` 0)
    and at the last slot of the episode that is stored (a time limit or an episode still
    running: bootstrapped from that step's next observation).  The critic's target
    ``r + gamma * discount_mask * Q'(next_obs)`` then is ``R + gamma^m Q'(o_{t+m})``
    because ``discount_mask`` carries ``gamma^(m-1)``.  The return is uncorrected
    (Peng's / "uncorrected n-step", as in Rainbow and D4PG): the later actions are the
    behaviour policy's, a bias that is small for small ``n``.  ``n = 1`` is exactly
    :func:`transitions`."""
    k = jnp.arange(n)
    slots = (sample.slot[:, None] + k[None]) % replay.slots  # (b, n)
    envs = sample.env[:, None]
    own = state.ep_id[sample.slot, sample.env]
    same_ep = state.ep_id[slots, envs] == own[:, None]
    rows = jax.vmap(jax.vmap(replay._unflatten))(state.data[slots, envs])
    step = jax.vmap(jax.vmap(env.goal_transition, in_axes=(None, 0, 0, None, None)),
                    in_axes=(None, 0, 0, 0, 0))
    obs, next_obs, reward, success = step(params, rows.mech, rows.action, sample.goal,
                                          sample.relabeled)
    success = success.astype(jnp.float32)
    done_before = jnp.cumsum(success, axis=1) - success  # completions before step k
    # a prefix of the steps: step 0 always (its own episode, nothing completed before it)
    use = jnp.cumprod((same_ep & (done_before < 0.5)).astype(jnp.float32), axis=1)
    m = jnp.sum(use, axis=1).astype(jnp.int32)  # 1 .. n steps used
    disc = gamma ** k.astype(jnp.float32)
    # the slots past the episode (or never written: all-zero rows, whose task has
    # distance_norm 0) may hold a NaN reward and 0 * NaN is NaN: the unused rewards are
    # selected away first (a select on the reward keeps the product's arithmetic and bits)
    ret = jnp.sum(use * disc[None] * jnp.where(use > 0.5, reward.astype(jnp.float32), 0.0),
                  axis=1)
    last = m - 1
    rows_b = jnp.arange(obs.shape[0])
    mask = (1.0 - success[rows_b, last]) * gamma ** last.astype(jnp.float32)
    return Transition(obs=obs[:, 0], action=rows.action[:, 0], reward=ret,
                      next_obs=next_obs[rows_b, last], discount_mask=mask)
