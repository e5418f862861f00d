"""Is a trained policy slower than the IK minimum because its actions are not saturated?

    python benchmarks/action_scale.py RUN_DIR [--lesion-seed N] [--n 1000]

Evaluates the run's deterministic policy (run 0) on the fixed lesion set with its actions
multiplied by s = 1 ... 1.5 (the env clips them to [-1, 1]), and prints the median over
lesions of max_i |a_i| along the first 40 steps.  If the ratio to the IK minimum fell
as s grows, the policy's tanh head would be holding it back from full speed; if it
stays, the extra steps come from the path's direction.  Results:
docs/results/cheap_learning.md section 8.
"""

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from lapjax.model import kinematics
from lapjax.runs import rundir
from lapjax.train import evaluation, program


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("run_dir")
    ap.add_argument("--lesion-seed", type=int, default=None)
    ap.add_argument("--n", type=int, default=1000)
    a = ap.parse_args()
    from lapjax.train.splits import check_sealed

    check_sealed(None, None, a.lesion_seed, "--lesion-seed")
    settings, runs, env, prog, hp, state = rundir.load_run(a.run_dir)
    actor = jax.tree.map(lambda x: x[0], program.policy_params(state, settings))
    agent = prog.trainer.agent
    seed = settings["lesion_seed"] if a.lesion_seed is None else a.lesion_seed
    keys = evaluation.eval_keys(seed, a.n)
    params = jax.tree.map(lambda x: x[0], hp.env)
    horizon = int(settings["episode_length"])
    for s in (1.0, 1.02, 1.05, 1.1, 1.2, 1.5):
        def act(st, s=s):
            return s * agent.policy(actor, st.obs)
        out = jax.device_get(jax.jit(
            lambda: evaluation.evaluate_policy(env, params, act, keys, horizon))())
        r = evaluation.summarize_eval(out)
        print(f"scale {s:4.2f}  success {r['success_rate']:.3f}  median steps "
              f"{r['median_steps_to_target']:.1f}  median ratio to IK {r['median_ratio_to_min']:.3f}")
    v_reset = jax.jit(jax.vmap(env.reset_fn, in_axes=(None, 0)))
    v_step = jax.jit(jax.vmap(env.step_fn, in_axes=(None, 0, 0)))
    st = v_reset(params, keys[:200])
    peak = []
    for _ in range(40):
        act = agent.policy(actor, st.obs)
        peak.append(np.asarray(jnp.max(jnp.abs(act), axis=-1)))
        st = v_step(params, st, act)
    print("median over 200 lesions of max_i |a_i| at steps 0, 10, 20, 30, 39:",
          ", ".join(f"{np.median(peak[t]):.3f}" for t in (0, 10, 20, 30, 39)))
    # which IK branch each successful path ends nearest, against the branch of the minimum
    st = v_reset(params, keys)
    task = st.pipeline_state.task
    q0 = st.pipeline_state.q
    need = np.asarray(kinematics.steps_between(q0[:, None, :], task.q_target, params.max_step))
    best = need.argmin(-1)
    done_at = np.full(a.n, -1)
    q_end = np.zeros((a.n, 3), np.float32)
    for t in range(200):
        st = v_step(params, st, agent.policy(actor, st.obs))
        new = (np.asarray(st.info["success"]) > 0.5) & (done_at < 0)
        done_at[new] = t + 1
        q_end[new] = np.asarray(st.pipeline_state.q)[new]
    ok = done_at > 0
    gap = np.abs(np.asarray(kinematics.wrap_angle(q_end[:, None, :] - np.asarray(task.q_target))))
    near = gap.max(-1).argmin(-1)
    same = near == best
    ratio = done_at / np.maximum(need.min(-1), 1)
    other = need[np.arange(a.n), 1 - best] / np.maximum(need.min(-1), 1)
    print(f"successful within 200 steps: {ok.sum()} of {a.n}; ending nearest the minimum's "
          f"branch: {(same & ok).sum()}, the other branch: {(~same & ok).sum()}")
    for name, m in (("minimum's branch", same & ok), ("other branch", ~same & ok)):
        if m.any():
            print(f"  {name}: median steps / IK minimum {np.median(ratio[m]):.3f}, "
                  f"median other-branch minimum / minimum {np.median(other[m]):.3f}")


if __name__ == "__main__":
    main()
