"""The benchmark's three splits of training seeds and evaluation lesions, and the test ledger.

* ``development``: training seeds 0 .., lesion seed 0: tune and screen here;
* ``validation``: seeds 100 .., lesion seed 1: compare finished candidates;
* ``test``: seeds 1000-1009, lesion seed 2, sealed: only ``lapjax bench sample-efficiency
  --split test`` trains or evaluates there (:func:`check_sealed` refuses it elsewhere),
  at one budget per kind of method (:data:`TEST_BUDGET`), and every method it runs
  appends a ``started`` line to the committed ledger ``docs/results/test_ledger.csv``
  before its first step and a ``finished`` line after its last (:func:`append`), so an
  interrupted look at the test split is recorded too and a table can show how often a
  setting met the test split.  A peer run interrupted after some of its seeds goes on
  from the next seed under a ``resumed`` line: no seed meets the test split twice.
"""

from __future__ import annotations

import csv
import datetime
import hashlib
import json
import os
import platform
import subprocess
from pathlib import Path

from lapjax.errors import InputError
from lapjax.train.splits import (  # noqa: F401  (re-exported: the benchmark's view)
    SPLITS,
    TEST_FIRST_SEED,
    TEST_LESION_SEED,
    TEST_SEEDS,
    check_sealed,
)

#: (env-step budget, evaluation interval) of every method on the test split: on-policy
#: PPO needs far more env steps than the off-policy methods
TEST_BUDGET = {"off-policy": (30_000, 5_000), "ppo": (1_000_000, 50_000)}
LEDGER = Path("docs/results/test_ledger.csv")
LEDGER_FIELDS = ["date", "status", "method", "settings_hash", "commit", "machine", "seeds",
                 "lesion_seed", "eval_n", "budget", "eval_every", "smoke"]


def settings_hash(settings: dict) -> str:
    """12 hex digits of the SHA-256 of a method's recorded settings (canonical JSON)."""
    text = json.dumps(settings, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def commit() -> str:
    """The checkout's commit, ``+dirty`` when tracked files differ from it, or
    ``unknown`` outside a git checkout."""
    try:
        head = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], capture_output=True,
                              text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "diff", "--quiet", "HEAD", "--"], capture_output=True,
                               timeout=30).returncode != 0
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def machine() -> str:
    """The CPU model and core count, and the JAX backend with its device."""
    from lapjax.runs.devices import device_label, device_record

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next((ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name")),
                       cpu)
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores; {device_label(device_record())}"


def check_ledger(path: Path) -> None:
    """Refuse a ledger whose folder is missing (run from the repository root)."""
    if not path.parent.is_dir():
        raise InputError(f"--ledger: got {str(path)!r}, whose folder does not exist; run "
                         "from the repository root or pass --ledger PATH")
    if path.exists() and read(path) is None:
        raise InputError(f"--ledger: {str(path)!r} is not a ledger (header "
                         f"{','.join(LEDGER_FIELDS)})")


def append(path: Path, row: dict) -> None:
    """Append one line (the header first into a new file)."""
    new = not path.exists() or path.stat().st_size == 0
    with open(path, "a", newline="") as fh:
        w = csv.DictWriter(fh, LEDGER_FIELDS, lineterminator="\n")
        if new:
            w.writeheader()
        w.writerow(row)


def ledger_row(status: str, method: str, settings: dict, *, budget: int, eval_every: int,
               smoke: bool, eval_n: int, seeds: int = TEST_SEEDS) -> dict:
    """A ledger line (``status`` "started", "resumed" or "finished") of a method's test-split run,
    stamped now."""
    return {"date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "status": status, "method": method, "settings_hash": settings_hash(settings),
            "commit": commit(), "machine": machine(), "seeds": seeds,
            "lesion_seed": TEST_LESION_SEED, "eval_n": eval_n, "budget": budget,
            "eval_every": eval_every, "smoke": int(bool(smoke))}


def read(path: Path) -> list[dict] | None:
    """The ledger's lines ([] when the file is absent; None when it is not a ledger)."""
    if not path.exists():
        return []
    with open(path, newline="") as fh:
        r = csv.DictReader(fh)
        if r.fieldnames != LEDGER_FIELDS:
            return None
        return list(r)


def times_run(lines: list[dict], h: str | None = None, method: str | None = None) -> int:
    """How many full (not smoke) runs met the test split: those started with the settings
    of hash ``h`` (under whatever name), or under the name ``method`` (a ``resumed`` line
    goes on with a started run's remaining seeds: not another run)."""
    return sum(1 for ln in lines if ln["status"] == "started" and ln["smoke"] == "0"
               and (h is None or ln["settings_hash"] == h)
               and (method is None or ln["method"] == method))


def finished(lines: list[dict], h: str) -> bool:
    """Whether a run with the settings of hash ``h`` finished on the test split."""
    return any(ln["status"] == "finished" and ln["settings_hash"] == h for ln in lines)
