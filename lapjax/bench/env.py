"""``lapjax bench env``: environment steps per second, three implementations, one run.

(a) ``jax``: the jitted :class:`lapjax.env.laparoscope.LaparoscopeEnv` step, vmapped over N
    envs and iterated ``--steps`` times inside one ``lax.scan`` (N: :func:`default_sizes`);
(b) ``numpy-vec``: the same step (joint update, FK, distances, hold counter,
    completion/truncation, ``paper`` reward, ``paper20`` observation) written as
    NumPy array code over the N envs, one Python iteration per step;
(c) ``python-loop``: a per-env Python/NumPy object with a ``step(action)`` method, in
    the style of the pyglet arm tutorial the paper's env descends from, looped over
    the envs one by one (``--loop-envs`` envs).

All three step the same tasks with the same fixed per-env actions, the NumPy versions are
checked against the jax result, and reset is not timed.  Rates are env steps per second
(N x steps / wall time, best of ``--repeats``); ratios compare (a) with (b) at equal N and
(a) with (c).  The sizes, ``RESET_MAX`` and the check: docs/CONTRACTS.md, "Benchmarks".
"""

from __future__ import annotations

import argparse
import platform
import sys
import time

import numpy as np

from lapjax import jsonout
from lapjax.errors import InputError

DEFAULT_SIZES = (1, 64, 1024, 4096, 16384)
ACCELERATOR_SIZES = (1, 64, 1024, 16384, 131072, 1048576)
RESET_MAX = 16384


def default_sizes(backend: str) -> tuple[int, ...]:
    """The env counts measured by default on a backend ("cpu", "gpu", "tpu")."""
    return DEFAULT_SIZES if backend == "cpu" else ACCELERATOR_SIZES


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--sizes", default=None,
                   help="comma-separated env counts (default 1,64,1024,4096,16384 on a CPU, "
                        "1,64,1024,16384,131072,1048576 on an accelerator)")
    p.add_argument("--steps", type=int, default=200, help="steps per timed scan / loop (default 200)")
    p.add_argument("--loop-envs", type=int, default=64, help="envs for the per-env Python loop (default 64)")
    p.add_argument("--numpy-max", type=int, default=16384, help="largest N for numpy-vec (default 16384)")
    p.add_argument("--repeats", type=int, default=3, help="timed repeats, best kept (default 3)")
    p.add_argument("--json", nargs="?", const="-", default=None, metavar="PATH",
                   help="write the results as JSON to PATH (or stdout with no PATH)")


def _parse_sizes(text: str) -> list[int]:
    try:
        sizes = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        sizes = []
    if not sizes or any(n < 1 for n in sizes):
        raise InputError(f"--sizes: got {text!r}, allowed comma-separated positive integers, e.g. 1,64,1024")
    return sizes


# ----------------------------------------------------------------------------- NumPy versions


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


class NumpyVecEnv:
    """(b) the env step as vectorised NumPy over N envs (float32, like the jax env)."""

    def __init__(self, q, t, hold, base, incision, lesion, scope, heading, links, norm, params, episode_length):
        f = lambda x: np.array(x, np.float32)  # noqa: E731
        self.q, self.t, self.hold = f(q), np.array(t, np.int32), np.array(hold, np.int32)
        self.base, self.incision, self.lesion = f(base), f(incision), f(lesion)
        self.scope, self.heading, self.links, self.norm = f(scope), f(heading), f(links), f(norm)
        self.max_step = np.float32(params.max_step)
        self.tol_f, self.tol_e = np.float32(params.tol_fixed_point), np.float32(params.tol_tip)
        self.hold_steps, self.bonus = int(params.hold_steps), np.float32(params.success_bonus)
        self.weight = np.float32(params.distance_weight)
        self.episode_length = episode_length

    def step(self, action):
        a = np.clip(np.nan_to_num(action), -1.0, 1.0)
        self.q = _wrap(self.q + self.max_step * a).astype(np.float32)
        self.t = self.t + 1
        c = np.cumsum(self.q, axis=1)
        cs, sn = np.cos(c), np.sin(c)
        o2 = self.base + self.links[:, 0:1] * np.stack([cs[:, 0], sn[:, 0]], 1)
        o3 = o2 + self.links[:, 1:2] * np.stack([cs[:, 1], sn[:, 1]], 1)
        u = np.stack([cs[:, 2], sn[:, 2]], 1)
        pf = o3 + self.links[:, 2:3] * u
        pe = pf + self.scope[:, None] * u
        d_f = np.linalg.norm(pf - self.incision, axis=1)
        d_e = np.linalg.norm(pe - self.lesion, axis=1)
        on = (d_f < self.tol_f) & (d_e < self.tol_e)
        self.hold = np.where(on, self.hold + 1, 0)
        success = self.hold >= self.hold_steps
        trunc = (self.t >= self.episode_length) & ~success
        done = success | trunc
        reward = np.where(success, self.bonus, -self.weight * np.clip((d_f + d_e) / self.norm, 0, 1))
        reach = self.links.sum(1, keepdims=True)
        rel = lambda p: (p - self.base) / reach  # noqa: E731
        obs = np.concatenate([
            self.q / np.pi, d_f[:, None] / reach, d_e[:, None] / reach, on[:, None].astype(np.float32),
            rel(o2), rel(o3), rel(pf), rel(pe), (self.incision - pf) / reach, (self.lesion - pe) / reach,
            np.stack([np.cos(self.heading), np.sin(self.heading)], 1),
        ], axis=1)
        return obs, reward, done


class TutorialArmEnv:
    """(c) one env as a Python object, pyglet-tutorial style (per-env NumPy on tiny arrays)."""

    def __init__(self, q, base, incision, lesion, scope, heading, links, norm, params, episode_length):
        self.q = np.array(q, np.float64)
        self.base, self.incision, self.lesion = (np.array(v, np.float64) for v in (base, incision, lesion))
        self.scope, self.heading, self.norm = float(scope), float(heading), float(norm)
        self.links = np.array(links, np.float64)
        self.max_step = float(params.max_step)
        self.tol_f, self.tol_e = float(params.tol_fixed_point), float(params.tol_tip)
        self.hold_steps, self.bonus = int(params.hold_steps), float(params.success_bonus)
        self.episode_length = episode_length
        self.t = 0
        self.on_goal = 0

    def step(self, action):
        action = np.clip(action, -1.0, 1.0)
        self.q = _wrap(self.q + self.max_step * action)
        self.t += 1
        a2, a3, a4 = self.links
        q1, q12, q123 = np.cumsum(self.q)
        o2 = self.base + a2 * np.array([np.cos(q1), np.sin(q1)])
        o3 = o2 + a3 * np.array([np.cos(q12), np.sin(q12)])
        u = np.array([np.cos(q123), np.sin(q123)])
        pf = o3 + a4 * u
        pe = pf + self.scope * u
        d_f = np.sqrt(np.sum((pf - self.incision) ** 2))
        d_e = np.sqrt(np.sum((pe - self.lesion) ** 2))
        r = -min((d_f + d_e) / self.norm, 1.0)
        done = False
        if d_f < self.tol_f and d_e < self.tol_e:
            self.on_goal += 1
            if self.on_goal >= self.hold_steps:
                r = self.bonus
                done = True
        else:
            self.on_goal = 0
        if self.t >= self.episode_length:
            done = True
        reach = a2 + a3 + a4
        s = np.concatenate((self.q / np.pi, [d_f / reach, d_e / reach, 1.0 if self.on_goal else 0.0],
                            (o2 - self.base) / reach, (o3 - self.base) / reach, (pf - self.base) / reach,
                            (pe - self.base) / reach, (self.incision - pf) / reach, (self.lesion - pe) / reach,
                            [np.cos(self.heading), np.sin(self.heading)]))
        return s, r, done


def _task_arrays(states):
    mech = states.pipeline_state
    task = mech.task
    g = lambda x: np.asarray(x)  # noqa: E731
    return dict(q=g(mech.q), base=g(task.base), incision=g(task.incision), lesion=g(task.lesion),
                scope=g(task.scope_length), heading=g(task.target_heading), links=g(task.links),
                norm=g(task.distance_norm))


def _best(fn, repeats):
    best = np.inf
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def _make_jax_run(env, params, steps):
    """A jitted ``run(states, actions)``: ``steps`` vmapped env steps in one ``lax.scan``."""
    import jax

    @jax.jit
    def run(states, actions):
        def body(s, _):
            s = jax.vmap(env.step_fn, (None, 0, 0))(params, s, actions)
            return s, None

        return jax.lax.scan(body, states, None, length=steps)[0]

    return run


def _reset_tasks(env, params, n_all):
    """``n_all`` reset env states (the first ``RESET_MAX`` planned, then repeated) and
    fixed random actions in [-1, 1]."""
    import jax
    import jax.numpy as jnp

    reset_b = jax.jit(jax.vmap(env.reset_fn, (None, 0)))
    n_reset = min(n_all, RESET_MAX)
    states_all = reset_b(params, jax.random.split(jax.random.PRNGKey(0), n_reset))
    if n_all > n_reset:  # repeat the planned tasks (the step's cost does not depend on them)
        idx = jnp.arange(n_all) % n_reset
        states_all = jax.tree.map(lambda x: x[idx], states_all)
    states_all = jax.block_until_ready(states_all)
    actions_all = jax.random.uniform(jax.random.PRNGKey(1), (n_all, 3), jnp.float32, -1.0, 1.0)
    return states_all, actions_all


def _bench_jax(env, params, states, actions, n, steps, repeats, rows, log):
    """(a) time the jax scan on ``n`` envs, append its row; returns the final joints."""
    import jax

    run = _make_jax_run(env, params, steps)
    jax.block_until_ready(run(states, actions))  # compile
    dt, final = _best(lambda: jax.block_until_ready(run(states, actions)), repeats)
    rows.append({"impl": "jax", "n_envs": n, "steps": steps, "seconds": dt, "steps_per_s": n * steps / dt})
    q_jax = np.asarray(final.pipeline_state.q)
    if log:
        log(f"jax        N={n:>6}: {n * steps / dt:,.0f} steps/s")
    return q_jax


def _bench_numpy(env, params, states, actions, arr, q_jax, n, steps, repeats, rows, log):
    """(b) time NumpyVecEnv on ``n`` envs and append its row (with the max joint
    difference from the jax result ``q_jax``)."""
    a = np.asarray(actions)

    def np_run():
        venv = NumpyVecEnv(arr["q"], np.asarray(states.pipeline_state.t), np.asarray(states.pipeline_state.hold),
                           arr["base"], arr["incision"], arr["lesion"], arr["scope"], arr["heading"],
                           arr["links"], arr["norm"], params, env.episode_length)
        for _ in range(steps):
            venv.step(a)
        return venv

    dt, venv = _best(np_run, repeats)
    err = float(np.max(np.abs(_wrap(venv.q.astype(np.float64) - q_jax))))
    rows.append({"impl": "numpy-vec", "n_envs": n, "steps": steps, "seconds": dt,
                 "steps_per_s": n * steps / dt, "max_abs_dq_vs_jax": err})
    if log:
        log(f"numpy-vec  N={n:>6}: {n * steps / dt:,.0f} steps/s (max |dq| vs jax {err:.1e})")


def _bench_loop(env, params, actions, arr, n, steps, repeats, rows, log):
    """(c) time the per-env TutorialArmEnv loop on ``n`` envs and append its row."""
    a = np.asarray(actions, np.float64)
    loop_steps = max(1, min(steps, 20000 // max(n, 1)))

    def loop_run():
        envs = [TutorialArmEnv(arr["q"][i], arr["base"][i], arr["incision"][i], arr["lesion"][i],
                               arr["scope"][i], arr["heading"][i], arr["links"][i], arr["norm"][i],
                               params, env.episode_length) for i in range(n)]
        t0 = time.perf_counter()
        for _ in range(loop_steps):
            for i, e in enumerate(envs):
                e.step(a[i])
        return time.perf_counter() - t0

    dt = min(loop_run() for _ in range(repeats))
    rows.append({"impl": "python-loop", "n_envs": n, "steps": loop_steps, "seconds": dt,
                 "steps_per_s": n * loop_steps / dt})
    if log:
        log(f"python-loop N={n:>5}: {n * loop_steps / dt:,.0f} steps/s")


def _ratios(rows, sizes, loop_envs):
    """Per size in ``sizes``: jax's rate over numpy-vec's and over the python loop's."""
    rate = {(r["impl"], r["n_envs"]): r["steps_per_s"] for r in rows}
    loop_rate = rate.get(("python-loop", loop_envs))
    ratios = []
    for n in sizes:
        j = rate.get(("jax", n))
        v = rate.get(("numpy-vec", n))
        ratios.append({"n_envs": n, "jax_over_numpy_vec": (j / v) if v else None,
                       "jax_over_python_loop": (j / loop_rate) if loop_rate else None})
    return ratios


def measure(sizes, steps, loop_envs, numpy_max, repeats, log=None):
    """Run the three benchmarks; returns the result dict (host-side driver)."""
    import jax

    from lapjax.env.laparoscope import LaparoscopeEnv

    env = LaparoscopeEnv()
    params = env.params
    rows = []
    states_all, actions_all = _reset_tasks(env, params, max(max(sizes), loop_envs))
    for n in sorted(set(sizes) | {loop_envs}):
        states = jax.tree.map(lambda x: x[:n], states_all)
        actions = actions_all[:n]
        arr = _task_arrays(states)
        if n in sizes:
            q_jax = _bench_jax(env, params, states, actions, n, steps, repeats, rows, log)
            if n <= numpy_max:
                _bench_numpy(env, params, states, actions, arr, q_jax, n, steps, repeats, rows, log)
        if n == loop_envs:
            _bench_loop(env, params, actions, arr, n, steps, repeats, rows, log)

    ratios = _ratios(rows, sizes, loop_envs)
    from lapjax.runs.devices import device_record

    return {
        "benchmark": "env",
        "device": device_record(),
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "jax": jax.__version__,
        "numpy": np.__version__,
        "steps_per_scan": steps,
        "rows": rows,
        "ratios": ratios,
    }


def format_table(res) -> str:
    from lapjax.runs.devices import device_label

    rate = {(r["impl"], r["n_envs"]): r["steps_per_s"] for r in res["rows"]}
    loop = [r for r in res["rows"] if r["impl"] == "python-loop"]
    lines = [f"env steps/s on {device_label(res['device'])} (jax {res['jax']}, numpy {res['numpy']})",
             f"{'N envs':>8} {'jax scan':>14} {'numpy-vec':>14} {'jax/numpy':>10} {'jax/loop':>10}"]
    for r in res["ratios"]:
        n = r["n_envs"]
        j, v = rate.get(("jax", n)), rate.get(("numpy-vec", n))
        fmt = lambda x: f"{x:14,.0f}" if x else f"{'-':>14}"  # noqa: E731
        rat = lambda x: f"{x:10.1f}" if x else f"{'-':>10}"  # noqa: E731
        lines.append(f"{n:>8} {fmt(j)} {fmt(v)} {rat(r['jax_over_numpy_vec'])} {rat(r['jax_over_python_loop'])}")
    if loop:
        lines.append(f"python-loop (pyglet-tutorial style, {loop[0]['n_envs']} envs one by one): "
                     f"{loop[0]['steps_per_s']:,.0f} steps/s")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    import jax

    sizes = (_parse_sizes(args.sizes) if args.sizes is not None
             else list(default_sizes(jax.default_backend())))
    for flag, v in (("--steps", args.steps), ("--loop-envs", args.loop_envs), ("--repeats", args.repeats),
                    ("--numpy-max", args.numpy_max)):
        if v < 1:
            raise InputError(f"{flag}: got {v}, allowed >= 1")
    quiet = args.json == "-"
    res = measure(sizes, args.steps, args.loop_envs, args.numpy_max, args.repeats,
                  log=None if quiet else (lambda m: print(m, file=sys.stderr, flush=True)))
    if args.json is None:
        print(format_table(res))
    elif args.json == "-":
        print(jsonout.dumps(res, indent=2))
    else:
        with open(args.json, "w") as f:
            f.write(jsonout.dumps(res, indent=2))
        print(format_table(res))
        print(f"wrote {args.json}")
    return 0
