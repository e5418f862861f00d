"""Analytic policy gradients through the env: how far differentiating the kinematics goes.

The env is pure JAX, so the return of a short window of steps is differentiable with
respect to the actor's weights through ``step_fn`` (joint update, forward kinematics,
distances, reward).  This probe trains a deterministic actor by that gradient alone (no
critic, no replay): ``envs`` envs roll ``T`` steps from where the last window ended, the
loss is minus the mean window return, one clipped Adam step per window; an env that
succeeded or reached 600 steps restarts on a fresh planned lesion.  Every ``every``
windows it evaluates the actor on 1,000 lesions of ``lesion_seed`` (the default task,
600 steps) and prints success, median steps to target and their median ratio to the IK
minimum, with env steps (``envs`` x ``T`` per window) and training seconds, compile
apart.  Results and what they mean: docs/results/cheap_learning.md §3.

    python benchmarks/apg_probe.py T=64 lr=1e-3 iters=1000 every=200

``loss``: ``reward`` (the env's reward, default ``log``), or a surrogate of the two
distances in tolerance units d1, d2: ``hinge`` (relu(d - 0.8)), ``hingelog``
(log1p(relu(d - 0.8))), ``sqrt``; ``wfp`` weighs the fixed-point distance d1 in them.
The success bonus has no gradient, so the actor only sees the distances, unless:

* ``arrive=c``: minus ``c`` per step of the arrival time, interpolated between the last
  step off target and the first on it (``k + g_k / (g_k - g_{k+1})``, ``g`` = max(d1, d2)
  - 1), which gives the arrival (the bonus) a gradient; envs still travelling at the
  window end count as arriving at ``T``; ``shape`` scales the distance surrogate beside it;
* ``newton=c``: minus ``c / 10`` per step of the joint distance of the Gauss-Newton step
  onto the goal pose, in control steps (``pn``-norm; the Jacobian of (P_f - P_i,
  P_e - P_l) held fixed), a time-to-go estimate from the kinematics alone (no IK).

``head``: ``tanh`` per joint, or ``box`` (x / max(1, max|x|): the direction kept, the
largest joint at full speed once the output reaches 1).
"""

from __future__ import annotations

import sys
import time

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from lapjax.env.laparoscope import LaparoscopeEnv
from lapjax.model import kinematics
from lapjax.train.evaluation import eval_keys, evaluate_policy, summarize_eval

DEFAULTS = {"envs": 64, "T": 32, "hidden": 64, "lr": 1e-3, "iters": 400, "every": 50,
            "reward": "log", "loss": "reward", "seed": 0, "cost": 0.05, "desc": "fine",
            "lesion_seed": 0, "clip": 1.0, "head": "tanh", "wfp": 1.0,
            "arrive": 0.0, "shape": 1.0,
            "newton": 0.0, "pn": 2.0}


class Actor(nn.Module):
    hidden: int
    head: str = "tanh"

    @nn.compact
    def __call__(self, x):
        for _ in range(2):
            x = nn.relu(nn.Dense(self.hidden)(x))
        small = nn.initializers.variance_scaling(1e-2, "fan_in", "uniform")
        x = nn.Dense(3, kernel_init=small)(x)
        if self.head == "box":  # the direction kept, the largest joint at full speed once |x| >= 1
            return x / jnp.maximum(1.0, jnp.max(jnp.abs(x), axis=-1, keepdims=True))
        return jnp.tanh(x)


def _surrogate(kind: str, s2, wfp: float = 1.0) -> jax.Array:
    d1 = wfp * s2.metrics["distance_fixed_point"] / 0.005
    d2 = s2.metrics["distance_tip"] / 0.005
    if kind == "reward":
        return s2.reward
    if kind == "hinge":
        return -(jax.nn.relu(d1 - 0.8) + jax.nn.relu(d2 - 0.8)) / 50
    if kind == "hingelog":
        return -(jnp.log1p(jax.nn.relu(d1 - 0.8)) + jnp.log1p(jax.nn.relu(d2 - 0.8))) / 10
    if kind == "sqrt":
        return -(jnp.sqrt(d1 + 1e-3) + jnp.sqrt(d2 + 1e-3)) / 10
    raise SystemExit(f"loss: got {kind!r}, allowed reward, hinge, hingelog, sqrt")


def main(argv: list[str]) -> None:
    a = dict(DEFAULTS)
    for item in argv:
        k, _, v = item.partition("=")
        if k not in a:
            raise SystemExit(f"{k}: unknown, allowed {', '.join(a)}")
        a[k] = type(DEFAULTS[k])(v)
    n, T = a["envs"], a["T"]
    env = LaparoscopeEnv(descriptor=a["desc"], reward=a["reward"], episode_length=600)
    params = env.params.replace(action_cost=jnp.float32(a["cost"]))
    pi = Actor(a["hidden"], a["head"])
    opt = optax.chain(optax.clip_by_global_norm(a["clip"]), optax.adam(a["lr"]))
    v_reset = jax.vmap(env.reset_fn, in_axes=(None, 0))
    v_step = jax.vmap(env.step_fn, in_axes=(None, 0, 0))

    def where(m, x, y):
        return jax.tree.map(lambda u, v: jnp.where(m.reshape(m.shape + (1,) * (u.ndim - 1)), u, v),
                            x, y)

    def newton_steps(st):
        """Joint distance of the Gauss-Newton step onto the goal pose, in control steps.

        e(q) = (P_f - P_i, P_e - P_l); with J = de/dq held fixed (stop_gradient), the
        step is d = (J'J + eps)^-1 J' e(q), so the gradient of |d| w.r.t. q is that of a
        norm of the joint displacement: descending it moves straight in joint space.
        """
        mech = st.pipeline_state
        task = mech.task

        def err(q):
            pose = kinematics.forward(q, task.base, task.links, task.scope_length)
            return jnp.concatenate([pose.fixed_point - task.incision, pose.tip - task.lesion])

        e = err(mech.q)
        J = jax.lax.stop_gradient(jax.jacfwd(err)(jax.lax.stop_gradient(mech.q)))
        d = jnp.linalg.solve(J.T @ J + 1e-6 * jnp.eye(3), J.T @ e)
        return jnp.linalg.norm(d + 1e-9, ord=a["pn"]) / 0.05

    v_newton = jax.vmap(newton_steps)

    def gap(st):  # > 0 off target, <= 0 on target (tolerance units)
        return jnp.maximum(st.metrics["distance_fixed_point"], st.metrics["distance_tip"]) / 0.005 - 1

    def loss(w, s):
        def body(c, k):
            s, alive = c
            s2 = v_step(params, s, pi.apply(w, s.obs))
            r = a["shape"] * _surrogate(a["loss"], s2, a["wfp"])
            if a["newton"]:
                r = r - a["newton"] * v_newton(s2) / 10
            # the arrival time, interpolated between the last step off and the first on
            # target: its gradient is the success bonus's (minus arrive per step of delay)
            g0, g1 = gap(s), gap(s2)
            frac = g0 / jnp.maximum(g0 - g1, 1e-3)
            arrived = s2.info["success"] > 0.5
            r = r - a["arrive"] * jnp.where(arrived, k + jnp.clip(frac, 0.0, 1.0), 0.0)
            r = jnp.where(alive, r, 0.0)
            return (s2, alive & (s2.done < 0.5)), r

        (end, alive), rs = jax.lax.scan(body, (s, jnp.ones(n, bool)), jnp.arange(T, dtype=jnp.float32))
        # envs still on their way at the window end: counted as arriving at T (no gradient)
        rs = rs.at[-1].add(-a["arrive"] * jnp.where(alive, T, 0.0))
        return -rs.sum(0).mean(), (jax.lax.stop_gradient(end), alive)

    @jax.jit
    def window(w, o, s, key):
        (value, (end, alive)), g = jax.value_and_grad(loss, has_aux=True)(w, s)
        u, o = opt.update(g, o, w)
        s = where(alive, end, v_reset(params, jax.random.split(key, n)))
        return optax.apply_updates(w, u), o, s, value

    ek = eval_keys(a["lesion_seed"], 1000)
    evaluate = jax.jit(lambda w: evaluate_policy(env, params, lambda st: pi.apply(w, st.obs),
                                                 ek, 600))
    key = jax.random.PRNGKey(a["seed"])
    k_pi, k_env, key = jax.random.split(key, 3)
    s = v_reset(params, jax.random.split(k_env, n))
    w = pi.init(k_pi, s.obs[:1])
    o = opt.init(w)
    t0 = time.perf_counter()
    c_window = window.lower(w, o, s, key).compile()
    c_eval = evaluate.lower(w).compile()
    print(f"compile {time.perf_counter() - t0:.1f} s", flush=True)
    train_s, steps = 0.0, 0
    for i in range(1, a["iters"] + 1):
        key, k = jax.random.split(key)
        t = time.perf_counter()
        w, o, s, value = jax.block_until_ready(c_window(w, o, s, k))
        train_s += time.perf_counter() - t
        steps += n * T
        if i % a["every"] == 0:
            r = summarize_eval(jax.device_get(c_eval(w)))
            print(f"windows {i} env_steps {steps} train_s {train_s:.1f} "
                  f"success {r['success_rate']:.3f} "
                  f"median_steps {r.get('median_steps_to_target', float('nan'))} "
                  f"median_ratio_to_ik {r.get('median_ratio_to_min', float('nan')):.3f}", flush=True)
    # where the time goes on the way in: action size and distances along 200 episodes
    s0 = v_reset(params, ek[:200])

    def follow(s, _):
        act = pi.apply(w, s.obs)
        s2 = v_step(params, s, act)
        return s2, (jnp.abs(act), s2.metrics["distance_fixed_point"], s2.metrics["distance_tip"])

    _, (act, d1, d2) = jax.jit(lambda s: jax.lax.scan(follow, s, None, 80))(s0)
    act, d1, d2 = np.asarray(act), np.asarray(d1) * 1e3, np.asarray(d2) * 1e3
    at = (0, 10, 20, 40, 60)
    print("mean |action| at steps", at, [round(float(act[t].mean()), 2) for t in at])
    print("median |P_f P_i|, |P_e P_l| (mm) at steps", at,
          [(round(float(np.median(d1[t])), 1), round(float(np.median(d2[t])), 1)) for t in at])


if __name__ == "__main__":
    main(sys.argv[1:])
