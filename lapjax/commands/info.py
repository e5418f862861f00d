"""``lapjax info [--json]``: versions, backend, devices, processes and XLA flags in force.

    lapjax info             # readable
    lapjax info --json      # one JSON object (what benchmarks record as "device")

What a run's numbers came from: the lapjax, jax, jaxlib, brax, flax, optax and orbax
versions; the default backend and every device JAX sees (platform, kind, and memory
where the backend reports it); the process count and index (``jax.distributed``); the
default matmul precision (GPUs run float32 matmuls in TF32 unless it is "highest"; set
it with ``lapjax --matmul-precision`` or ``JAX_DEFAULT_MATMUL_PRECISION``) and
the ``XLA_FLAGS`` / ``JAX_*`` environment in force.
"""

from __future__ import annotations

import argparse
import os

from lapjax import jsonout


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print JSON")


def _version(dist: str) -> str | None:
    from importlib import metadata

    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def collect() -> dict:
    """The machine facts as a JSON-ready dict (imports JAX; safe to call anywhere)."""
    import jax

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
        "env": {k: v for k, v in sorted(os.environ.items())
                if k == "XLA_FLAGS" or k.startswith("JAX_")},
    }


def matmul_precision() -> str:
    """The default matmul precision in force: "default", "high", "highest" (or another
    value of ``jax_default_matmul_precision``); "default" when none was set."""
    import jax

    return str(jax.config.jax_default_matmul_precision or "default")


def device_record() -> dict:
    """The short device record every benchmark JSON and summary.json carries: backend,
    device kind and count, process count, and the matmul precision the numbers used."""
    import jax

    d = jax.devices()[0]
    return {"backend": jax.default_backend(), "kind": d.device_kind,
            "count": jax.device_count(), "process_count": jax.process_count(),
            "matmul_precision": matmul_precision()}


def device_label(rec: dict) -> str:
    """One line for a table heading, e.g. ``gpu: 1 x NVIDIA H100 80GB HBM3, matmul highest``."""
    procs = f", {rec['process_count']} processes" if rec.get("process_count", 1) > 1 else ""
    return (f"{rec['backend']}: {rec['count']} x {rec['kind']}{procs}, "
            f"matmul precision {rec.get('matmul_precision', 'default')}")


def run(args) -> int:
    info = collect()
    if args.json:
        print(jsonout.dumps(info, indent=1))
        return 0
    v = info["versions"]
    print("versions  " + "  ".join(f"{k} {v[k]}" for k in v))
    print(f"backend   {info['backend']}  ({info['device_count']} device(s), "
          f"{info['local_device_count']} local; process {info['process_index']} of "
          f"{info['process_count']})")
    for d in info["devices"]:
        mem = f"  {d['memory_bytes'] / 2**30:.1f} GiB" if "memory_bytes" in d else ""
        print(f"device    {d['id']}: {d['platform']} {d['kind']}{mem}")
    prec = info["matmul_precision"]
    note = {"gpu": " (float32 matmuls in TF32 on Ampere and newer cards; 'highest' for full float32)",
            "tpu": " (float32 matmuls in bfloat16 passes; 'highest' for full float32)"}
    print(f"matmul    precision {prec}"
          + (note.get(info["backend"], "") if prec != "highest" else "")
          + "  [lapjax --matmul-precision / JAX_DEFAULT_MATMUL_PRECISION]")
    print("env       " + (" ".join(f"{k}={val}" for k, val in info["env"].items()) or "(none)"))
    return 0
