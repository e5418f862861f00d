"""Drawings of the planar mechanism: one state (matplotlib) and an episode (GIF).

Top view (x-y plane, metres): the abdomen's footprint (ellipse ``a_p, b_p``, the
projection of the wall), the room's free-area boundary ``x = x_min``, the base
``P_b``, links o1-o2-o3-o4, the fixed point ``P_f`` (o4), the laparoscope o4 -> tip
``P_e``, the projected incision ``P_i`` and lesion ``P_l`` with the 5 mm tolerance
circles.  Host-side code only (NumPy + matplotlib); never called from jitted code.
"""

from __future__ import annotations

import numpy as np

from lapjax.model import kinematics


def _points(mech) -> dict[str, np.ndarray]:
    task = mech.task
    pose = kinematics.forward(mech.q, task.base, task.links, task.scope_length)
    return {
        "chain": np.stack([np.asarray(pose.base), np.asarray(pose.elbow1), np.asarray(pose.elbow2),
                           np.asarray(pose.fixed_point)]),
        "tip": np.asarray(pose.tip),
        "incision": np.asarray(task.incision),
        "lesion": np.asarray(task.lesion),
    }


def draw_state(ax, state, params, title: str | None = None):
    """Draw one (unbatched) env ``State`` on matplotlib axes ``ax``; returns the artists."""
    import matplotlib.patches as mpatches

    mech = state.pipeline_state
    pp = params.planner
    a_p, b_p = float(pp.a_p), float(pp.b_p)
    pts = _points(mech)
    ax.add_patch(mpatches.Ellipse((0, 0), 2 * a_p, 2 * b_p, fill=False, color="0.5", ls="--",
                                  label="abdomen (projection)"))
    ax.axvline(float(pp.x_min), color="0.8", lw=0.8, ls=":", label="room free area x > x_min")
    tol_f, tol_e = float(params.tol_fixed_point), float(params.tol_tip)
    ax.add_patch(mpatches.Circle(pts["incision"], tol_f, color="tab:green", alpha=0.25))
    ax.add_patch(mpatches.Circle(pts["lesion"], tol_e, color="tab:red", alpha=0.25))
    (links,) = ax.plot(pts["chain"][:, 0], pts["chain"][:, 1], "-o", color="tab:blue", lw=3, ms=5, label="links")
    (scope,) = ax.plot([pts["chain"][-1, 0], pts["tip"][0]], [pts["chain"][-1, 1], pts["tip"][1]],
                       "-", color="k", lw=1.5, label="laparoscope")
    ax.plot(*pts["chain"][0], "s", color="tab:blue", ms=9, label="base $P_b$")
    (fixed,) = ax.plot(*pts["chain"][-1], "o", color="tab:orange", ms=7, label="fixed point $P_f$")
    ax.plot(*pts["incision"], "x", color="tab:green", ms=9, mew=2, label="incision $P_i$")
    ax.plot(*pts["lesion"], "*", color="tab:red", ms=11, label="lesion $P_l$")
    reach = float(np.sum(np.asarray(mech.task.links)))
    base = pts["chain"][0]
    lo = np.minimum(base - reach, [-a_p, -b_p]) - 0.02
    hi = np.maximum(base + reach, [a_p, b_p]) + 0.02
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if title:
        ax.set_title(title)
    return links, scope, fixed


def save_state_figure(state, params, path: str, title: str | None = None) -> None:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 6))
    draw_state(ax, state, params, title)
    ax.legend(loc="upper left", fontsize=7)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)


def episode_states(states, n: int):
    """The first ``n`` states of a stacked State trajectory, as a list (host side)."""
    import jax

    return [jax.tree.map(lambda x: x[i], states) for i in range(n)]


def save_episode_gif(frames, params, path: str, fps: int = 20, label: str = "") -> int:
    """Write an episode (list of unbatched States) as a GIF; returns the frame count."""
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    fig, ax = plt.subplots(figsize=(5, 5))
    links, scope, fixed = draw_state(ax, frames[0], params)
    ax.legend(loc="upper left", fontsize=6)
    text = ax.text(0.02, 0.02, "", transform=ax.transAxes, fontsize=8)

    def update(i):
        s = frames[i]
        pts = _points(s.pipeline_state)
        links.set_data(pts["chain"][:, 0], pts["chain"][:, 1])
        scope.set_data([pts["chain"][-1, 0], pts["tip"][0]], [pts["chain"][-1, 1], pts["tip"][1]])
        fixed.set_data([pts["chain"][-1, 0]], [pts["chain"][-1, 1]])
        d_f = float(np.linalg.norm(pts["chain"][-1] - pts["incision"]))
        d_e = float(np.linalg.norm(pts["tip"] - pts["lesion"]))
        text.set_text(f"{label} step {int(s.pipeline_state.t)}  |PfPi|={1e3 * d_f:.1f} mm  "
                      f"|PePl|={1e3 * d_e:.1f} mm" + ("  done" if float(s.done) else ""))
        return links, scope, fixed, text

    anim = FuncAnimation(fig, update, frames=len(frames), blit=False)
    anim.save(path, writer=PillowWriter(fps=fps))
    plt.close(fig)
    return len(frames)
