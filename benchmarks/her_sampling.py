"""Hindsight sampling's "later steps of the same episode" count: the direct count over
the whole window (the code before 2026-12-17) against ``HERReplay._later_steps``'s
binary search, on a 6,250 x 16 ring (the efficient preset's buffer) with ~80-step
episodes, 1,000 batches of 256 rows in one jitted scan each.  Prints both sums (equal)
and the seconds per 1,000 batches (= ms per batch).

    python benchmarks/her_sampling.py
"""
import time, jax, jax.numpy as jnp, numpy as np
from lapjax.agents import her
slots, n, b, w = 6250, 16, 256, 600
rng = np.random.default_rng(0)
ep = np.cumsum(rng.random((slots, n)) < 1/80, axis=0).astype(np.int32)
ep_id = jnp.asarray(ep)
dummy = her.HERRow(mech=jnp.zeros((1,)), action=jnp.zeros((1,)))
R = her.HERReplay(slots * n, n, dummy, 1, b, w)
def old(ep_id, slot, env, own):
    ahead = (slot[:, None] + jnp.arange(1, w + 1)[None]) % slots
    return jnp.sum(ep_id[ahead, env[:, None]] == own[:, None], axis=1)
def new(ep_id, slot, env, own):
    return R._later_steps(ep_id, slot, env, own)
def many(f):
    def g(ep_id, key):
        def body(c, k):
            k1, k2 = jax.random.split(k)
            slot = jax.random.randint(k1, (b,), 0, slots); env = jax.random.randint(k2, (b,), 0, n)
            return c + f(ep_id, slot, env, ep_id[slot, env]).sum(), None
        return jax.lax.scan(body, 0, jax.random.split(key, 1000))[0]
    return jax.jit(g)
fo, fn = many(old), many(new)
k = jax.random.PRNGKey(1)
print("equal", int(fo(ep_id, k)), int(fn(ep_id, k)))
for name, f in [("old", fo), ("new", fn)] * 2:
    t0 = time.perf_counter(); jax.block_until_ready(f(ep_id, k)); print(name, (time.perf_counter() - t0), "ms per batch")
