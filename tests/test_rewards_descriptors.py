"""Descriptors and rewards against hand computations on a constructed state."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lapjax.env import descriptors, rewards
from lapjax.env.laparoscope import EnvParams, task_from_points
from lapjax.errors import InputError
from lapjax.env.task import MechState, measure

LINKS = (0.22, 0.22, 0.15)
R = sum(LINKS)


def _state(q=(0.0, 0.0, 0.0), incision=(0.2, 0.1, 0.2), lesion=(0.1, 0.1, 0.1)):
    task = task_from_points(LINKS, (0.0, 0.0), incision, lesion)
    assert bool(task.feasible)
    return MechState(q=jnp.array(q, jnp.float32), t=jnp.int32(0), hold=jnp.int32(0), task=task)


def test_paper20_layout_by_hand():
    mech = _state()
    m = measure(mech, 0.005, 0.005)
    obs = np.asarray(descriptors.get("paper20").fn(mech, m), np.float64)
    # q = 0: o2 = (.22, 0), o3 = (.44, 0), P_f = (.59, 0); L = 0.1 so P_e = (.69, 0)
    d_f, d_e = np.hypot(0.39, 0.1), np.hypot(0.59, 0.1)
    ref = np.array([0, 0, 0, d_f / R, d_e / R, 0.0,
                    .22 / R, 0, .44 / R, 0, .59 / R, 0, .69 / R, 0,
                    -0.39 / R, 0.1 / R, -0.59 / R, 0.1 / R,
                    -1.0, 0.0])
    assert obs.shape == (20,) and descriptors.get("paper20").dim == 20
    np.testing.assert_allclose(obs, ref, atol=1e-5)


def test_joints_descriptor_and_on_target_flag():
    q = (0.5, -1.0, 3.0)
    mech = _state(q=q)
    obs = np.asarray(descriptors.get("joints").fn(mech, measure(mech, 0.005, 0.005)))
    np.testing.assert_allclose(obs, np.array(q) / np.pi, atol=1e-6)
    # at the IK pose both distances vanish and the flag is set
    mech = _state()
    mech = mech.replace(q=mech.task.q_target[1])
    m = measure(mech, 0.005, 0.005)
    obs = np.asarray(descriptors.get("paper20").fn(mech, m))
    assert obs[3] < 1e-5 and obs[4] < 1e-5 and obs[5] == 1.0


def test_unknown_names_raise():
    with pytest.raises(InputError, match="descriptor"):
        descriptors.get("nope")
    with pytest.raises(InputError, match="reward"):
        rewards.get("nope")
    assert {"paper", "tutorial", "potential", "sparse"} <= set(rewards.names())


def _measurements():
    prev = measure(_state(q=(0.0, 0.0, 0.0)), 0.005, 0.005)
    nxt = measure(_state(q=(0.05, 0.0, 0.0)), 0.005, 0.005)
    return prev, nxt


def _hand_distance(q1):
    """float64 D = (d_f + d_e) / D_max with q = (q1, 0, 0)."""
    u = np.array([np.cos(q1), np.sin(q1)])
    pf, pe = 0.59 * u, 0.69 * u
    d = np.linalg.norm(pf - [0.2, 0.1]) + np.linalg.norm(pe - [0.1, 0.1])
    d_max = 2 * (R + np.hypot(0.2, 0.1) + 0.1)
    return d / d_max


@pytest.mark.parametrize("success", [False, True])
def test_rewards_by_hand(success):
    p = EnvParams.create(distance_weight=2.0, success_bonus=10.0, on_target_bonus=1.0,
                         shaping_gamma=0.9, step_cost=0.01)
    prev, nxt = _measurements()
    s = jnp.bool_(success)
    d0, d1 = _hand_distance(0.0), _hand_distance(0.05)
    got = {n: float(rewards.get(n)(p, prev, nxt, s, s)) for n in rewards.names()}
    if success:
        assert got["paper"] == pytest.approx(10.0)
        assert got["sparse"] == pytest.approx(10.0)
        assert got["tutorial"] == pytest.approx(-2 * d1 + 0.0 + 10.0, abs=1e-5)  # nxt not on target here
        assert got["potential"] == pytest.approx(10.0 + 0.0 + 2 * d0, abs=1e-5)  # Phi(terminal) = 0
    else:
        assert got["paper"] == pytest.approx(-2 * d1, abs=1e-5)
        assert got["sparse"] == pytest.approx(-0.01)
        assert got["tutorial"] == pytest.approx(-2 * d1, abs=1e-5)
        assert got["potential"] == pytest.approx(0.9 * (-2 * d1) + 2 * d0, abs=1e-5)
    # "log": float64 by hand, tolerances 5 mm, q = (0.05, 0, 0)
    u = np.array([np.cos(0.05), np.sin(0.05)])
    d_f, d_e = np.linalg.norm(0.59 * u - [0.2, 0.1]), np.linalg.norm(0.69 * u - [0.1, 0.1])
    d_max = 2 * (R + np.hypot(0.2, 0.1) + 0.1)
    shaped = (np.log1p(d_f / 0.005) + np.log1p(d_e / 0.005)) / (2 * np.log1p(d_max / 0.005))
    assert got["log"] == pytest.approx(10.0 if success else -2 * shaped, abs=1e-5)


def test_log_reward_resolves_millimetres_near_the_goal():
    """Under "log" 8 mm vs 3 mm from the goal differ by far more than under "paper", and
    the reward stays in [-w, 0] and decreases with distance."""
    p = EnvParams.create()
    base = measure(_state(), 0.005, 0.005)
    no = jnp.bool_(False)

    def at(d):
        m = base.replace(d_fixed=jnp.float32(d), d_tip=jnp.float32(d))
        return float(rewards.get("log")(p, m, m, no, no)), float(rewards.paper(p, m, m, no, no))

    (log8, pap8), (log3, pap3) = at(0.008), at(0.003)
    assert log3 - log8 > 10 * (pap3 - pap8) > 0
    ds = np.linspace(0.0, float(base.distance_norm) / 2, 50)
    vals = np.array([at(d)[0] for d in ds])
    assert np.all(np.diff(vals) < 0) and vals[0] == 0.0 and vals.min() >= -1.0


def test_paper_reward_is_in_minus_one_zero_for_extreme_poses():
    p = EnvParams.create()
    rng = np.random.default_rng(0)
    for _ in range(50):
        q = rng.uniform(-np.pi, np.pi, 3)
        m = measure(_state(q=q), 0.005, 0.005)
        r = float(rewards.paper(p, m, m, jnp.bool_(False), jnp.bool_(False)))
        assert -1.0 <= r <= 0.0
        # the normaliser really bounds the distance (normalised_distance clips, so check unclipped)
        assert float(m.d_fixed + m.d_tip) <= float(m.distance_norm)
    # adversarial: the pose farthest from the goal over a dense joint grid stays under the bound
    g = np.linspace(-np.pi, np.pi, 25)
    qs = jnp.asarray(np.stack(np.meshgrid(g, g, g), -1).reshape(-1, 3), jnp.float32)
    base = _state()
    ms = jax.jit(jax.vmap(lambda q: measure(base.replace(q=q), 0.005, 0.005)))(qs)
    ratio = np.asarray(ms.d_fixed + ms.d_tip) / np.asarray(ms.distance_norm)
    assert 0.2 < ratio.max() <= 1.0


def test_fine_descriptor_layout_by_hand():
    q = np.array([0.3, -0.5, 1.1])
    mech = _state(q=q)
    m = measure(mech, 0.005, 0.005)
    obs = np.asarray(descriptors.get("fine").fn(mech, m), np.float64)
    assert obs.shape == (20,) and descriptors.get("fine").dim == 20
    # float64 forward kinematics by hand; base (0, 0), links 0.22, 0.22, 0.15, L = |(0.2,0.1)-(0.1,0.1)| = 0.1
    c = np.cumsum(q)
    pf = 0.22 * np.array([np.cos(c[0]), np.sin(c[0])]) + 0.22 * np.array([np.cos(c[1]), np.sin(c[1])]) \
        + 0.15 * np.array([np.cos(c[2]), np.sin(c[2])])
    pe = pf + 0.1 * np.array([np.cos(c[2]), np.sin(c[2])])
    off_f, off_e = np.array([0.2, 0.1]) - pf, np.array([0.1, 0.1]) - pe
    target = np.arctan2(0.0, -0.1)  # incision -> lesion points along -x
    ref = np.concatenate([np.cos(q), np.sin(q), off_f / 0.59, np.tanh(off_f / 0.02), off_e / 0.59,
                          np.tanh(off_e / 0.02), [np.sin(c[2] - target), np.cos(c[2] - target)],
                          np.tanh(off_f / 0.005), np.tanh(off_e / 0.005)])
    np.testing.assert_allclose(obs, ref, atol=2e-6)

    # "margin" = fine + the two distances' margins to the 5 mm tolerance
    marg = np.asarray(descriptors.get("margin").fn(mech, m), np.float64)
    assert marg.shape == (24,) and descriptors.get("margin").dim == 24
    np.testing.assert_allclose(marg[:20], obs, atol=0)
    d = np.array([np.linalg.norm(off_f), np.linalg.norm(off_e)])
    np.testing.assert_allclose(marg[20:], np.concatenate(
        [np.tanh((d - 0.005) / 0.0005), np.tanh(np.log(d / 0.005))]), atol=2e-6)


def test_margin_features_change_sign_at_the_tolerance_edge():
    """A pose 0.2 mm inside vs 0.2 mm outside 5 mm: the edge feature flips sign, O(1)."""
    mech = _state(q=np.array([0.3, -0.5, 1.1]))
    m = measure(mech, 0.005, 0.005)
    fn = descriptors.get("margin").fn
    inside = np.asarray(fn(mech, m.replace(d_fixed=jnp.float32(0.0048))))
    outside = np.asarray(fn(mech, m.replace(d_fixed=jnp.float32(0.0052))))
    assert inside[20] == pytest.approx(-np.tanh(0.4), abs=1e-5)
    assert outside[20] == pytest.approx(np.tanh(0.4), abs=1e-5)
    assert np.isfinite(np.asarray(fn(mech, m.replace(d_fixed=jnp.float32(0.0))))).all()
