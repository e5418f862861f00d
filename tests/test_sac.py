"""SAC pieces against hand-derived references (lapjax.agents.sac), its update's schedule
and vmap contracts, and a toy-env learning run."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lapjax.agents.base import ActContext, Schedule, Transition, warmup
from lapjax.agents.sac import (
    LOG_STD_MAX, LOG_STD_MIN, SAC, HParams, SACHParams, SACSpec, actor_loss_from_q,
    critic_loss_from_q, make, sample_tanh_gaussian, soft_td_target, spec_from_settings,
    tanh_gaussian_log_prob, temperature_loss)
from lapjax.agents.sac import eval_params as sac_eval_params
from toy_env import ToyReach

HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


def hp(**kw):
    d = dict(actor_lr=1e-3, critic_lr=1e-3, alpha_lr=1e-3, tau=0.01, gamma=0.99, init_alpha=0.2)
    d.update(kw)
    return SACHParams(**{k: jnp.float32(v) for k, v in d.items()})


def sched(lr_scale=1.0, gamma=0.9):
    return Schedule(jnp.float32(0.0), jnp.float32(lr_scale), jnp.float32(gamma))


def _log_cosh(u):
    """float64 log cosh(u), exact for any |u| (log(1 - tanh^2 u) = -2 log cosh u)."""
    return np.logaddexp(u, -u) - math.log(2.0)


# --------------------------------------------------------------------------- a linear SAC
# actor (no hidden layer): mean = wm s + bm, log_std = ws s + bs; twin critics (no hidden
# layer): Q_i = cs_i s + ca_i a + d_i.  obs and action are 1-d.
WM, BM, WS, BS = 0.8, 0.1, 0.3, -0.5
CS, CA, D = np.array([0.3, -0.4]), np.array([-1.7, 0.9]), np.array([0.2, 0.1])


def _linear_agent(log_alpha=math.log(0.2)):
    ag = SAC(1, 1, SACSpec(hidden=()))
    st = ag.init(jax.random.PRNGKey(0), hp())
    actor = {"params": {"Dense_0": {"kernel": jnp.array([[WM, WS]], jnp.float32),
                                    "bias": jnp.array([BM, BS], jnp.float32)}}}
    critic = {"params": {"q": {"Dense_0": {
        "kernel": jnp.asarray(np.stack([CS, CA], 1)[:, :, None], jnp.float32),
        "bias": jnp.asarray(D[:, None], jnp.float32)}}}}
    return ag, st.replace(actor=actor, critic=critic, target_critic=critic,
                          log_alpha=jnp.float32(log_alpha))


def _np_actor(s):
    return WM * s + BM, WS * s + BS


def _np_q(s, a):
    return CS[:, None] * s[None] + CA[:, None] * a[None] + D[:, None]  # (2, B)


def _np_sample(s, eps):
    """float64 a = tanh(u), u = mean + std eps, log pi(a) = log N(u) - log(1 - tanh^2 u)."""
    mean, log_std = _np_actor(s)
    u = mean + np.exp(log_std) * eps
    logp = -0.5 * eps ** 2 - log_std - HALF_LOG_2PI + 2 * _log_cosh(u)
    return np.tanh(u), logp, u, mean, log_std


def test_critic_target_soft_min_hand_derived():
    """y = r + gamma m (min_i Q'_i(s', a') - alpha log pi(a'|s')), a' from the key's eps;
    the target critic (not the online one) and the fractional n-step mask m."""
    ag, st = _linear_agent(log_alpha=math.log(0.3))
    zero = jax.tree.map(jnp.zeros_like, st.critic)
    st = st.replace(critic=zero)  # the online critic must not enter the target
    s2 = np.array([0.5, -1.0, 2.0, 0.0, 1.5])
    r = np.array([1.0, -0.5, 0.25, 2.0, 0.0])
    m = np.array([1.0, 0.81, 0.0, 1.0, 1.0])
    key = jax.random.PRNGKey(7)
    batch = Transition(jnp.zeros((5, 1)), jnp.zeros((5, 1)), jnp.asarray(r, jnp.float32),
                       jnp.asarray(s2[:, None], jnp.float32), jnp.asarray(m, jnp.float32))
    y = ag.critic_target(st, batch, jnp.float32(0.9), key)
    eps = np.asarray(jax.random.normal(key, (5, 1)), np.float64)[:, 0]
    a2, logp2, *_ = _np_sample(s2, eps)
    q2 = _np_q(s2, a2)
    assert len(set(np.argmin(q2, 0))) == 2  # both twins are the minimum somewhere
    ref = r + 0.9 * m * (q2.min(0) - 0.3 * logp2)
    np.testing.assert_allclose(np.asarray(y), ref, rtol=1e-5, atol=1e-5)


def test_soft_td_target_mask_zero_rows_do_not_bootstrap_non_finite_values():
    r = jnp.array([1.0, 2.0, 3.0, -1.0])
    m = jnp.array([1.0, 0.0, 0.0, 0.5])
    next_q = jnp.array([[0.5, jnp.inf, jnp.nan, 2.0],
                        [0.7, 1.0, 0.0, -1.0]])
    next_lp = jnp.array([-1.0, 0.3, jnp.nan, 0.2])
    y = soft_td_target(r, m, jnp.float32(0.9), next_q, next_lp, jnp.float32(0.1))
    ref = [1.0 + 0.9 * (0.5 + 0.1), 2.0, 3.0, -1.0 + 0.9 * 0.5 * (-1.0 - 0.02)]
    assert np.isfinite(np.asarray(y)).all()
    np.testing.assert_allclose(np.asarray(y), ref, rtol=1e-6)
    # the loss on top of it and its gradient are finite too
    q = jnp.array([[0.0, 1.0, 2.0, 3.0], [1.0, 0.0, -1.0, 0.5]])
    loss, g = jax.value_and_grad(critic_loss_from_q)(q, y)
    assert np.isfinite(float(loss)) and np.isfinite(np.asarray(g)).all()


def test_critic_target_with_non_finite_next_obs_on_terminal_rows():
    """Q'(s') and log pi(a'|s') are inf/NaN where s' is; rows with m = 0 give r."""
    ag, st = _linear_agent()
    s2 = np.array([0.5, np.inf, np.nan])
    batch = Transition(jnp.zeros((3, 1)), jnp.zeros((3, 1)), jnp.array([1.0, 2.0, 3.0]),
                       jnp.asarray(s2[:, None], jnp.float32), jnp.array([1.0, 0.0, 0.0]))
    y = np.asarray(ag.critic_target(st, batch, jnp.float32(0.9), jax.random.PRNGKey(0)))
    assert np.isfinite(y).all()
    np.testing.assert_array_equal(y[1:], [2.0, 3.0])


def test_critic_loss_and_gradient_hand_derived():
    ag, st = _linear_agent()
    s = np.array([0.5, -1.0, 2.0]); a = np.array([0.2, -0.4, 0.9]); y = np.array([1.0, 0.0, -1.0])
    batch = Transition(jnp.asarray(s[:, None], jnp.float32), jnp.asarray(a[:, None], jnp.float32),
                       None, None, None)
    (loss, q_mean), g = jax.value_and_grad(ag.critic_loss, has_aux=True)(
        st.critic["params"], batch, jnp.asarray(y, jnp.float32))
    err = _np_q(s, a) - y[None]  # (2, B)
    np.testing.assert_allclose(float(loss), np.sum(np.mean(err ** 2, 1)), rtol=1e-6)
    np.testing.assert_allclose(float(q_mean), np.mean(_np_q(s, a)), rtol=1e-6)
    x = np.stack([s, a], 1)  # (B, 2)
    gk = 2 * np.mean(err[:, :, None] * x[None], 1)  # (2 critics, 2 inputs)
    np.testing.assert_allclose(g["q"]["Dense_0"]["kernel"][:, :, 0], gk, rtol=1e-5)
    np.testing.assert_allclose(g["q"]["Dense_0"]["bias"][:, 0], 2 * np.mean(err, 1), rtol=1e-5)


def test_actor_loss_and_gradient_hand_derived():
    """L = mean(alpha log pi(a|s) - min_i Q_i(s, a)), a = tanh(mean + std eps); with eps
    fixed d log pi / du = 2 tanh u (the tanh correction), d log pi / d log_std = -1 + ..."""
    alpha = 0.4
    ag, st = _linear_agent(log_alpha=math.log(alpha))
    s = np.array([0.5, -1.0, 2.0, 0.0, 1.2, -0.3])
    key = jax.random.PRNGKey(11)
    (loss, logp), g = jax.value_and_grad(ag.actor_loss, has_aux=True)(
        st.actor["params"], st.critic, st.log_alpha, jnp.asarray(s[:, None], jnp.float32), key)
    eps = np.asarray(jax.random.normal(key, (6, 1)), np.float64)[:, 0]
    a, logp_ref, u, mean, log_std = _np_sample(s, eps)
    q = _np_q(s, a)
    k = np.argmin(q, 0)
    assert len(set(k)) == 2
    np.testing.assert_allclose(np.asarray(logp), logp_ref, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(float(loss), np.mean(alpha * logp_ref - q.min(0)), rtol=1e-5)
    std, dq_du = np.exp(log_std), CA[k] * (1 - a ** 2)
    d_mean = alpha * 2 * np.tanh(u) - dq_du  # dL_b / d mean_b
    d_logstd = alpha * (-1 + 2 * np.tanh(u) * std * eps) - dq_du * std * eps
    gk, gb = np.asarray(g["Dense_0"]["kernel"])[0], np.asarray(g["Dense_0"]["bias"])
    np.testing.assert_allclose(gk, [np.mean(d_mean * s), np.mean(d_logstd * s)], rtol=1e-4)
    np.testing.assert_allclose(gb, [np.mean(d_mean), np.mean(d_logstd)], rtol=1e-4)
    # the pure helper on the same numbers
    np.testing.assert_allclose(
        float(actor_loss_from_q(jnp.asarray(logp_ref), jnp.asarray(q), jnp.float32(alpha))),
        np.mean(alpha * logp_ref - q.min(0)), rtol=1e-6)


@pytest.mark.parametrize("log_prob, direction", [([-1.0, 0.5, -3.0], -1), ([3.0, 2.5], +1)])
def test_temperature_loss_value_and_gradient(log_prob, direction):
    """d/d log_alpha = -mean(log pi + target) = entropy - target: with the entropy above
    the target (first case) the gradient is positive and descent lowers alpha."""
    te, la = -2.0, math.log(0.5)
    lp = jnp.asarray(log_prob, jnp.float32)
    loss, (g_la, g_lp) = jax.value_and_grad(temperature_loss, argnums=(0, 1))(
        jnp.float32(la), lp, te)
    mean_lp = float(np.mean(log_prob))
    np.testing.assert_allclose(float(loss), -la * (mean_lp + te), rtol=1e-6)
    np.testing.assert_allclose(float(g_la), -(mean_lp + te), rtol=1e-6)
    assert np.sign(-float(g_la)) == direction  # the descent step's direction of log_alpha
    np.testing.assert_array_equal(np.asarray(g_lp), 0.0)  # log pi is a stopped target


# --------------------------------------------------------------------------- tanh Gaussian


@pytest.mark.parametrize("n", [1, 3])
def test_tanh_log_prob_against_numerical_change_of_variables(n):
    """log p_a(tanh u) = log N(u; mean, std) - log |det da/du| with the Jacobian of the
    elementwise tanh by central differences in float64 (a full n x n matrix, slogdet)."""
    rng = np.random.default_rng(n)
    h = 1e-4
    for _ in range(20):
        mean = rng.normal(size=n) * 1.5
        log_std = rng.uniform(-2.0, 1.5, size=n)
        u = rng.uniform(-6.0, 6.0, size=n)
        jac = np.stack([(np.tanh(u + h * e) - np.tanh(u - h * e)) / (2 * h)
                        for e in np.eye(n)], axis=1)
        _, logdet = np.linalg.slogdet(jac)
        z = (u - mean) / np.exp(log_std)
        ref = np.sum(-0.5 * z ** 2 - log_std - HALF_LOG_2PI) - logdet
        got = float(tanh_gaussian_log_prob(*(jnp.asarray(x, jnp.float32)
                                             for x in (u, mean, log_std))))
        np.testing.assert_allclose(got, ref, rtol=1e-5, atol=2e-4)


def test_tanh_log_prob_is_stable_where_tanh_saturates():
    u = np.array([-80.0, -30.0, -15.0, 15.0, 30.0, 80.0])
    mean, log_std = np.full(6, 2.0), np.full(6, 3.0)
    got = np.asarray(jax.vmap(tanh_gaussian_log_prob)(
        *(jnp.asarray(x[:, None], jnp.float32) for x in (u, mean, log_std))))
    z = (u - mean) / np.exp(log_std)
    ref = -0.5 * z ** 2 - log_std - HALF_LOG_2PI + 2 * _log_cosh(u)
    np.testing.assert_allclose(got, ref, rtol=1e-6)
    naive = jnp.log(1 - jnp.tanh(jnp.asarray(u, jnp.float32)) ** 2)
    assert not np.isfinite(np.asarray(naive)).any()  # what the stable form avoids


@pytest.mark.parametrize("mean, std", [(0.0, 1.0), (0.7, 0.8), (-0.8, 1.0), (0.3, 0.2)])
def test_tanh_density_integrates_to_one_over_the_action_interval(mean, std):
    a = np.linspace(-1.0, 1.0, 400_001)[1:-1]
    u = jnp.asarray(np.arctanh(a)[:, None], jnp.float32)
    lp = tanh_gaussian_log_prob(u, jnp.float32(mean), jnp.float32(math.log(std)))
    total = np.trapezoid(np.exp(np.asarray(lp, np.float64)), a)
    assert total == pytest.approx(1.0, abs=2e-3)


def test_samples_follow_the_density_and_their_log_prob():
    """a ~ tanh(N(m, s^2)): bin frequencies match the Gaussian mass of atanh(bin); the
    returned log pi is tanh_gaussian_log_prob at u = mean + std * eps (same key)."""
    n, m, s = 200_000, 0.4, 0.9
    key = jax.random.PRNGKey(3)
    mean, log_std = jnp.full((n, 1), m), jnp.full((n, 1), math.log(s))
    a, lp = sample_tanh_gaussian(mean, log_std, key)
    assert a.shape == (n, 1) and lp.shape == (n,)
    assert np.all(np.abs(np.asarray(a)) <= 1.0)
    u = mean + jnp.exp(log_std) * jax.random.normal(key, (n, 1))
    np.testing.assert_allclose(np.asarray(lp), np.asarray(tanh_gaussian_log_prob(u, mean, log_std)),
                               rtol=1e-5, atol=1e-5)
    edges = np.linspace(-1.0, 1.0, 21)
    freq = np.histogram(np.asarray(a, np.float64)[:, 0], edges)[0] / n
    with np.errstate(divide="ignore"):
        z = (np.arctanh(edges) - m) / (s * math.sqrt(2))  # +-inf at the ends
    cdf = 0.5 * (1 + np.array([math.erf(v) for v in z]))
    np.testing.assert_allclose(freq, np.diff(cdf), atol=4e-3)


def test_sample_log_prob_exact_at_the_smallest_std():
    """std = exp(-20) is below float32's spacing at mean = 1: log pi comes from eps itself."""
    key = jax.random.PRNGKey(5)
    mean, log_std = jnp.ones((4, 2)), jnp.full((4, 2), LOG_STD_MIN)
    _, lp = sample_tanh_gaussian(mean, log_std, key)
    eps = np.asarray(jax.random.normal(key, (4, 2)), np.float64)
    ref = np.sum(-0.5 * eps ** 2 - LOG_STD_MIN - HALF_LOG_2PI + 2 * _log_cosh(1.0), -1)
    np.testing.assert_allclose(np.asarray(lp), ref, rtol=1e-5)


def test_actor_clips_log_std_and_policy_is_tanh_mean():
    ag, st = _linear_agent()
    obs = jnp.array([[0.5], [-1.0]])
    for bias, want in ((10.0, LOG_STD_MAX), (-30.0, LOG_STD_MIN)):
        p = jax.tree.map(jnp.array, st.actor)
        p["params"]["Dense_0"]["bias"] = jnp.array([BM, bias], jnp.float32)
        mean, log_std = ag.actor_net.apply(p, obs)
        np.testing.assert_array_equal(np.asarray(log_std), want)
        np.testing.assert_allclose(np.asarray(ag.policy(p, obs)), np.tanh(np.asarray(mean)),
                                   rtol=1e-6)
    np.testing.assert_allclose(np.asarray(ag.policy(st.actor, obs))[:, 0],
                               np.tanh(WM * np.array([0.5, -1.0]) + BM), rtol=1e-6)


@pytest.mark.parametrize("layer_norm", [False, True])
def test_critic_forward_hand_derived(layer_norm):
    """Q_i = v . relu(LN?(W [s, a] + b)) + c, LayerNorm before the ReLU (flax eps 1e-6)."""
    ag = SAC(2, 1, SACSpec(hidden=(3,), layer_norm=layer_norm))
    st = ag.init(jax.random.PRNGKey(0), hp())
    q = st.critic["params"]["q"]
    assert ("LayerNorm_0" in q) == layer_norm
    rng = np.random.default_rng(0)
    if layer_norm:  # non-trivial scale and offset
        q = {**q, "LayerNorm_0": {"scale": jnp.asarray(rng.uniform(0.5, 1.5, (2, 3)), jnp.float32),
                                  "bias": jnp.asarray(rng.normal(size=(2, 3)), jnp.float32)}}
    obs, act = rng.normal(size=(5, 2)), rng.uniform(-1, 1, size=(5, 1))
    got = ag.critic_net.apply({"params": {"q": q}}, jnp.asarray(obs, jnp.float32),
                              jnp.asarray(act, jnp.float32))
    p = jax.tree.map(lambda x: np.asarray(x, np.float64), q)
    x = np.concatenate([obs, act], 1)
    for i in range(2):
        hdn = x @ p["Dense_0"]["kernel"][i] + p["Dense_0"]["bias"][i]
        if layer_norm:
            mu, var = hdn.mean(-1, keepdims=True), hdn.var(-1, keepdims=True)
            hdn = (hdn - mu) / np.sqrt(var + 1e-6) * p["LayerNorm_0"]["scale"][i] \
                + p["LayerNorm_0"]["bias"][i]
        ref = np.maximum(hdn, 0) @ p["Dense_1"]["kernel"][i][:, 0] + p["Dense_1"]["bias"][i][0]
        np.testing.assert_allclose(np.asarray(got[i]), ref, rtol=1e-5, atol=1e-6)


# --------------------------------------------------------------------------- the update

OBS, ACT = 4, 2


@pytest.fixture(scope="module")
def small():
    ag = SAC(OBS, ACT, SACSpec(hidden=(16, 16)))
    rng = np.random.default_rng(0)
    f = lambda *s: jnp.asarray(rng.normal(size=s), jnp.float32)  # noqa: E731
    batch = Transition(f(32, OBS), jnp.tanh(f(32, ACT)), f(32), f(32, OBS),
                       jnp.asarray(rng.uniform(size=32) > 0.2, jnp.float32))
    return ag, batch, jax.jit(ag.update)


def _leaves_equal(a, b):
    return all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def test_update_moves_weights_polyak_targets_scheduled_lrs_and_temperature(small):
    ag, batch, update = small
    h = hp(actor_lr=1e-3, critic_lr=2e-3, alpha_lr=1e-2, tau=0.05, init_alpha=0.3)
    st0 = ag.init(jax.random.PRNGKey(1), h)
    np.testing.assert_allclose(float(st0.log_alpha), math.log(0.3), rtol=1e-6)
    st1, info = update(st0, batch, h, sched(lr_scale=0.5), jax.random.PRNGKey(2), jnp.int32(0))
    assert set(info) >= {"critic_loss", "actor_loss", "q", "alpha"}
    assert all(np.shape(v) == () and np.isfinite(v) for v in info.values())
    assert bool(ag.finite(st1, info))
    np.testing.assert_allclose(float(info["alpha"]), 0.3, rtol=1e-6)  # the alpha it used
    assert not _leaves_equal(st0.actor, st1.actor) and not _leaves_equal(st0.critic, st1.critic)
    for t0, c1, t1 in zip(*(jax.tree.leaves(x) for x in (st0.target_critic, st1.critic,
                                                         st1.target_critic))):
        np.testing.assert_allclose(t1, 0.05 * c1 + 0.95 * t0, rtol=1e-5, atol=1e-7)
    for opt, lr in ((st1.actor_opt, 1e-3), (st1.critic_opt, 2e-3), (st1.alpha_opt, 1e-2)):
        np.testing.assert_allclose(float(opt.hyperparams["learning_rate"]), 0.5 * lr, rtol=1e-6)
    # Adam's first step is lr * sign(grad); grad = entropy - target entropy (-|A|)
    step = float(st1.log_alpha - st0.log_alpha)
    want = -0.5 * 1e-2 * np.sign(float(info["entropy"]) + ACT)
    np.testing.assert_allclose(step, want, rtol=1e-3)


def test_update_with_lr_scale_zero_leaves_the_weights(small):
    ag, batch, update = small
    st0 = ag.init(jax.random.PRNGKey(1), hp())
    st1, info = update(st0, batch, hp(), sched(lr_scale=0.0), jax.random.PRNGKey(2), jnp.int32(0))
    assert _leaves_equal(st0.actor, st1.actor) and _leaves_equal(st0.critic, st1.critic)
    for t0, t1 in zip(jax.tree.leaves(st0.target_critic), jax.tree.leaves(st1.target_critic)):
        np.testing.assert_allclose(t1, t0, rtol=1e-6)  # Polyak towards an unchanged critic
    assert float(st0.log_alpha) == float(st1.log_alpha)
    assert np.isfinite(float(info["critic_loss"]))


def test_update_uses_the_scheduled_gamma_not_hp_gamma(small):
    ag, batch, update = small
    st0 = ag.init(jax.random.PRNGKey(1), hp())
    key, step = jax.random.PRNGKey(2), jnp.int32(0)
    _, i0 = update(st0, batch, hp(gamma=0.99), sched(gamma=0.0), key, step)
    q = ag.critic_net.apply(st0.critic, batch.obs, batch.action)
    want = np.sum(np.mean((np.asarray(q) - np.asarray(batch.reward)[None]) ** 2, 1))
    np.testing.assert_allclose(float(i0["critic_loss"]), want, rtol=1e-5)  # y = r
    _, i1 = update(st0, batch, hp(gamma=0.99), sched(gamma=0.5), key, step)
    _, i2 = update(st0, batch, hp(gamma=0.1), sched(gamma=0.5), key, step)
    assert float(i1["critic_loss"]) != pytest.approx(want, rel=1e-3)
    assert float(i1["critic_loss"]) == float(i2["critic_loss"])


def test_update_stays_finite_with_non_finite_next_obs_on_terminal_rows(small):
    ag, batch, update = small
    nxt = np.asarray(batch.next_obs).copy()
    m = np.asarray(batch.discount_mask).copy()
    m[:4] = 0.0
    nxt[0], nxt[1, 2], nxt[2] = np.inf, np.nan, -np.inf
    bad = batch._replace(next_obs=jnp.asarray(nxt), discount_mask=jnp.asarray(m))
    st0 = ag.init(jax.random.PRNGKey(1), hp())
    st1, info = update(st0, bad, hp(), sched(), jax.random.PRNGKey(2), jnp.int32(0))
    assert bool(ag.finite(st1, info))
    assert all(np.isfinite(v) for v in info.values())
    # ... and finite() sees a NaN weight or a non-finite loss
    broken = jax.tree.map(lambda x: x.at[(0,) * x.ndim].set(jnp.nan), st1.critic)
    assert not bool(ag.finite(st1.replace(critic=broken), info))
    assert not bool(ag.finite(st1, {**info, "actor_loss": jnp.float32(jnp.inf)}))
    assert not bool(ag.finite(st1.replace(log_alpha=jnp.float32(jnp.nan)), info))


def test_vmap_update_over_two_hyperparameter_structs_equals_separate_runs(small):
    ag, batch, update = small
    hs = jax.tree.map(lambda *x: jnp.stack(x), hp(actor_lr=1e-3, critic_lr=1e-3, tau=0.01,
                                                  init_alpha=0.2),
                      hp(actor_lr=3e-4, critic_lr=5e-3, tau=0.1, init_alpha=1.0))
    keys = jnp.stack([jax.random.PRNGKey(0)] * 2)
    states = jax.vmap(ag.init)(keys, hs)
    key, step, sc = jax.random.PRNGKey(9), jnp.int32(0), sched(lr_scale=0.7)
    out, info = jax.jit(jax.vmap(ag.update, in_axes=(0, None, 0, None, None, None)))(
        states, batch, hs, sc, key, step)
    assert info["critic_loss"].shape == (2,)
    for i in range(2):
        h = jax.tree.map(lambda x: x[i], hs)
        st_i, info_i = update(jax.jit(ag.init)(keys[i], h), batch, h, sc, key, step)
        for a, b in zip(jax.tree.leaves((st_i, info_i)),
                        jax.tree.leaves(jax.tree.map(lambda x: x[i], (out, info)))):
            np.testing.assert_allclose(a, b, rtol=2e-5, atol=1e-6)
    assert not np.allclose(out.log_alpha[0], out.log_alpha[1])


def test_act_samples_the_policy_and_passes_the_noise_state(small):
    ag, _, _ = small
    st = ag.init(jax.random.PRNGKey(1), hp())
    obs = jnp.asarray(np.random.default_rng(1).normal(size=(8, OBS)), jnp.float32)
    noise = jnp.asarray(np.random.default_rng(2).normal(size=(8, ACT)), jnp.float32)
    ctx = ActContext(jnp.float32(0.3), jnp.float32(5.0), noise, None)
    a1, n1, e1 = ag.act(st, obs, jax.random.PRNGKey(3), None, ctx)
    a2, _, _ = ag.act(st, obs, jax.random.PRNGKey(4), None, ctx)
    assert a1.shape == (8, ACT) and np.all(np.abs(np.asarray(a1)) <= 1.0)
    assert not np.allclose(a1, a2)  # stochastic
    np.testing.assert_array_equal(n1, noise)
    assert e1.shape == () and e1.dtype == jnp.float32 and float(e1) == 0.0
    mean, log_std = ag.actor_net.apply(st.actor, obs)
    want, _ = sample_tanh_gaussian(mean, log_std, jax.random.PRNGKey(3))
    np.testing.assert_allclose(a1, want, rtol=1e-6)
    # in the loop's warm-up: base.warmup's uniform actions
    k = jax.random.PRNGKey(3)
    aw, _, _ = ag.act(st, obs, k, None, ctx._replace(warm=jnp.bool_(True)))
    np.testing.assert_array_equal(aw, warmup(a1, k, jnp.bool_(True)))
    assert ag.eval_params(st, "online") is st.actor and ag.eval_params(st, "target") is st.actor
    np.testing.assert_allclose(ag.policy(st.actor, obs), jnp.tanh(mean), rtol=1e-6)


def test_spec_builders_and_registry():
    spec = spec_from_settings({"hidden": [32, 16]})
    assert spec == SACSpec(hidden=(32, 16), layer_norm=False, n_critics=2)
    assert hash(spec) == hash(SACSpec(hidden=(32, 16)))
    spec = spec_from_settings({"hidden": (8,), "layer_norm": True})
    assert spec.layer_norm and isinstance(make(3, 2, spec), SAC)
    assert make(3, 2, {"hidden": [8]}).spec == SACSpec(hidden=(8,))
    assert HParams is SACHParams and spec_from_settings({}) == SACSpec()
    st = SAC(3, 2, spec).init(jax.random.PRNGKey(0), hp())
    assert sac_eval_params(st, "online") is st.actor and sac_eval_params(st, "target") is st.actor
    from lapjax.agents import registry

    ag = registry.build("sac", 3, 2, registry.spec("sac", {"hidden": [8], "layer_norm": True}))
    assert isinstance(ag, SAC) and ag.spec.layer_norm
    h = registry.hparams("sac", {k: jnp.float32(v) for k, v in dict(
        actor_lr=1e-3, critic_lr=1e-3, alpha_lr=1e-3, tau=0.005, gamma=0.99,
        init_alpha=0.1).items()})
    assert isinstance(h, SACHParams)


# --------------------------------------------------------------------------- learning

NUM_ENVS, WARM_ITERS, ITERS, UTD, BATCH, EVAL_N = 16, 32, 500, 2, 128, 500


def _toy_trainer(env, ag, h, sc):
    """collect (ag.act on the vmapped env, auto-reset) -> ring insert -> UTD updates,
    under lax.scan: WARM_ITERS warm-up iterations (uniform actions, no updates) first."""
    p = env.params
    v_reset = jax.vmap(env.reset_fn, in_axes=(None, 0))
    v_step = jax.vmap(env.step_fn, in_axes=(None, 0, 0))
    cap = (WARM_ITERS + ITERS) * NUM_ENVS  # holds every transition: no wrap-around

    def collect(carry, key, warm):
        st, es, buf, ptr = carry
        k_act, k_reset = jax.random.split(key)
        ctx = ActContext(jnp.float32(0.0), jnp.float32(0.0),
                         jnp.zeros((NUM_ENVS, env.action_size)), jnp.bool_(warm))
        action, _, _ = ag.act(st, es.obs, k_act, None, ctx)
        nxt = v_step(p, es, action)
        done = nxt.done > 0.5
        terminal = done & ~(nxt.info["truncation"] > 0.5)  # truncation bootstraps
        tr = Transition(es.obs, action, nxt.reward, nxt.obs, 1.0 - terminal.astype(jnp.float32))
        idx = ptr + jnp.arange(NUM_ENVS)
        buf = jax.tree.map(lambda b, x: b.at[idx].set(x), buf, tr)
        fresh = v_reset(p, jax.random.split(k_reset, NUM_ENVS))
        es = jax.tree.map(lambda f, s: jnp.where(done.reshape((-1,) + (1,) * (s.ndim - 1)), f, s),
                          fresh, nxt)
        return st, es, buf, ptr + NUM_ENVS

    def iteration(carry, key):
        k_c, k_u = jax.random.split(key)
        st, es, buf, ptr = collect(carry, k_c, False)

        def one(st, k):
            k_s, k_up = jax.random.split(k)
            rows = jax.random.randint(k_s, (BATCH,), 0, ptr)
            return ag.update(st, jax.tree.map(lambda x: x[rows], buf), h, sc, k_up, jnp.int32(0))

        st, info = jax.lax.scan(one, st, jax.random.split(k_u, UTD))
        return (st, es, buf, ptr), jax.tree.map(jnp.mean, info)

    @jax.jit
    def train(key):
        k0, k1, k2, k3 = jax.random.split(key, 4)
        st = ag.init(k0, h)
        es = v_reset(p, jax.random.split(k1, NUM_ENVS))
        z = lambda *s: jnp.zeros((cap,) + s, jnp.float32)  # noqa: E731
        buf = Transition(z(env.observation_size), z(env.action_size), z(),
                         z(env.observation_size), z())
        carry = (st, es, buf, jnp.int32(0))
        carry, _ = jax.lax.scan(lambda c, k: (collect(c, k, True), None), carry,
                                jax.random.split(k2, WARM_ITERS))
        carry, info = jax.lax.scan(iteration, carry, jax.random.split(k3, ITERS))
        return carry[0], info

    @functools.partial(jax.jit, static_argnums=2)
    def success_rate(actor, key, random):
        """Fraction of EVAL_N episodes (fixed starts and goals) that reach the goal within
        the episode length, with ag.policy or uniform random actions."""
        es = v_reset(p, jax.random.split(key, EVAL_N))

        def body(c, k):
            es, hit, live = c
            a = (jax.random.uniform(k, (EVAL_N, env.action_size), minval=-1.0, maxval=1.0)
                 if random else ag.policy(actor, es.obs))
            nxt = v_step(p, es, a)
            hit = hit | (live & (nxt.info["success"] > 0.5))
            return (nxt, hit, live & ~(nxt.done > 0.5)), None

        init = (es, jnp.zeros(EVAL_N, bool), jnp.ones(EVAL_N, bool))
        (_, hit, _), _ = jax.lax.scan(body, init, jax.random.split(key, env.episode_length))
        return jnp.mean(hit)

    return train, success_rate


def test_learns_toy_reaching():
    """8,000 env steps and 1,000 updates (64 x 64): the deterministic policy reaches the
    goal far more often than uniform random actions (about 6 % here)."""
    env = ToyReach(episode_length=40)
    ag = SAC(env.observation_size, env.action_size, SACSpec(hidden=(64, 64)))
    h = hp(actor_lr=1e-3, critic_lr=1e-3, alpha_lr=1e-3, tau=0.005, gamma=0.95, init_alpha=0.1)
    train, success_rate = _toy_trainer(env, ag, h, sched(gamma=0.95))
    eval_key = jax.random.PRNGKey(123)
    st0 = ag.init(jax.random.PRNGKey(0), h)
    before = float(success_rate(st0.actor, eval_key, False))
    rand = float(success_rate(st0.actor, eval_key, True))
    st, info = train(jax.random.PRNGKey(0))
    after = float(success_rate(st.actor, eval_key, False))
    assert np.isfinite(np.asarray(info["critic_loss"])).all()
    assert bool(ag.finite(st, jax.tree.map(lambda x: x[-1], info)))
    assert rand < 0.2 and before < 0.3
    assert after > 0.9 and after > rand + 0.6, (before, rand, after)
    # the temperature was tuned down from its start as the policy's entropy fell
    assert float(info["alpha"][-1]) < 0.1 and float(info["entropy"][-1]) < float(info["entropy"][0])
