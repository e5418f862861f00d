"""CrossQ (lapjax.agents.crossq): BatchRenorm against a NumPy reference, the joint critic
pass and its loss against hand-derived references, the policy delay, finiteness, vmap."""

from dataclasses import fields

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lapjax.agents import crossq
from lapjax.agents.base import ActContext, Schedule, Transition
from lapjax.agents.crossq import BatchRenorm, CrossQ, CrossQHParams, CrossQSpec

EPS = 1e-3


# --------------------------------------------------------------------------- references


class RefBatchRenorm:
    """NumPy (float64) batch renormalisation, Ioffe 2017, written from the paper."""

    def __init__(self, f, momentum, warmup, r_max=3.0, d_max=5.0, eps=EPS):
        self.mean, self.var, self.steps = np.zeros(f), np.ones(f), 0
        self.momentum, self.warmup, self.r_max, self.d_max, self.eps = (
            momentum, warmup, r_max, d_max, eps)

    def rd(self, x):
        """Unclipped and clipped r, d for the batch x at the current running stats."""
        mu, sb, s = x.mean(0), np.sqrt(x.var(0) + self.eps), np.sqrt(self.var + self.eps)
        r_raw, d_raw = sb / s, (mu - self.mean) / s
        if self.steps < self.warmup:
            return r_raw, d_raw, np.ones_like(mu), np.zeros_like(mu)
        return (r_raw, d_raw, np.clip(r_raw, 1 / self.r_max, self.r_max),
                np.clip(d_raw, -self.d_max, self.d_max))

    def train(self, x, scale, bias):
        x = np.asarray(x, np.float64)
        _, _, r, d = self.rd(x)
        mu, var = x.mean(0), x.var(0)  # biased variance
        y = ((x - mu) / np.sqrt(var + self.eps) * r + d) * scale + bias
        self.mean = self.momentum * self.mean + (1 - self.momentum) * mu
        self.var = self.momentum * self.var + (1 - self.momentum) * var
        self.steps += 1
        return y

    def eval(self, x, scale, bias):
        return (np.asarray(x, np.float64) - self.mean) / np.sqrt(self.var + self.eps) * scale + bias


def _brn_vars(module, f, scale, bias):
    v = module.init(jax.random.PRNGKey(0), jnp.zeros((4, f)), use_running_average=True)
    v = jax.tree.map(np.array, v)
    v["params"]["scale"], v["params"]["bias"] = (np.asarray(scale, np.float32),
                                                 np.asarray(bias, np.float32))
    return v


def _hp(**kw):
    d = dict(actor_lr=3e-3, critic_lr=3e-3, alpha_lr=3e-3, gamma=0.99, init_alpha=0.5)
    d.update(kw)
    return CrossQHParams(**{k: jnp.float32(v) for k, v in d.items()})


def _sched(gamma=0.9, lr_scale=1.0):
    return Schedule(jnp.float32(0.0), jnp.float32(lr_scale), jnp.float32(gamma))


def _batch(key, b, obs_size, action_size, mask=None):
    k = jax.random.split(key, 4)
    return Transition(
        obs=jax.random.normal(k[0], (b, obs_size)),
        action=jax.random.uniform(k[1], (b, action_size), minval=-1, maxval=1),
        reward=jax.random.normal(k[2], (b,)),
        next_obs=jax.random.normal(k[3], (b, obs_size)),
        discount_mask=jnp.ones((b,)) if mask is None else jnp.asarray(mask, jnp.float32))


def _ref_critic(critic_vars, x, i, warmup, momentum=0.99):
    """NumPy forward pass of critic ``i`` in train mode over the rows ``x`` = [s, a]
    (one set of batch statistics for all rows); returns (q, per-layer renorm refs)."""
    p = jax.tree.map(lambda t: np.asarray(t, np.float64)[i], critic_vars["params"]["q"])
    bs = jax.tree.map(lambda t: np.asarray(t)[i], critic_vars["batch_stats"]["q"])
    n_hidden = len([k for k in p if k.startswith("Dense")]) - 1
    refs, h = [], np.asarray(x, np.float64)
    for layer in range(n_hidden + 1):
        name = f"BatchRenorm_{layer}"
        ref = RefBatchRenorm(h.shape[1], momentum, warmup)
        ref.mean, ref.var = bs[name]["mean"].astype(np.float64), bs[name]["var"].astype(np.float64)
        ref.steps = int(bs[name]["steps"])
        assert ("bias" in p[name]) == (layer > 0)  # the input BatchRenorm has none
        h = ref.train(h, p[name]["scale"], p[name].get("bias", 0.0))
        refs.append(ref)
        if layer > 0:
            h = np.maximum(h, 0.0)
        if layer < n_hidden:
            assert "bias" not in p[f"Dense_{layer}"]  # BatchRenorm's bias replaces it
            h = h @ p[f"Dense_{layer}"]["kernel"]
    q = h @ p[f"Dense_{n_hidden}"]["kernel"] + p[f"Dense_{n_hidden}"]["bias"]
    return q[:, 0], refs


# --------------------------------------------------------------------------- BatchRenorm


def test_batch_renorm_train_and_eval_match_reference():
    """Consecutive train-mode batches: two warm-up (plain batch norm) then renorm with r
    and d clipped both ways and unclipped; outputs, running stats, counter; eval mode."""
    f, momentum, warmup = 3, 0.9, 2
    scale, bias = np.array([1.5, -0.5, 2.0]), np.array([0.1, 0.2, -0.3])
    mod = BatchRenorm(momentum=momentum, warmup_steps=warmup)
    v = _brn_vars(mod, f, scale, bias)
    ref = RefBatchRenorm(f, momentum, warmup)
    rng = np.random.default_rng(0)

    def batch(mean, std):  # exactly this batch mean and (biased) std per feature
        z = rng.normal(size=(16, f))
        return mean + std * (z - z.mean(0)) / z.std(0)

    batches = [
        batch(0.0, 1.0),
        batch(2.0, 3.0),  # warm-up, but far from the running stats
        batch(30.0, 20.0),  # r > r_max, d > d_max
        batch(-40.0, 0.01),  # r < 1/r_max, d < -d_max
        batch(1.0, 4.0),  # r, d inside their ranges (not 1, 0)
    ]
    apply = jax.jit(lambda v, x: mod.apply(v, x, use_running_average=False,
                                           mutable=["batch_stats"]))
    for t, x in enumerate(batches):
        x = x.astype(np.float32)
        r_raw, d_raw, r, d = ref.rd(x.astype(np.float64))
        if t == 1:  # the warm-up is doing something: renorm would differ here
            assert np.all(np.abs(r_raw - 1) > 0.2) and np.all(np.abs(d_raw) > 0.2)
            assert np.all(r == 1) and np.all(d == 0)
        if t == 2:
            assert np.all(r_raw > 3) and np.all(d_raw > 5)
            assert np.all(r == 3) and np.all(d == 5)
        if t == 3:
            assert np.all(r_raw < 1 / 3) and np.all(d_raw < -5)
        if t == 4:
            assert np.all((r > 1 / 3) & (r < 3) & (np.abs(r - 1) > 1e-2))
            assert np.all((np.abs(d) < 5) & (np.abs(d) > 1e-2))
        y, upd = apply(v, x)
        y_ref = ref.train(x, scale, bias)
        np.testing.assert_allclose(y, y_ref, rtol=2e-5, atol=2e-5)
        if t < warmup:  # plain batch norm
            bn = (x - x.mean(0)) / np.sqrt(x.var(0) + EPS) * scale + bias
            np.testing.assert_allclose(y, bn, rtol=2e-5, atol=2e-5)
        v = {**v, **jax.tree.map(np.array, upd)}
        np.testing.assert_allclose(v["batch_stats"]["mean"], ref.mean, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(v["batch_stats"]["var"], ref.var, rtol=1e-5, atol=1e-5)
        assert int(v["batch_stats"]["steps"]) == t + 1

    # eval mode: the running statistics; nothing changes
    x = rng.normal(1.0, 2.0, (7, f)).astype(np.float32)
    y, upd = mod.apply(v, x, use_running_average=True, mutable=["batch_stats"])
    np.testing.assert_allclose(y, ref.eval(x, scale, bias), rtol=2e-5, atol=2e-5)
    jax.tree.map(np.testing.assert_array_equal, dict(upd)["batch_stats"], v["batch_stats"])
    y1 = mod.apply(v, x[:1], use_running_average=True)  # per row, batch-independent
    np.testing.assert_allclose(y1, y[:1], rtol=1e-6, atol=1e-6)


def test_batch_renorm_init_does_not_move_statistics():
    mod = BatchRenorm(warmup_steps=0)
    v = mod.init(jax.random.PRNGKey(0), 5.0 + jnp.arange(12.0).reshape(4, 3),
                 use_running_average=False)
    np.testing.assert_array_equal(v["batch_stats"]["mean"], np.zeros(3))
    np.testing.assert_array_equal(v["batch_stats"]["var"], np.ones(3))
    assert int(v["batch_stats"]["steps"]) == 0


def test_batch_renorm_gradient_through_batch_stats_not_r_d():
    """d/dx sum(w * y) with r, d constants (the standard batch-norm backward times r):
    analytic and finite-difference references; the gradient were r and d not stopped
    (y = scale (x - mu) / sigma + bias) is far from it."""
    f, n = 2, 12
    scale, bias = np.array([1.3, -0.7]), np.array([0.2, 0.1])
    mod = BatchRenorm(momentum=0.99, warmup_steps=0)
    v = _brn_vars(mod, f, scale, bias)
    v["batch_stats"]["mean"] = np.array([0.4, -0.3], np.float32)
    v["batch_stats"]["var"] = np.array([2.0, 0.6], np.float32)
    rng = np.random.default_rng(1)
    x = rng.normal([0.9, -0.8], [1.8, 1.0], (n, f))
    w = rng.normal(size=(n, f))
    ref = RefBatchRenorm(f, 0.99, 0)
    ref.mean = v["batch_stats"]["mean"].astype(np.float64)
    ref.var = v["batch_stats"]["var"].astype(np.float64)
    r_raw, d_raw, r, d = ref.rd(x)
    assert np.all(r == r_raw) and np.all(d == d_raw)  # unclipped: clip hides nothing
    assert np.all(np.abs(r - 1) > 0.05) and np.all(np.abs(d) > 0.05)

    def loss(xx, params):
        y, _ = mod.apply({**v, "params": params}, xx, use_running_average=False,
                         mutable=["batch_stats"])
        return jnp.sum(jnp.asarray(w, jnp.float32) * y)

    gx, gp = jax.grad(loss, argnums=(0, 1))(jnp.asarray(x, jnp.float32), v["params"])

    mu, sb = x.mean(0), np.sqrt(x.var(0) + EPS)
    xh = (x - mu) / sb
    g = w * scale * r  # dL/d x_hat0, x_hat0 = (x - mu_B) / sigma_B
    gx_ref = (g - g.mean(0) - xh * (g * xh).mean(0)) / sb
    np.testing.assert_allclose(gx, gx_ref, rtol=1e-4, atol=1e-5)

    def ref_loss(xx):  # r, d frozen at the unperturbed batch's values
        m_, s_ = xx.mean(0), np.sqrt(xx.var(0) + EPS)
        return np.sum(w * (((xx - m_) / s_ * r + d) * scale + bias))

    h, fd = 1e-6, np.zeros_like(x)
    for idx in np.ndindex(*x.shape):
        e = np.zeros_like(x)
        e[idx] = h
        fd[idx] = (ref_loss(x + e) - ref_loss(x - e)) / (2 * h)
    np.testing.assert_allclose(gx, fd, rtol=1e-4, atol=1e-5)
    naive = w * scale / np.sqrt(ref.var + EPS)  # what r, d with gradients would give
    assert np.max(np.abs(np.asarray(gx) - naive)) > 0.1

    np.testing.assert_allclose(gp["scale"], np.sum(w * (xh * r + d), 0), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(gp["bias"], np.sum(w, 0), rtol=1e-5, atol=1e-5)


# --------------------------------------------------------------------------- critic


def _agent(hidden=(4,), obs_size=2, action_size=1, warmup=0, delay=3, seed=0):
    spec = CrossQSpec(hidden=hidden, policy_delay=delay, renorm_warmup=warmup)
    ag = CrossQ(obs_size, action_size, spec)
    return ag, ag.init(jax.random.PRNGKey(seed), _hp())


def _with_running_stats(critic, seed=0):
    """Non-trivial running statistics (so r, d matter after warm-up)."""
    rng = np.random.default_rng(seed)
    c = jax.tree.map(np.array, critic)
    for layer in c["batch_stats"]["q"].values():
        layer["mean"] = rng.normal(0.0, 0.5, layer["mean"].shape).astype(np.float32)
        layer["var"] = rng.uniform(0.5, 2.0, layer["var"].shape).astype(np.float32)
    return c


@pytest.mark.parametrize("warmup", [0, 1000])
def test_joint_pass_is_one_pass_over_the_concatenation(warmup):
    """Q(s, a) and Q(s', a') from the joint pass equal a reference evaluating each half
    with the statistics of the concatenated batch; separate passes differ; the kept
    batch_stats are the joint batch's."""
    ag, st = _agent(hidden=(4, 3), warmup=warmup)
    critic = _with_running_stats(st.critic)
    b = _batch(jax.random.PRNGKey(5), 6, 2, 1)
    a2 = jax.random.uniform(jax.random.PRNGKey(6), (6, 1), minval=-1, maxval=1) * 0.5 + 0.4
    q, q2, upd = ag.joint_q(critic, b.obs, b.action, b.next_obs + 1.5, a2)
    assert q.shape == q2.shape == (2, 6)
    x = np.concatenate([np.concatenate([b.obs, b.action], 1),
                        np.concatenate([b.next_obs + 1.5, a2], 1)], 0)
    for i in range(2):
        q_ref, refs = _ref_critic(critic, x, i, warmup)
        np.testing.assert_allclose(q[i], q_ref[:6], rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(q2[i], q_ref[6:], rtol=1e-4, atol=1e-5)
        for layer, ref in enumerate(refs):
            got = jax.tree.map(lambda t: np.asarray(t)[i], upd["batch_stats"]["q"])
            got = got[f"BatchRenorm_{layer}"]
            np.testing.assert_allclose(got["mean"], ref.mean, rtol=1e-5, atol=1e-5)
            np.testing.assert_allclose(got["var"], ref.var, rtol=1e-5, atol=1e-5)
            assert int(got["steps"]) == 1
    assert not np.allclose(q[0], q[1])  # the twins are independent
    # two separate train-mode passes (each half its own statistics) give other values
    sep = ag.critic_net.apply(critic, b.obs, b.action, train=True, mutable=["batch_stats"])[0]
    assert np.max(np.abs(np.asarray(sep) - np.asarray(q))) > 1e-2


def test_critic_loss_hand_derived_and_terminal_row():
    """loss = sum_i mean (Q_i(s, a) - y)^2, y = r + gamma m (min_i Q_i(s', a') - alpha
    log pi'), on a 3-row batch; the terminal row's log pi' is inf and stays out."""
    ag, st = _agent(hidden=(2,), obs_size=1, action_size=1, warmup=0)
    critic = _with_running_stats(st.critic, seed=3)
    s = np.array([[0.5], [-1.0], [2.0]], np.float32)
    a = np.array([[0.3], [-0.6], [0.9]], np.float32)
    s2 = np.array([[0.7], [-0.2], [1.1]], np.float32)
    a2 = np.array([[-0.4], [0.8], [0.1]], np.float32)
    r = np.array([1.0, -0.5, 0.25], np.float32)
    m = np.array([1.0, 0.81, 0.0], np.float32)
    logp = np.array([-0.7, 0.4, np.inf], np.float32)
    alpha, gamma = 0.3, 0.9
    batch = Transition(jnp.asarray(s), jnp.asarray(a), jnp.asarray(r), jnp.asarray(s2),
                       jnp.asarray(m))
    rest = {"batch_stats": critic["batch_stats"]}
    loss_fn = lambda p: ag.critic_loss(p, rest, batch, jnp.asarray(a2), jnp.asarray(logp),  # noqa: E731
                                       jnp.float32(alpha), jnp.float32(gamma))
    (loss, (upd, q_mean)), grads = jax.value_and_grad(loss_fn, has_aux=True)(critic["params"])

    x = np.concatenate([np.concatenate([s, a], 1), np.concatenate([s2, a2], 1)], 0)
    qs = [_ref_critic(critic, x, i, 0)[0] for i in range(2)]
    q_now, q_next = np.stack([q[:3] for q in qs]), np.stack([q[3:] for q in qs])
    y = r.astype(np.float64).copy()
    y[:2] += gamma * m[:2] * (q_next[:, :2].min(0) - alpha * logp[:2])
    loss_ref = np.sum(np.mean((q_now - y) ** 2, axis=1))
    np.testing.assert_allclose(loss, loss_ref, rtol=1e-5)
    np.testing.assert_allclose(q_mean, q_now.mean(), rtol=1e-5, atol=1e-6)
    assert all(np.all(np.isfinite(g)) for g in jax.tree.leaves(grads))


def test_update_wiring_gamma_lr_scale_and_stats():
    """update: a' sampled from pi(s'), discount sched.gamma (hp.gamma is not read),
    lr_scale = 0 leaves the weights and moves only the statistics (the joint pass's)."""
    ag, st = _agent(hidden=(8,), obs_size=2, action_size=2, warmup=0)
    batch = _batch(jax.random.PRNGKey(1), 5, 2, 2, mask=[1, 1, 0, 1, 0.9])
    key = jax.random.PRNGKey(7)
    new, info = jax.jit(ag.update)(st, batch, _hp(gamma=0.0), _sched(gamma=0.8, lr_scale=0.0),
                                   key, jnp.int32(1))
    kc, _ = jax.random.split(key)
    a2, logp2 = ag.sample(st.actor, batch.next_obs, kc)
    rest = {"batch_stats": st.critic["batch_stats"]}
    loss, (upd, q_mean) = ag.critic_loss(st.critic["params"], rest, batch, a2, logp2,
                                         jnp.exp(st.log_alpha), jnp.float32(0.8))
    np.testing.assert_allclose(info["critic_loss"], loss, rtol=1e-5)
    np.testing.assert_allclose(info["q"], q_mean, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(info["alpha"], 0.5, rtol=1e-6)
    jax.tree.map(np.testing.assert_array_equal, new.critic["params"], st.critic["params"])
    jax.tree.map(lambda x, y: np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-8),
                 new.critic["batch_stats"], upd["batch_stats"])
    assert np.all(np.asarray(new.critic["batch_stats"]["q"]["BatchRenorm_0"]["steps"]) == 1)
    assert info["actor_loss"] == 0.0  # step 1 with delay 3


def test_actor_loss_uses_eval_mode_critic():
    ag, st = _agent(hidden=(8,), obs_size=2, action_size=2, warmup=0)
    critic = _with_running_stats(st.critic)
    obs = jax.random.normal(jax.random.PRNGKey(2), (6, 2)) * 3.0 + 1.0
    key = jax.random.PRNGKey(3)
    loss, logp = ag.actor_loss(st.actor["params"], critic, obs, jnp.float32(0.2), key)
    a, logp_ref = ag.sample(st.actor, obs, key)
    q_eval = ag.critic_net.apply(critic, obs, a, train=False)
    q_train = ag.critic_net.apply(critic, obs, a, train=True, mutable=["batch_stats"])[0]
    np.testing.assert_allclose(logp, logp_ref, rtol=1e-6)
    np.testing.assert_allclose(loss, np.mean(0.2 * logp_ref - np.min(q_eval, 0)), rtol=1e-5)
    assert abs(float(loss) - float(np.mean(0.2 * logp_ref - np.min(q_train, 0)))) > 1e-3


# --------------------------------------------------------------------------- protocol


def test_policy_delay_actor_changes_at_steps_0_and_3():
    ag, st = _agent(hidden=(16,), obs_size=3, action_size=2, delay=3)
    upd = jax.jit(ag.update)
    hp, sched = _hp(), _sched()
    changed = []
    for t in range(6):
        b = _batch(jax.random.PRNGKey(100 + t), 32, 3, 2)
        new, info = upd(st, b, hp, sched, jax.random.PRNGKey(t), jnp.int32(t))
        moved = any(not np.array_equal(x, y) for x, y in
                    zip(jax.tree.leaves(new.actor), jax.tree.leaves(st.actor)))
        alpha_moved = not np.array_equal(new.log_alpha, st.log_alpha)
        critic_moved = any(not np.array_equal(x, y) for x, y in
                           zip(jax.tree.leaves(new.critic["params"]),
                               jax.tree.leaves(st.critic["params"])))
        assert moved == alpha_moved and critic_moved
        assert (float(info["actor_loss"]) != 0.0) == moved
        changed.append(moved)
        st = new
    assert changed == [True, False, False, True, False, False]


def test_finite_and_vmap_over_hparams():
    ag, _ = _agent(hidden=(16, 16), obs_size=3, action_size=2, delay=2, warmup=5)
    hps = [_hp(critic_lr=1e-3, init_alpha=0.2), _hp(critic_lr=1e-2, init_alpha=1.0)]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *hps)
    sched = _sched(gamma=0.95, lr_scale=0.7)
    key = jax.random.PRNGKey(0)

    def run(hp):
        def body(st, t):
            b = _batch(jax.random.fold_in(key, t), 32, 3, 2, mask=jnp.where(t % 4 == 0, 0.0, 1.0)
                       * jnp.ones(32))
            st, info = ag.update(st, b, hp, sched, jax.random.fold_in(key, 1000 + t), t)
            return st, info
        st = ag.init(key, hp)
        return jax.lax.scan(body, st, jnp.arange(12, dtype=jnp.int32))

    # the step stays unbatched under vmap: lax.cond keeps skipping the actor
    st_v, info_v = jax.jit(jax.vmap(run))(stacked)
    for j, hp in enumerate(hps):
        st_j, info_j = jax.jit(run)(hp)
        assert bool(ag.finite(st_j, jax.tree.map(lambda x: x[-1], info_j)))
        # the same run as the vmapped one, up to float32 reduction order (Adam turns the
        # float noise of the input BatchRenorm's bias, whose gradient is analytically 0
        # since the next layer renormalises, into lr-sized steps: compare what matters)
        for x, y in zip(jax.tree.leaves((st_j.actor, st_j.log_alpha)),
                        jax.tree.leaves((st_v.actor, st_v.log_alpha))):
            np.testing.assert_allclose(x, y[j], rtol=1e-3, atol=1e-4)
        for k in ("critic_loss", "q", "actor_loss", "alpha"):
            np.testing.assert_allclose(info_j[k], info_v[k][j], rtol=1e-3, atol=1e-5)
        np.testing.assert_array_equal(np.asarray(info_j["actor_loss"])[1::2], 0.0)
        assert np.all(np.asarray(info_j["actor_loss"])[0::2] != 0.0)
        steps = np.asarray(st_j.critic["batch_stats"]["q"]["BatchRenorm_1"]["steps"])
        assert np.all(steps == 12)
    assert not np.allclose(info_v["q"][0], info_v["q"][1])
    np.testing.assert_allclose(info_v["alpha"][:, 0], [0.2, 1.0], rtol=1e-6)
    assert all(np.isfinite(np.asarray(v)).all() for v in info_v.values())


def test_act_policy_eval_params_and_builders():
    ag, st = _agent(hidden=(8,), obs_size=3, action_size=2)
    obs = jax.random.normal(jax.random.PRNGKey(0), (4, 3))
    noise = jnp.full((4, 2), 0.25)
    ctx = ActContext(jnp.float32(0.1), jnp.int32(3), noise, None)
    a, n, eps = ag.act(st, obs, jax.random.PRNGKey(1), None, ctx)
    a2, _, _ = ag.act(st, obs, jax.random.PRNGKey(2), None, ctx)
    assert a.shape == (4, 2) and np.all(np.abs(a) < 1) and not np.allclose(a, a2)
    np.testing.assert_allclose(a, ag.sample(st.actor, obs, jax.random.PRNGKey(1))[0])
    np.testing.assert_array_equal(n, noise)
    assert eps.shape == () and float(eps) == 0.0
    for warm in (jnp.bool_(False), jnp.bool_(True)):  # the loop's uniform warm-up
        aw, _, _ = ag.act(st, obs, jax.random.PRNGKey(1), None, ctx._replace(warm=warm))
        assert aw.shape == a.shape and np.all(np.abs(aw) <= 1)
        assert np.allclose(aw, a) == (not bool(warm))
    mean, _ = ag.actor_net.apply(st.actor, obs)
    np.testing.assert_allclose(ag.policy(ag.eval_params(st, "online"), obs), np.tanh(mean),
                               rtol=1e-6)
    assert ag.eval_params(st, "target") is st.actor
    assert crossq.eval_params(st, "online") is crossq.eval_params(st, "target") is st.actor
    assert "batch_stats" not in st.actor
    assert [f.name for f in fields(CrossQHParams)] == [
        "actor_lr", "critic_lr", "alpha_lr", "gamma", "init_alpha"]
    assert crossq.HParams is CrossQHParams
    spec = crossq.spec_from_settings({"hidden": [32, 16], "crossq_renorm_warmup": 7})
    assert spec == CrossQSpec(hidden=(32, 16), policy_delay=3, renorm_warmup=7)
    hash(spec)
    assert crossq.make(3, 2, spec).spec is spec
    assert crossq.make(3, 2, {"hidden": [4], "policy_delay": 1}).spec.policy_delay == 1
    bad = {**jax.tree.map(np.array, st.critic)}
    bad["params"]["q"]["Dense_0"]["kernel"][0, 0, 0] = np.nan
    info = {"critic_loss": jnp.float32(0), "actor_loss": jnp.float32(0)}
    assert bool(ag.finite(st, info)) and not bool(ag.finite(st.replace(critic=bad), info))
