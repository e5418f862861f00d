"""Golden files (tests only): the bytes a tiny run of each preset family writes, committed
under ``tests/golden/<family>/``, so a change that should not touch the numbers (a
refactor, a move between modules) is shown not to.

The runs are the ones other tests already train (no extra training): ``ring`` is
tests/test_checkpoint.py's uninterrupted tiny run (the fast preset's TD3, ring buffer),
``her-nstep-ou-decays`` and ``paper-ddpg`` are tests/test_resume_families.py's families
(hindsight relabeling with 3-step returns as ``efficient``; the paper's DDPG), ``sweep``
is tests/test_sweep.py's one-device sweep (2 groups x 3 grid points).

The bytes hold on one machine, backend and software version (docs/reproducibility.md, "What is and is
not bit-reproducible"): ``tests/golden/ENV.json`` records where they were written (jax,
jaxlib, the CPU model and its vector extensions); elsewhere the comparison is skipped
with a line saying why.  ``LAPJAX_UPDATE_GOLDEN=1`` writes the files and ``ENV.json``
instead (only for a change meant to change the numbers; say so in its commit).
"""

import json
import os
import shutil
from pathlib import Path

import pytest

GOLDEN = Path(__file__).parent / "golden"
UPDATE = os.environ.get("LAPJAX_UPDATE_GOLDEN") == "1"
FAMILIES = {"ring": ["metrics.csv", "eval.csv"],
            "her-nstep-ou-decays": ["metrics.csv", "eval.csv"],
            "paper-ddpg": ["metrics.csv", "eval.csv"],
            "sweep": ["results.csv", "metrics.csv", "groups/g001/eval.csv"]}


def fingerprint() -> dict:
    """Where bytes can be expected to repeat: jax, jaxlib, the CPU and its vector units."""
    import platform

    import jax
    import jaxlib

    model, flags = None, []
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name") and model is None:
                    model = line.split(":", 1)[1].strip()
                if line.startswith("flags"):
                    flags = sorted({f for f in line.split(":", 1)[1].split()
                                    if f.startswith(("avx", "amx", "fma", "f16c"))})
                    break
    except OSError:
        pass
    return {"jax": jax.__version__, "jaxlib": jaxlib.__version__, "machine": platform.machine(),
            "cpu": model or platform.processor(), "cpu_vector_flags": flags}


def check(family: str, run_dir: Path) -> None:
    """``run_dir``'s files of ``family`` equal the golden ones byte for byte (or, with
    ``LAPJAX_UPDATE_GOLDEN=1``, become them)."""
    here = fingerprint()
    env = GOLDEN / "ENV.json"
    if UPDATE:
        for name in FAMILIES[family]:
            dst = GOLDEN / family / name
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(Path(run_dir) / name, dst)
        env.write_text(json.dumps(here, indent=1) + "\n")
        return
    want = json.loads(env.read_text())
    if want != here:
        pytest.skip(f"golden files were written on {want}; this machine is {here}")
    for name in FAMILIES[family]:
        got = (Path(run_dir) / name).read_bytes()
        ref = (GOLDEN / family / name).read_bytes()
        if got != ref:
            a, b = got.split(b"\n"), ref.split(b"\n")
            i = next((i for i, (x, y) in enumerate(zip(a, b)) if x != y), min(len(a), len(b)))
            pytest.fail(f"{family}/{name}: differs from tests/golden from line {i + 1} "
                        f"({len(a)} vs {len(b)} lines): {a[i:i + 1]} vs {b[i:i + 1]}")
        assert got.count(b"\n") > 1  # a header and rows
