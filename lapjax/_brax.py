"""Import brax once with its import-time noise sent to stderr.

``import brax`` imports ``mujoco.mjx``, whose optional ``warp`` backend prints
"Failed to import warp: ..." on *stdout* when the ``warp`` package is absent, which
breaks every ``--json`` output.  Modules of lapjax that use brax import this module
first; a later ``import brax`` is then a cached no-op and prints nothing.
"""

from __future__ import annotations

import contextlib
import sys

with contextlib.redirect_stdout(sys.stderr):
    import brax  # noqa: F401

    try:  # brax imports it today; import it here too so a lazier brax stays quiet
        import mujoco.mjx  # noqa: F401
    except ImportError:
        pass
