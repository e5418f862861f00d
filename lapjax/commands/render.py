"""``lapjax render``: play one episode of a policy and write it as a GIF.

    lapjax render --policy ik --out episode.gif          # the analytic-IK baseline
    lapjax render --run runs/paper --out learned.gif     # a trained DDPG run
    lapjax render --policy zero --seed 3 --png start.png # also a still of the start

The episode is computed in one jitted ``lax.scan`` (no auto-reset); frames stop at
the done step.
"""

from __future__ import annotations

import argparse
import os

from lapjax.errors import InputError

_POLICIES = ("ik", "zero", "random")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--policy", default="ik", help=f"built-in policy: {', '.join(_POLICIES)} (default ik)")
    p.add_argument("--run", default=None, help="directory of a trained run (uses its learned policy and env)")
    p.add_argument("--out", default="episode.gif", help="output GIF path (default episode.gif)")
    p.add_argument("--png", default=None, help="also save a still of the initial state here")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed of the episode (lesion, initial joints)")
    p.add_argument("--max-steps", type=int, default=None, help="cap on steps (default: the env's episode length)")
    p.add_argument("--fps", type=int, default=20, help="GIF frames per second (default 20)")
    p.add_argument("--every", type=int, default=1, help="keep every k-th frame (default 1)")


def _check(args) -> None:
    if args.run is None and args.policy not in _POLICIES:
        raise InputError(f"--policy: got {args.policy!r}, allowed {', '.join(_POLICIES)} (or --run DIR)")
    if args.max_steps is not None and args.max_steps < 1:
        raise InputError(f"--max-steps: got {args.max_steps}, allowed >= 1")
    if args.fps < 1:
        raise InputError(f"--fps: got {args.fps}, allowed >= 1")
    if args.every < 1:
        raise InputError(f"--every: got {args.every}, allowed >= 1")
    if args.run is not None and not os.path.isdir(args.run):
        raise InputError(f"--run: got {args.run!r}, allowed an existing run directory (from lapjax train)")
    if not 0 <= args.seed <= 2**32 - 1:
        raise InputError(f"--seed: got {args.seed}, allowed 0..{2**32 - 1}")
    from lapjax.commands._paths import check_output_file, image_suffixes

    check_output_file("--out", args.out, (".gif",))
    if args.png is not None:
        check_output_file("--png", args.png, image_suffixes())


def run(args: argparse.Namespace) -> int:
    _check(args)
    import jax
    import jax.numpy as jnp
    import numpy as np

    from lapjax.model import baseline
    from lapjax.env import render
    from lapjax.env.laparoscope import LaparoscopeEnv

    if args.run is not None:
        try:
            from lapjax.runs.rundir import load_run_policy
        except ImportError as e:
            raise InputError(f"--run: learned policies need lapjax.runs.rundir.load_run_policy ({e})") from e
        env, learned = load_run_policy(args.run)
        policy = lambda params, state: learned(state.obs)  # noqa: E731
        label = "learned"
    else:
        env = LaparoscopeEnv()
        label = args.policy
        if args.policy == "ik":
            policy = baseline.ik_action
        elif args.policy == "zero":
            policy = lambda params, state: jnp.zeros(3)  # noqa: E731
        else:
            def policy(params, state):
                key = jax.random.fold_in(jax.random.PRNGKey(args.seed), state.pipeline_state.t)
                return jax.random.uniform(key, (3,), minval=-1.0, maxval=1.0)

    params = env.params
    n_steps = args.max_steps or env.episode_length or 600

    @jax.jit
    def episode(key):
        s0 = env.reset_fn(params, key)
        stats, states = baseline.rollout(env, params, s0, policy, n_steps, keep_states=True)
        return s0, stats, states

    s0, stats, states = episode(jax.random.PRNGKey(args.seed))
    done = np.asarray(states.done) > 0
    n = int(np.argmax(done)) + 1 if done.any() else n_steps
    frames = [s0] + render.episode_states(states, n)
    frames = frames[:: args.every] + ([frames[-1]] if (len(frames) - 1) % args.every else [])
    if args.png:
        render.save_state_figure(s0, params, args.png, title=f"{label}: initial state")
    render.save_episode_gif(frames, params, args.out, fps=args.fps, label=label)
    outcome = (f"completed in {int(stats.steps_to_target)} steps (IK exact-pose steps "
               f"{int(stats.min_steps)})" if bool(stats.success) else f"not completed in {n} steps")
    print(f"{label}: {outcome}; return {float(stats.episode_return):.2f}; wrote {args.out} ({len(frames)} frames)")
    return 0
