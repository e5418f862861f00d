"""DDPG/TD3 pieces against hand-derived references (lapjax.agents.ddpg, replay)."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from lapjax.agents.ddpg import (
    DDPG, NetworkSpec, Transition, UpdateHParams, cosine_scale, explore, linear_epsilon,
    linear_scale, ou_step, soft_update)
from lapjax.agents.replay import RingBuffer, make_buffer


def hp(**kw):
    d = dict(actor_lr=1e-3, critic_lr=1e-3, tau=0.01, gamma=0.9, critic_l1=0.0, critic_l2=0.0,
             actor_l2=0.0, target_noise=0.0, target_noise_clip=0.5, smooth_temporal=0.0,
             smooth_spatial=0.0, smooth_sigma=0.05)
    d.update(kw)
    return UpdateHParams(**{k: jnp.float32(v) for k, v in d.items()})


def _set(tree, path, value):
    d = tree
    for k in path[:-1]:
        d = d[k]
    d[path[-1]] = jnp.asarray(value, jnp.float32)


def test_critic_target_hand_derived():
    """y = r + gamma * m * Q'(s', mu'(s')) on a 1-hidden-unit critic, linear actor."""
    spec = NetworkSpec(hidden=(1,), action_layer=1, batch_norm=False, init="paper")
    ag = DDPG(1, 1, spec)
    st = ag.init(jax.random.PRNGKey(0), hp())
    ta = jax.tree.map(np.array, st.target_actor)
    tc = jax.tree.map(np.array, st.target_critic)
    # actor: mu(s) = tanh(w s + b) ; critic: Q = v * [relu(k s + c), a] + d
    w, b, k, c = 0.7, -0.2, 1.5, 0.1
    v = np.array([[[0.4], [-0.3]]]); d = 0.05
    _set(ta, ["params", "_Dense_0", "kernel"], [[w]]); _set(ta, ["params", "_Dense_0", "bias"], [b])
    # actor has a hidden layer of 1 unit too; make it identity-ish: hidden relu(1*s+0)
    ta["params"]["_Dense_0"]["kernel"] = jnp.array([[1.0]]); ta["params"]["_Dense_0"]["bias"] = jnp.array([0.0])
    ta["params"]["_Dense_1"]["kernel"] = jnp.array([[w]]); ta["params"]["_Dense_1"]["bias"] = jnp.array([b])
    q = tc["params"]["q"]
    q["_Dense_0"]["kernel"] = jnp.array([[[k]]]); q["_Dense_0"]["bias"] = jnp.array([[c]])
    q["_Dense_1"]["kernel"] = jnp.asarray(v, jnp.float32); q["_Dense_1"]["bias"] = jnp.array([[d]])
    st = st.replace(target_actor=ta, target_critic=tc)
    s2 = np.array([0.5, -1.0, 2.0], np.float32)
    r = np.array([1.0, -0.5, 0.25], np.float32)
    m = np.array([1.0, 1.0, 0.0], np.float32)
    batch = Transition(jnp.zeros((3, 1)), jnp.zeros((3, 1)), jnp.asarray(r),
                       jnp.asarray(s2[:, None]), jnp.asarray(m))
    y = ag.critic_target(st, batch, hp(gamma=0.9), jax.random.PRNGKey(1))
    a2 = np.tanh(w * np.maximum(s2, 0) + b)
    q2 = v[0, 0, 0] * np.maximum(k * s2 + c, 0) + v[0, 1, 0] * a2 + d
    np.testing.assert_allclose(np.asarray(y), r + 0.9 * m * q2, rtol=1e-6, atol=1e-6)
    # a terminal row does not bootstrap even from a non-finite next observation
    bad = batch._replace(next_obs=jnp.asarray([[0.5], [-1.0], [jnp.nan]]))
    y_bad = ag.critic_target(st, bad, hp(gamma=0.9), jax.random.PRNGKey(1))
    np.testing.assert_allclose(np.asarray(y_bad), np.asarray(y), rtol=0, atol=0)


def test_td3_target_is_min_of_twins():
    spec = NetworkSpec(hidden=(4,), action_layer=0, batch_norm=False, init="lecun", td3=True)
    ag = DDPG(2, 1, spec)
    st = ag.init(jax.random.PRNGKey(3), hp())
    s2 = jax.random.normal(jax.random.PRNGKey(4), (5, 2))
    batch = Transition(jnp.zeros((5, 2)), jnp.zeros((5, 1)), jnp.ones(5), s2, jnp.ones(5))
    y = ag.critic_target(st, batch, hp(gamma=0.5, target_noise=0.0), jax.random.PRNGKey(0))
    a2 = ag.policy(st.target_actor, s2)
    qs = ag.critic_net.apply(st.target_critic, s2, a2)
    assert qs.shape == (2, 5) and not np.allclose(qs[0], qs[1])
    np.testing.assert_allclose(y, 1.0 + 0.5 * np.minimum(qs[0], qs[1]), rtol=1e-6)


def _linear_agent(spec=None):
    """Actor mu = tanh(w s + b) (no hidden layer); critic Q = c_s s + c_a a + c0."""
    spec = spec or NetworkSpec(hidden=(), action_layer=0, batch_norm=False, init="paper")
    ag = DDPG(1, 1, spec)
    st = ag.init(jax.random.PRNGKey(0), hp())
    actor = {"params": {"_Dense_0": {"kernel": jnp.array([[0.8]]), "bias": jnp.array([0.1])}}}
    critic = {"params": {"q": {"_Dense_0": {"kernel": jnp.array([[[0.3], [-1.7]]]),
                                            "bias": jnp.array([[0.2]])}}}}
    return ag, st.replace(actor=actor, critic=critic)


def test_actor_gradient_hand_derived():
    ag, st = _linear_agent()
    s = jnp.array([[0.5], [-1.0], [2.0], [0.0]])
    g = jax.grad(lambda p: ag.actor_loss(p, {}, st.critic, s, hp())[0])(st.actor["params"])
    w, b, ca = 0.8, 0.1, -1.7
    sn = np.asarray(s)[:, 0]
    dtanh = 1 - np.tanh(w * sn + b) ** 2
    # L = -mean(ca * tanh(w s + b) + ...)  =>  dL/dw = -mean(ca * dtanh * s)
    np.testing.assert_allclose(g["_Dense_0"]["kernel"][0, 0], -np.mean(ca * dtanh * sn), rtol=1e-5)
    np.testing.assert_allclose(g["_Dense_0"]["bias"][0], -np.mean(ca * dtanh), rtol=1e-5)


def test_action_smoothing_loss_and_gradient_hand_derived():
    """CAPS terms on mu = tanh(w s + b): loss and dL/dw against NumPy, noise from the key."""
    spec = NetworkSpec(hidden=(), action_layer=0, batch_norm=False, init="paper",
                       action_smoothing=True)
    ag, st = _linear_agent(spec)
    s = jnp.array([[0.5], [-1.0], [2.0], [0.0]])
    s2 = jnp.array([[0.7], [-0.2], [1.0], [0.3]])
    lt, ls, sig = 0.3, 0.2, 0.1
    key = jax.random.PRNGKey(5)
    h = hp(smooth_temporal=lt, smooth_spatial=ls, smooth_sigma=sig)
    loss = lambda p: ag.actor_loss(p, {}, st.critic, s, h, s2, key)[0]  # noqa: E731
    w, b, ca, cs, c0 = 0.8, 0.1, -1.7, 0.3, 0.2
    x, x2 = np.asarray(s, np.float64)[:, 0], np.asarray(s2, np.float64)[:, 0]
    xn = x + sig * np.asarray(jax.random.normal(key, s.shape), np.float64)[:, 0]
    mu = lambda v: np.tanh(w * v + b)  # noqa: E731
    ref = (-np.mean(cs * x + ca * mu(x) + c0) + lt * np.mean((mu(x) - mu(x2)) ** 2)
           + ls * np.mean((mu(x) - mu(xn)) ** 2))
    np.testing.assert_allclose(float(loss(st.actor["params"])), ref, rtol=1e-5)
    d = lambda v: (1 - mu(v) ** 2) * v  # noqa: E731  d mu / d w
    gw = (-np.mean(ca * d(x)) + lt * np.mean(2 * (mu(x) - mu(x2)) * (d(x) - d(x2)))
          + ls * np.mean(2 * (mu(x) - mu(xn)) * (d(x) - d(xn))))
    g = jax.grad(loss)(st.actor["params"])
    np.testing.assert_allclose(g["_Dense_0"]["kernel"][0, 0], gw, rtol=1e-5)
    # weights 0 with the switch on: the plain deterministic policy gradient loss
    off = ag.actor_loss(st.actor["params"], {}, st.critic, s, hp(), s2, key)[0]
    np.testing.assert_allclose(float(off), -np.mean(cs * x + ca * mu(x) + c0), rtol=1e-6)


def test_action_smoothing_refuses_batch_norm():
    with pytest.raises(AssertionError, match="action_smoothing"):
        NetworkSpec(batch_norm=True, action_smoothing=True)
    from lapjax.errors import InputError
    from lapjax.train import presets
    with pytest.raises(InputError, match="^action_smoothing: got true with batch_norm = true"):
        presets.apply_overrides(presets.preset("paper"), {"action_smoothing": True})


def test_critic_gradient_with_l1_l2_hand_derived():
    ag, st = _linear_agent()
    s = np.array([0.5, -1.0, 2.0], np.float32); a = np.array([0.2, -0.4, 0.9], np.float32)
    y = np.array([1.0, 0.0, -1.0], np.float32)
    batch = Transition(jnp.asarray(s[:, None]), jnp.asarray(a[:, None]), None, None, None)
    l1, l2 = 0.1, 1e-3
    g = jax.grad(lambda p: ag.critic_loss(p, {}, batch, jnp.asarray(y), hp(critic_l1=l1, critic_l2=l2))[0])(
        st.critic["params"])
    W = np.array([0.3, -1.7]); c0 = 0.2
    x = np.stack([s, a], 1)
    err = x @ W + c0 - y
    gW = 2 * np.mean(err[:, None] * x, 0) + l1 * np.sign(W) + 2 * l2 * W
    np.testing.assert_allclose(g["q"]["_Dense_0"]["kernel"][0, :, 0], gW, rtol=1e-5)
    np.testing.assert_allclose(g["q"]["_Dense_0"]["bias"][0, 0], 2 * np.mean(err), rtol=1e-5)


def test_soft_update_arithmetic():
    rng = np.random.default_rng(0)
    t = {"a": rng.normal(size=(3, 4)).astype(np.float32), "b": {"c": rng.normal(size=5).astype(np.float32)}}
    o = jax.tree.map(lambda x: (x * 2 + 1).astype(np.float32), t)
    out = soft_update(t, o, jnp.float32(0.25))
    for k in (("a",), ("b", "c")):
        tt, oo, uu = t, o, out
        for kk in k:
            tt, oo, uu = tt[kk], oo[kk], uu[kk]
        np.testing.assert_allclose(uu, 0.25 * oo + 0.75 * tt, rtol=1e-6)
    same = soft_update(t, o, jnp.float32(1.0))
    np.testing.assert_array_equal(same["a"], o["a"])


def test_epsilon_schedule():
    e = lambda ep: float(linear_epsilon(jnp.float32(ep), 1.0, 0.1, 100.0))  # noqa: E731
    assert e(0) == pytest.approx(1.0)
    assert e(50) == pytest.approx(0.55)
    assert e(100) == pytest.approx(0.1)
    assert e(1000) == pytest.approx(0.1)


def test_ou_noise_is_stationary_unit_variance_with_geometric_autocorrelation():
    """AR(1) closed forms: var 1 from a stationary start, corr at lag k = (1 - theta)^k."""
    theta = 0.15
    n_chains, steps = 4000, 60
    x0 = jax.random.normal(jax.random.PRNGKey(0), (n_chains, 3))

    def body(x, k):
        x = ou_step(x, k, jnp.float32(theta))
        return x, x

    _, xs = jax.lax.scan(body, x0, jax.random.split(jax.random.PRNGKey(1), steps))
    xs = np.asarray(xs, np.float64)  # (steps, chains, 3)
    assert abs(xs.var() - 1.0) < 0.03
    for lag in (1, 5, 10):
        c = np.mean(xs[:-lag] * xs[lag:])
        assert c == pytest.approx((1 - theta) ** lag, abs=0.03), lag
    white = np.asarray(ou_step(x0, jax.random.PRNGKey(2), jnp.float32(1.0)))
    assert abs(np.mean(white * np.asarray(x0))) < 0.03  # theta = 1: no memory
    mu = jnp.full((n_chains, 3), 0.9)
    a = np.asarray(explore(mu, jax.random.PRNGKey(3), "ou", 0.0, jnp.float32(0.5), x0))
    np.testing.assert_allclose(a, np.clip(0.9 + 0.5 * np.asarray(x0), -1, 1), rtol=1e-6)
    with pytest.raises(ValueError, match="noise process"):
        explore(mu, jax.random.PRNGKey(3), "ou", 0.0, jnp.float32(0.5))


def test_lr_and_noise_schedules_against_optax():
    """cosine_scale is optax's cosine decay (alpha = final) on a progress fraction."""
    steps = 1000
    for final in (1.0, 0.3, 0.05, 0.0):
        ref = optax.cosine_decay_schedule(1.0, steps, alpha=final)
        for t in (0, 1, 250, 500, 999, 1000, 1500):
            got = float(cosine_scale(jnp.float32(t / steps), jnp.float32(final)))
            assert got == pytest.approx(float(ref(t)), abs=1e-6), (final, t)
        lin = optax.linear_schedule(1.0, final, steps)
        for t in (0, 100, 500, 1000, 2000):
            got = float(linear_scale(jnp.float32(t / steps), jnp.float32(final)))
            assert got == pytest.approx(float(lin(t)), abs=1e-6), (final, t)


def test_update_uses_the_hparams_learning_rate_not_the_stored_one():
    """UpdateHParams is the source of truth for the lr (schedules scale it per update):
    a state initialised with lr 1e-3 but updated with lr 0 keeps its parameters."""
    spec = NetworkSpec(hidden=(8,), action_layer=0, batch_norm=False, init="lecun")
    agent = DDPG(2, 1, spec)
    state = agent.init(jax.random.PRNGKey(0), hp())
    k = jax.random.split(jax.random.PRNGKey(1), 3)
    batch = Transition(obs=jax.random.normal(k[0], (16, 2)),
                       action=jax.random.uniform(k[1], (16, 1), minval=-1, maxval=1),
                       reward=jax.random.normal(k[2], (16,)), next_obs=jnp.ones((16, 2)),
                       discount_mask=jnp.ones((16,)))
    frozen, _ = agent.update(state, batch, hp(actor_lr=0.0, critic_lr=0.0), k[0])
    moved, _ = agent.update(state, batch, hp(), k[0])
    for name in ("actor", "critic"):
        old, new, new2 = (jax.tree.leaves(getattr(s, name)["params"])
                          for s in (state, frozen, moved))
        for a, b in zip(old, new):
            np.testing.assert_array_equal(a, b)
        assert any(not np.allclose(a, b) for a, b in zip(old, new2))
    assert float(frozen.critic_opt.hyperparams["learning_rate"]) == 0.0


def test_exploration_eps_and_gaussian():
    mu = jnp.full((20000, 3), 0.3)
    a = explore(mu, jax.random.PRNGKey(0), "eps", jnp.float32(0.25), jnp.float32(0.0))
    rand = np.any(np.asarray(a) != 0.3, axis=1)
    assert abs(rand.mean() - 0.25) < 0.02
    assert np.all(np.abs(np.asarray(a)) <= 1.0)
    np.testing.assert_array_equal(explore(mu, jax.random.PRNGKey(0), "eps", jnp.float32(0.0), 0.0), mu)
    g = explore(jnp.zeros((20000, 3)), jax.random.PRNGKey(1), "gaussian", 0.0, jnp.float32(0.1))
    assert abs(float(jnp.std(g)) - 0.1) < 0.005 and abs(float(jnp.mean(g))) < 0.005


def test_paper_init_range_and_shapes():
    spec = NetworkSpec()  # paper: 900-900-60, action at the 3rd hidden layer, BN
    ag = DDPG(20, 3, spec)
    st = jax.jit(ag.init)(jax.random.PRNGKey(0), hp())
    q = st.critic["params"]["q"]
    assert q["_Dense_2"]["kernel"].shape == (1, 900 + 3, 60)  # action enters layer 3
    for name, (i, o) in {"_Dense_0": (20, 900), "_Dense_1": (900, 900), "_Dense_3": (60, 1)}.items():
        lim = np.sqrt(6 / (i + o))
        for leaf in ("kernel", "bias"):
            x = np.asarray(q[name][leaf])
            assert np.abs(x).max() <= lim
            if x.size >= 60:
                assert np.abs(x).max() > 0.9 * lim
    assert len(st.critic["batch_stats"]["q"]) == 3  # state input + 2 pre-action layers
    assert len(st.actor["batch_stats"]) == 4  # state input + 3 hidden layers
    obs = jax.random.normal(jax.random.PRNGKey(1), (8, 20))
    policy = jax.jit(ag.policy)
    a = policy(st.actor, obs)
    assert a.shape == (8, 3) and np.all(np.abs(a) < 1)
    # eval mode: an action does not depend on the rest of the batch
    np.testing.assert_allclose(policy(st.actor, obs[:1])[0], a[0], rtol=1e-5, atol=1e-6)


def test_batchnorm_modes_in_update():
    spec = NetworkSpec(hidden=(8, 8, 4), action_layer=2, batch_norm=True)
    ag = DDPG(3, 2, spec)
    st = ag.init(jax.random.PRNGKey(0), hp())
    k = jax.random.split(jax.random.PRNGKey(1), 3)
    batch = Transition(jax.random.normal(k[0], (16, 3)) * 3 + 1, jnp.zeros((16, 2)), jnp.ones(16),
                       jax.random.normal(k[1], (16, 3)), jnp.ones(16))
    # one compiled update; do_actor as a traced bool (the training loop's TD3 delay path)
    update = jax.jit(ag.update)
    st2, _ = update(st, batch, hp(tau=0.5), k[2], jnp.bool_(True))
    # train mode moved the running statistics of online nets; targets follow by tau
    m0 = st.critic["batch_stats"]["q"]["BatchNorm_0"]["mean"]
    m1 = st2.critic["batch_stats"]["q"]["BatchNorm_0"]["mean"]
    assert not np.allclose(m0, m1)
    np.testing.assert_allclose(st2.target_critic["batch_stats"]["q"]["BatchNorm_0"]["mean"],
                               0.5 * m1 + 0.5 * m0, rtol=1e-5, atol=1e-7)
    # delayed actor (TD3): no actor/target change when do_actor is False
    st3, _ = update(st, batch, hp(), k[2], jnp.bool_(False))
    for a, b in zip(jax.tree.leaves(st3.actor), jax.tree.leaves(st.actor)):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(jax.tree.leaves(st3.target_critic), jax.tree.leaves(st.target_critic)):
        np.testing.assert_array_equal(a, b)


def test_inject_hyperparams_adam_matches_plain_adam():
    """Known trap: optax inject_hyperparams has had numerical differences with Adam."""
    key = jax.random.PRNGKey(0)
    p0 = {"w": jax.random.normal(key, (5, 3))}
    target = jnp.arange(15.0).reshape(5, 3) / 7
    loss = lambda p: jnp.sum((p["w"] - target) ** 2)  # noqa: E731

    def run(tx, steps=200):
        p, s = p0, tx.init(p0)
        for _ in range(steps):
            g = jax.grad(loss)(p)
            u, s = tx.update(g, s, p)
            p = optax.apply_updates(p, u)
        return p["w"]

    lr = 3e-3
    inj = lambda: optax.inject_hyperparams(optax.adam)(learning_rate=jnp.float32(lr))  # noqa: E731
    # one step: equal to float32 rounding
    np.testing.assert_allclose(run(inj(), 1), run(optax.adam(lr), 1), rtol=1e-6, atol=1e-8)
    # 200 steps: the known small drift (measured ~7e-5 relative, ~4e-6 absolute), no more
    plain = run(optax.adam(lr))
    injected = run(inj())
    np.testing.assert_allclose(injected, plain, rtol=3e-4, atol=2e-5)
    # traced lr under vmap equals separate optimizers
    lrs = jnp.array([1e-3, 3e-3])

    def traced(lr):
        tx = optax.inject_hyperparams(optax.adam)(learning_rate=lr)
        p, s = p0, tx.init(p0)
        for _ in range(20):
            u, s = tx.update(jax.grad(loss)(p), s, p)
            p = optax.apply_updates(p, u)
        return p["w"]

    both = jax.jit(jax.vmap(traced))(lrs)
    np.testing.assert_allclose(both[1], run(optax.adam(3e-3), 20), rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("kind", ["brax", "ring"])
def test_buffer_sampling_under_jit(kind):
    dummy = Transition(jnp.zeros(2), jnp.zeros(1), jnp.zeros(()), jnp.zeros(2), jnp.zeros(()))
    buf = make_buffer(kind, 64, dummy, 512)

    def rows(ids):
        ids = ids.astype(jnp.float32)
        return Transition(jnp.stack([ids, -ids], 1), ids[:, None], ids, jnp.stack([ids, ids], 1),
                          jnp.ones_like(ids))

    @jax.jit
    def fill_and_sample(key):
        st = buf.init(key)
        for c in range(6):  # 96 rows into 64 slots: the oldest 32 are dropped
            st = buf.insert_internal(st, rows(jnp.arange(16 * c, 16 * (c + 1))))
        st, b = buf.sample_internal(st)
        return st, b

    st, b = fill_and_sample(jax.random.PRNGKey(0))
    ids = np.asarray(b.reward)
    assert set(ids.astype(int)) <= set(range(32, 96))
    assert len(set(ids.astype(int))) > 55  # close to uniform over the 64 stored rows
    np.testing.assert_array_equal(np.asarray(b.obs[:, 1]), -ids)  # rows stay intact
    np.testing.assert_array_equal(np.asarray(b.action[:, 0]), ids)
    # vmapped over two buffers with different keys: different samples, same support
    sts, bs = jax.vmap(fill_and_sample)(jax.random.split(jax.random.PRNGKey(1), 2))
    assert not np.array_equal(bs.reward[0], bs.reward[1])
    # the key advances: a second sample differs
    _, b2 = jax.jit(buf.sample_internal)(st)
    assert not np.array_equal(b2.reward, b.reward)


def test_ring_buffer_partial_fill_samples_only_filled_rows():
    dummy = Transition(jnp.zeros(1), jnp.zeros(1), jnp.zeros(()), jnp.zeros(1), jnp.zeros(()))
    buf = RingBuffer(100, dummy, 1000)
    st = buf.init(jax.random.PRNGKey(0))
    ids = jnp.arange(1.0, 11.0)
    st = buf.insert_internal(st, Transition(ids[:, None], ids[:, None], ids, ids[:, None], ids))
    _, b = buf.sample_internal(st)
    assert set(np.asarray(b.reward).astype(int)) == set(range(1, 11))
