"""Devices and processes: what a run's numbers were computed on, and how its runs are
laid over every device of every process.

* machine facts: :func:`collect` (``lapjax info``), :func:`device_record` (the short
  record every ``summary.json`` and benchmark JSON carries), :func:`device_label`;
* the runs axis over devices: a 1-D mesh named ``"runs"`` (:func:`run_mesh`), each
  leaf's leading axis padded (:func:`pad_runs`) and split along it (:func:`shard_runs`),
  the vmapped program run per device under ``shard_map`` (:func:`sharded_program`), and
  the outputs gathered back (:func:`to_host`); :class:`Placement` says which layout a run
  uses.  No collectives inside the program: runs are independent;
* processes: :func:`distributed_init` (``jax.distributed``), :func:`watch_peers` (a lost
  process ends the others), :func:`agree` (a flag of any process).

The program itself (:mod:`lapjax.train.program`) never sees a device or a mesh; the driver
(:mod:`lapjax.runs.driver`) uses this module.
"""

from __future__ import annotations

import os
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from lapjax.errors import InputError, LostProcess
from lapjax.train.program import over_runs

# =========================================================================== machine facts

def _version(dist: str) -> str | None:
    from importlib import metadata

    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def collect() -> dict:
    """The machine facts as a JSON-ready dict (imports JAX; safe to call anywhere)."""
    import lapjax

    devices = []
    for d in jax.devices():
        row = {"id": d.id, "platform": d.platform, "kind": d.device_kind,
               "process_index": d.process_index}
        try:
            stats = d.memory_stats() or {}
        except Exception:  # noqa: BLE001 - backends without memory stats (CPU) raise or return None
            stats = {}
        if "bytes_limit" in stats:
            row["memory_bytes"] = int(stats["bytes_limit"])
        devices.append(row)
    return {
        "versions": {"lapjax": lapjax.__version__, "python": os.sys.version.split()[0],
                     **{k: _version(k) for k in ("jax", "jaxlib", "brax", "flax", "optax",
                                                 "orbax-checkpoint", "numpy")}},
        "backend": jax.default_backend(),
        "device_count": jax.device_count(),
        "local_device_count": jax.local_device_count(),
        "devices": devices,
        "process_count": jax.process_count(),
        "process_index": jax.process_index(),
        "matmul_precision": matmul_precision(),
        # the persistent compilation cache in force (lapjax.cli turns it on; None: off)
        "compilation_cache": jax.config.jax_compilation_cache_dir or None,
        "env": {k: v for k, v in sorted(os.environ.items())
                if k == "XLA_FLAGS" or k.startswith("JAX_")},
    }


def matmul_precision() -> str:
    """The default matmul precision in force: "default", "high", "highest" (or another
    value of ``jax_default_matmul_precision``); "default" when none was set."""
    return str(jax.config.jax_default_matmul_precision or "default")


def device_record() -> dict:
    """The short device record every benchmark JSON and summary.json carries: backend,
    device kind and count, process count, and the matmul precision the numbers used."""
    d = jax.devices()[0]
    return {"backend": jax.default_backend(), "kind": d.device_kind,
            "count": jax.device_count(), "process_count": jax.process_count(),
            "matmul_precision": matmul_precision()}


def device_label(rec: dict) -> str:
    """One line for a table heading, e.g. ``gpu: 1 x NVIDIA H100 80GB HBM3, matmul highest``."""
    procs = f", {rec['process_count']} processes" if rec.get("process_count", 1) > 1 else ""
    return (f"{rec['backend']}: {rec['count']} x {rec['kind']}{procs}, "
            f"matmul precision {rec.get('matmul_precision', 'default')}")


# =========================================================================== devices
# The runs axis (grid points x seeds) over every device of every process: a 1-D mesh,
# each leaf's leading axis split along it, the vmapped program run per device under
# ``shard_map`` (no collectives: runs are independent).  The program itself
# (:mod:`lapjax.train.program`) never sees a device or a mesh.

RUNS_AXIS = "runs"


def run_mesh(devices=None):
    """A 1-D :class:`jax.sharding.Mesh` named ``"runs"`` over ``devices`` (default: every
    device of every process, ``jax.devices()``)."""
    import numpy as np
    from jax.sharding import Mesh

    devs = list(jax.devices() if devices is None else devices)
    return Mesh(np.array(devs), (RUNS_AXIS,))


def padded_count(n_runs: int, mesh) -> int:
    """``n_runs`` rounded up to a multiple of the mesh's device count."""
    d = mesh.size
    return -(-n_runs // d) * d


def pad_runs(tree, n: int):
    """Host copy of ``tree`` with every leaf's leading (runs) axis extended to ``n`` by
    repeating its last run.  The copies are computed like any run and masked out of every
    output by the driver (it keeps the first ``len(runs)`` entries)."""
    import numpy as np

    def pad(x):
        x = np.asarray(x)
        if x.shape[0] == n:
            return x
        return np.concatenate([x, np.repeat(x[-1:], n - x.shape[0], axis=0)], axis=0)

    return jax.tree.map(pad, tree)


def shard_runs(tree, mesh):
    """Every leaf's leading axis split over the mesh's ``"runs"`` axis
    (``NamedSharding(mesh, P("runs"))``); the leading size must be a multiple of the
    device count (:func:`pad_runs`).  Leaves are host data (NumPy or addressable arrays);
    each process materialises only the shards of its own devices, so this also builds
    the global arrays of a multi-process run."""
    import numpy as np
    from jax.sharding import NamedSharding, PartitionSpec

    sharding = NamedSharding(mesh, PartitionSpec(RUNS_AXIS))

    def put(x):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])

    return jax.tree.map(put, tree)


def replicate(tree, mesh):
    """Every leaf whole on every device of the mesh (``NamedSharding(mesh, P())``)."""
    import numpy as np
    from jax.sharding import NamedSharding, PartitionSpec

    sharding = NamedSharding(mesh, PartitionSpec())

    def put(x):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])

    return jax.tree.map(put, tree)


def to_host(tree, n_runs: int):
    """NumPy copy of the first ``n_runs`` runs of every leaf (the padding dropped), on
    every process: ``multihost_utils.process_allgather`` across processes (a collective:
    every process must call it), ``jax.device_get`` within one."""
    import numpy as np

    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        with _collective("gathering the chunk's outputs"):
            tree = multihost_utils.process_allgather(tree, tiled=True)
    else:
        tree = jax.device_get(tree)
    return jax.tree.map(lambda x: np.asarray(x)[:n_runs], tree)


class Placement(NamedTuple):
    """How a run's arrays are laid out: ``sharded`` False is one device, one process
    (the plain jitted programs); otherwise the padded runs axis over ``mesh``."""

    mesh: Any
    n_runs: int
    padded: int
    sharded: bool

    def place(self, tree):
        """Host runs (``n_runs`` or ``padded`` of them) -> the program's input layout."""
        if not self.sharded:
            return jax.tree.map(jnp.asarray, tree)
        return shard_runs(pad_runs(tree, self.padded), self.mesh)

    def whole(self, tree):
        return tree if not self.sharded else replicate(tree, self.mesh)


def placement(n_runs: int, mesh=None) -> Placement:
    mesh = run_mesh() if mesh is None else mesh
    sharded = mesh.size > 1 or jax.process_count() > 1
    return Placement(mesh, n_runs, padded_count(n_runs, mesh) if sharded else n_runs, sharded)


_SHARDED: dict = {}  # (id(trainer), mesh) -> (trainer, ShardedProgram)


class ShardedProgram(NamedTuple):
    """A trainer's vmapped init / chunk / evaluate under ``shard_map`` over a runs mesh:
    each device runs the vmapped program on its own block of runs."""

    init: Any
    chunk: Any
    evaluate: Any


def sharded_program(trainer, mesh) -> ShardedProgram:
    """:class:`ShardedProgram` of a :class:`lapjax.train.program.Trainer` (cached per process
    on the trainer and the mesh).  Inputs: state / hyperparameters / keys sharded with
    :func:`shard_runs`, ``start_iter`` and lesion keys :func:`replicate`-d."""
    import functools

    from jax.sharding import PartitionSpec as P

    hit = _SHARDED.get((id(trainer), mesh))
    if hit is not None and hit[0] is trainer:
        return hit[1]
    R, W = P(RUNS_AXIS), P()

    def smap(f, in_specs):
        return jax.shard_map(f, mesh=mesh, in_specs=in_specs, out_specs=R, check_vma=False)

    b = trainer.config.run_block  # each device computes its runs in blocks of b (over_runs)
    init = jax.jit(smap(over_runs(trainer.init, (0, 0), b), (R, R)))
    chunk = jax.jit(smap(over_runs(trainer.chunk, (0, 0, None), b), (R, R, W)),
                    donate_argnums=(0,))

    @functools.partial(jax.jit, static_argnums=(3,))
    def evaluate(actor_vars, hp, lesion_keys, episode_length):
        ev = over_runs(trainer.evaluate, (0, 0, None, None), b)
        return smap(lambda a, h, k: ev(a, h, k, episode_length), (R, R, W))(
            actor_vars, hp, lesion_keys)

    prog = ShardedProgram(init, chunk, evaluate)
    _SHARDED[(id(trainer), mesh)] = (trainer, prog)
    return prog


# =========================================================================== processes

def distributed_init(coordinator: str | None = None, num_processes: int | None = None,
                     process_id: int | None = None) -> bool:
    """Join a multi-process JAX run: ``jax.distributed.initialize(coordinator,
    num_processes, process_id)`` when the three are given, or ``initialize()`` with no
    arguments under a Slurm step of more than one task (JAX reads the ``SLURM_*``
    variables itself); nothing otherwise.  Must run before JAX touches a device.
    Returns whether it initialised.  Raises InputError on an incomplete or bad set."""
    import os

    given = [coordinator is not None, num_processes is not None, process_id is not None]
    if any(given) and not all(given):
        raise InputError("--coordinator, --num-processes, --process-id: got only some, "
                         "allowed all three or none")
    if all(given):
        host, _, port = str(coordinator).rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise InputError(f"--coordinator: got {coordinator!r}, allowed HOST:PORT")
        if num_processes < 1:
            raise InputError(f"--num-processes: got {num_processes}, allowed >= 1")
        if not 0 <= process_id < num_processes:
            raise InputError(f"--process-id: got {process_id}, allowed 0..{num_processes - 1}")
        jax.distributed.initialize(coordinator, num_processes, process_id)
        watch_peers()
        return True
    slurm = ("SLURM_JOB_ID", "SLURM_STEP_NODELIST", "SLURM_NTASKS", "SLURM_PROCID",
             "SLURM_LOCALID")
    if all(v in os.environ for v in slurm) and int(os.environ["SLURM_NTASKS"]) > 1:
        jax.distributed.initialize()
        watch_peers()
        return True
    return False


PEER_TIMEOUT_ENV = "LAPJAX_PEER_TIMEOUT_S"
PEER_TIMEOUT_S = 30.0  # default: a process silent this long is taken as lost
LOST_PEER_EXIT = 75  # EX_TEMPFAIL: rerun the same command on every process to resume


def watch_peers(timeout_s: float | None = None, beat_s: float = 1.0) -> None:
    """A daemon thread that ends this process when another process of the run is lost.

    Every process writes a beat counter into the JAX distributed key-value store each
    ``beat_s`` and reads the others'.  A process whose counter has not moved for
    ``timeout_s`` (default ``LAPJAX_PEER_TIMEOUT_S`` or 30 s; the coordinator, process 0,
    counts as lost when the store stops answering that long) is lost -- killed, crashed
    or preempted: this process prints one line naming it and exits with
    :data:`LOST_PEER_EXIT` (75), instead of blocking in the next collective until JAX's
    own heartbeat timeout (100 s) aborts it with a C++ stack trace.  A process that
    exits normally (also after Ctrl-C, SIGTERM or an error) says so first (``atexit``),
    so the others do not take it as lost.  Completed chunks are checkpointed: rerunning
    the same command on every process resumes.  Uses the store of ``jax._src.distributed``
    (JAX has no public handle on it)."""
    import atexit
    import os
    import sys
    import threading
    import time

    from jax._src import distributed

    client = distributed.global_state.client
    me, n = jax.process_index(), jax.process_count()
    if client is None or n < 2:
        return
    timeout_s = float(os.environ.get(PEER_TIMEOUT_ENV, PEER_TIMEOUT_S)
                      if timeout_s is None else timeout_s)
    prefix = "lapjax/peers"

    def done():
        try:
            client.key_value_set(f"{prefix}/done/{me}", "1", allow_overwrite=True)
        except Exception:  # the store may already be gone
            pass

    atexit.register(done)

    def lost(p: int, why: str) -> None:
        print(f"lapjax: process {p} of {n} was lost ({why} for {timeout_s:g} s: killed, "
              f"crashed or preempted); process {me} stops too (exit {LOST_PEER_EXIT}). "
              "Completed chunks are checkpointed: rerun the same command on every process "
              "to resume", file=sys.stderr, flush=True)
        os._exit(LOST_PEER_EXIT)

    def loop():
        count, t0 = 0, time.monotonic()
        seen = {p: (None, t0) for p in range(n) if p != me}
        store_ok = t0
        while True:
            count += 1
            now = time.monotonic()
            try:
                client.key_value_set(f"{prefix}/beat/{me}", str(count), allow_overwrite=True)
                for p in list(seen):
                    if _try_get(client, f"{prefix}/done/{p}") is not None:
                        del seen[p]  # it finished: silence from it is expected
                        continue
                    v = _try_get(client, f"{prefix}/beat/{p}")
                    if v != seen[p][0]:
                        seen[p] = (v, now)
                store_ok = now
            except Exception:  # the store (process 0) does not answer
                if me != 0 and now - store_ok > timeout_s:
                    lost(0, "the coordinator did not answer")
            for p, (_, t) in seen.items():
                if now - t > timeout_s and now - store_ok <= beat_s * 5:
                    lost(p, "no heartbeat")
            time.sleep(beat_s)

    threading.Thread(target=loop, name="lapjax-peers", daemon=True).start()


def _try_get(client, key: str):
    """The store's value at ``key``, None while it is unset."""
    try:
        return client.key_value_try_get(key)
    except Exception as e:
        if "NOT_FOUND" in str(e) or "not found" in str(e).lower():
            return None
        raise


def agree(flag: bool) -> bool:
    """``flag`` of any process (a collective when there are several)."""
    if jax.process_count() == 1:
        return flag
    import numpy as np
    from jax.experimental import multihost_utils

    with _collective("agreeing on a stop"):
        return bool(np.asarray(multihost_utils.process_allgather(np.int32(flag))).any())


class _collective:
    """Turns the failure of a collective across processes (a peer that died closes its
    connections: gloo raises at once) into :class:`lapjax.errors.LostProcess`."""

    def __init__(self, what: str):
        self.what = what

    def __enter__(self):
        return self

    def __exit__(self, tp, e, tb):
        if e is None or not isinstance(e, Exception) or isinstance(e, LostProcess):
            return False
        first = (str(e).splitlines() or [""])[0][:300]
        raise LostProcess(
            f"process {jax.process_index()} of {jax.process_count()}: a collective with "
            f"the other processes failed while {self.what} ({first}): another process was "
            "lost (killed, crashed or preempted). Completed chunks are checkpointed: rerun "
            "the same command on every process to resume") from None
