"""Jittable replay buffers with brax's ``QueueBase`` interface.

``"brax"`` is :class:`brax.training.replay_buffers.UniformSamplingQueue` as is.
``"ring"`` (:class:`RingBuffer`) is a circular buffer with the same interface
(``init``, ``insert_internal``, ``sample_internal``, ``size``) written for the vmapped
case: brax's queue, once full, ``jnp.roll``s the whole storage on every insert, and under
``vmap`` its ``lax.cond(roll, ...)`` has a batched predicate, so the roll (a copy of the
entire buffer) is paid on *every* insert of every seed.  The ring buffer writes the new
rows in place (a scatter of ``num_envs`` rows) and samples uniformly, with replacement,
among the filled rows.  ``lapjax bench learner`` measures both (the ``replay`` rows);
the choice is a static config key ``replay``.

Both store transitions flattened to one float32 row (``ravel_pytree``), like brax.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import lapjax._brax  # noqa: F401  (first: brax import noise -> stderr)
from brax.training.replay_buffers import ReplayBufferState, UniformSamplingQueue
from jax import flatten_util


class RingBuffer:
    """Circular uniform-sampling replay of fixed capacity (FIFO overwrite)."""

    def __init__(self, max_replay_size: int, dummy_data_sample, sample_batch_size: int):
        self._flatten_fn = jax.vmap(lambda x: flatten_util.ravel_pytree(x)[0])
        flat, unflatten = flatten_util.ravel_pytree(dummy_data_sample)
        self._unflatten_fn = jax.vmap(unflatten)
        self._data_shape = (max_replay_size, len(flat))
        self._data_dtype = flat.dtype
        self._sample_batch_size = sample_batch_size

    def init(self, key) -> ReplayBufferState:
        # insert_position = next row to write; sample_position = number of filled rows
        return ReplayBufferState(
            data=jnp.zeros(self._data_shape, self._data_dtype),
            insert_position=jnp.zeros((), jnp.int32),
            sample_position=jnp.zeros((), jnp.int32),
            key=key,
        )

    def insert_internal(self, state: ReplayBufferState, samples,
                        keep=None) -> ReplayBufferState:
        """Write ``samples`` (leading axis: rows) at the insert position.  ``keep`` (a
        bool scalar, may be traced): where true the buffer is left as it was (the rows
        it would overwrite are written back, the positions stay)."""
        update = self._flatten_fn(samples)
        cap = self._data_shape[0]
        idx = (state.insert_position + jnp.arange(update.shape[0])) % cap
        added = jnp.int32(update.shape[0])
        if keep is not None:
            update = jnp.where(keep, state.data[idx], update)
            added = jnp.where(keep, 0, added)
        data = state.data.at[idx].set(update)
        return state.replace(
            data=data,
            insert_position=(state.insert_position + added) % cap,
            sample_position=jnp.minimum(state.sample_position + added, cap),
        )

    def revert(self, old: ReplayBufferState, new: ReplayBufferState, now, rows: int):
        """``old`` where ``now`` (a bool scalar, may be traced), else ``new``, for a
        ``new`` that is ``old`` plus one insert of ``rows`` rows: only those rows and
        the positions are selected, not the whole storage."""
        idx = (old.insert_position + jnp.arange(rows)) % self._data_shape[0]
        sel = lambda a, b: jnp.where(now, a, b)  # noqa: E731
        return new.replace(
            data=new.data.at[idx].set(sel(old.data[idx], new.data[idx])),
            insert_position=sel(old.insert_position, new.insert_position),
            sample_position=sel(old.sample_position, new.sample_position),
            key=sel(old.key, new.key))

    def sample_internal(self, state: ReplayBufferState):
        key, k = jax.random.split(state.key)
        idx = jax.random.randint(
            k, (self._sample_batch_size,), 0, jnp.maximum(state.sample_position, 1)
        )
        return state.replace(key=key), self._unflatten_fn(jnp.take(state.data, idx, axis=0))

    def size(self, state: ReplayBufferState):
        return state.sample_position


def make_buffer(kind: str, max_size: int, dummy, batch_size: int):
    """``kind``: "brax" (UniformSamplingQueue) or "ring" (:class:`RingBuffer`)."""
    if kind == "brax":
        return UniformSamplingQueue(max_size, dummy, batch_size)
    if kind == "ring":
        return RingBuffer(max_size, dummy, batch_size)
    raise ValueError(f"replay: got {kind!r}, allowed 'brax' or 'ring'")
