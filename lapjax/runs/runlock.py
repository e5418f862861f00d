"""One writer per run directory: ``DIR/.lock``.

``lapjax train`` (fresh or ``--resume``) and ``lapjax sweep`` (the sweep directory and
each group's run directory) hold an exclusive lock on
``DIR/.lock`` for as long as it writes DIR, and writes its pid into the file.  The lock
is ``fcntl.flock`` on that file, taken without waiting: the kernel grants it atomically
to one process, and releases it when that process exits in any way (also SIGKILL or a
crash), so a lock left behind by a dead process is stale by construction and the next
writer takes it over.  A second writer while the first is alive is refused with
:class:`lapjax.errors.InputError` naming the holder's pid.  The file itself stays (it
holds the pid of the last writer); only the lock on it matters.

No heavy imports here: a lock can be taken or tested before JAX is imported.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

from lapjax.errors import InputError

LOCK_NAME = ".lock"


class RunLock:
    """An acquired lock on ``run_dir``; ``release()`` (or ``with``) gives it back."""

    def __init__(self, run_dir, fd: int):
        self.path = Path(run_dir) / LOCK_NAME
        self._fd: int | None = fd

    def release(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> "RunLock":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def holder(run_dir) -> int | None:
    """The pid written in ``DIR/.lock`` (the current or last writer), if any."""
    try:
        text = (Path(run_dir) / LOCK_NAME).read_text().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def acquire(run_dir) -> RunLock:
    """Lock ``run_dir`` (created if missing) for this process, or raise InputError
    naming the live process that holds it."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / LOCK_NAME
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        pid = holder(run_dir)
        who = f"process {pid}" if pid is not None else "another process"
        raise InputError(f"--out: got {str(run_dir)!r}, allowed a directory no other process is "
                         f"writing (it is in use by {who}, lock {path}; one writer per run "
                         "directory: wait for it to finish or stop it)") from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return RunLock(run_dir, fd)
