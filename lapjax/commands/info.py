"""``lapjax info [--json]``: versions, backend, devices, processes and XLA flags in force.

    lapjax info             # readable
    lapjax info --json      # one JSON object (what benchmarks record as "device")

What a run's numbers came from: the lapjax, jax, jaxlib, brax, flax, optax and orbax
versions; the default backend and every device JAX sees (platform, kind, and memory
where the backend reports it); the process count and index (``jax.distributed``); the
default matmul precision (GPUs run float32 matmuls in TF32 unless it is "highest"; set
it with ``lapjax --matmul-precision`` or ``JAX_DEFAULT_MATMUL_PRECISION``) and
the persistent compilation cache directory (``LAPJAX_COMPILATION_CACHE``, off: None) and
the ``XLA_FLAGS`` / ``JAX_*`` environment in force.
"""

from __future__ import annotations

import argparse

from lapjax import jsonout
from lapjax.runs.devices import collect


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print JSON")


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
    print(f"cache     {info['compilation_cache'] or 'off'}  [LAPJAX_COMPILATION_CACHE; 0: off]")
    print("env       " + (" ".join(f"{k}={val}" for k, val in info["env"].items()) or "(none)"))
    return 0
