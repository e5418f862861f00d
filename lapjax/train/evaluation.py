"""Evaluation: the deterministic policy on a fixed lesion set, vs the kinematic baseline.

``evaluate_policy`` plays ``act(states) -> actions`` (batched, deterministic) from
``env.reset_fn`` of every lesion key until every episode is done or the step limit,
inside one ``lax.while_loop`` (jittable, vmappable over runs).  Per lesion it returns
success, steps to target (episode length; the step limit when not reached), total
reward and the kinematic baseline's minimum step count of that reset state
(:func:`lapjax.model.kinematics.min_steps`, via ``State.info["min_steps"]``).
``summarize_eval`` turns that into success rate, median/p90 steps to target over the
successful episodes and the median/p90 of their per-lesion ratio to the minimum.

The fixed lesion set is ``eval_keys(lesion_seed, n)``: keys split from
``fold_in(PRNGKey(lesion_seed), EVAL_SALT)``.  Training keys descend from
``PRNGKey(seed)`` by ``split`` only, so no training key is one of these.
"""

from __future__ import annotations

import math
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

Array = jax.Array
PyTree = Any

#: fold_in salt that separates evaluation lesion keys from every training key
EVAL_SALT = 0x0E5A1


class EvalOut(NamedTuple):
    """Per-lesion outcome of a deterministic evaluation (leading axis: lesion)."""

    success: Array
    steps: Array
    total_reward: Array
    min_steps: Array  # kinematic baseline minimum (NaN where the env gives none)


def _where_tree(mask: Array, a: PyTree, b: PyTree) -> PyTree:
    def sel(x, y):
        m = mask.reshape(mask.shape + (1,) * (x.ndim - mask.ndim))
        return jnp.where(m, x, y)

    return jax.tree.map(sel, a, b)


def min_steps_fn(env):
    """The env's kinematic-baseline minimum steps of a reset state, if it offers one:
    ``env.min_steps(params, state)``, else ``State.info["min_steps"]`` (LaparoscopeEnv,
    from :func:`lapjax.model.kinematics.min_steps`), else None."""
    if hasattr(env, "min_steps"):
        return env.min_steps
    return lambda params, state: state.info.get("min_steps", jnp.float32(jnp.nan))


def evaluate_policy(env, params, act: Callable, lesion_keys: Array, episode_length: int,
                    get_min_steps: Callable | None = None) -> EvalOut:
    """Roll ``act`` (batched states -> actions) from each lesion key's reset."""
    v_reset = jax.vmap(env.reset_fn, in_axes=(None, 0))
    v_step = jax.vmap(env.step_fn, in_axes=(None, 0, 0))
    get_min_steps = get_min_steps or min_steps_fn(env)
    s0 = v_reset(params, lesion_keys)
    m = lesion_keys.shape[0]
    min_steps = jax.vmap(get_min_steps, in_axes=(None, 0))(params, s0).astype(jnp.float32)

    def cond(c):
        t, _, _, _, _, active = c
        return jnp.logical_and(t < episode_length, jnp.any(active))

    def body(c):
        t, s, ret, steps, succ, active = c
        s2 = v_step(params, s, act(s))
        ret = ret + jnp.where(active, s2.reward, 0.0)
        steps = steps + active.astype(jnp.int32)
        succ = jnp.logical_or(succ, jnp.logical_and(active, s2.info["success"] > 0.5))
        active = jnp.logical_and(active, s2.done < 0.5)
        s = _where_tree(active, s2, s)
        return t + 1, s, ret, steps, succ, active

    c0 = (jnp.zeros((), jnp.int32), s0, jnp.zeros((m,), jnp.float32),
          jnp.zeros((m,), jnp.int32), jnp.zeros((m,), bool), jnp.ones((m,), bool))
    _, _, ret, steps, succ, _ = jax.lax.while_loop(cond, body, c0)
    return EvalOut(succ, steps, ret, min_steps)


def eval_keys(lesion_seed: int, n: int) -> Array:
    """The fixed evaluation lesion set: keys from ``fold_in(PRNGKey(seed), EVAL_SALT)``.

    Training keys descend from ``PRNGKey(seed)`` by ``split`` only, never through this
    fold_in, so evaluation lesions are not drawn from any training key.
    """
    return jax.random.split(jax.random.fold_in(jax.random.PRNGKey(lesion_seed), EVAL_SALT), n)


def summarize_runs(out: EvalOut, n_runs: int) -> list[dict]:
    """:func:`summarize_eval` of each run of a vmapped evaluation (leading axis: runs)."""
    return [summarize_eval(jax.tree.map(lambda x: x[r], out)) for r in range(n_runs)]


def summarize_eval(out: EvalOut) -> dict:
    """Host-side statistics of one run's EvalOut (NumPy arrays)."""
    import numpy as np

    succ = np.asarray(out.success, bool)
    steps = np.asarray(out.steps, np.float64)
    ms = np.asarray(out.min_steps, np.float64)
    res = {
        "n": int(succ.size),
        "success_rate": float(succ.mean()),
        "mean_total_reward": float(np.mean(out.total_reward)),
    }
    if succ.any():
        s = steps[succ]
        res["median_steps_to_target"] = float(np.median(s))
        res["p90_steps_to_target"] = float(np.percentile(s, 90))
        m = ms[succ]
        ok = np.isfinite(m) & (m > 0)
        if ok.any():
            r = s[ok] / m[ok]
            res["median_min_steps"] = float(np.median(m[ok]))
            res["median_ratio_to_min"] = float(np.median(r))
            res["p90_ratio_to_min"] = float(np.percentile(r, 90))
        else:
            res.update(median_min_steps=math.nan, median_ratio_to_min=math.nan,
                       p90_ratio_to_min=math.nan)
    else:
        res.update(median_steps_to_target=math.nan, p90_steps_to_target=math.nan,
                   median_min_steps=math.nan, median_ratio_to_min=math.nan,
                   p90_ratio_to_min=math.nan)
    return res


