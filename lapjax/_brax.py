"""Import brax once, keeping its import-time prints off stdout.

``import brax`` imports ``mujoco.mjx``, whose optional ``warp`` backend prints
"Failed to import warp: ..." / "Failed to import mujoco_warp: ..." on *stdout* when the
``warp`` package is absent, which broke every ``--json`` output.  lapjax never uses that
GPU backend, so those two known lines are dropped; anything else printed during the
import is passed on to stderr.  Modules of lapjax that use brax import this module
first; a later ``import brax`` is then a cached no-op and prints nothing.
"""

from __future__ import annotations

import contextlib
import io
import sys

_captured = io.StringIO()
with contextlib.redirect_stdout(_captured):
    import brax  # noqa: F401

    try:  # brax imports it today; import it here too so a lazier brax stays quiet
        import mujoco.mjx  # noqa: F401
    except ImportError:
        pass
_rest = [line for line in _captured.getvalue().splitlines()
         if not line.startswith(("Failed to import warp:", "Failed to import mujoco_warp:"))]
if _rest:
    print("\n".join(_rest), file=sys.stderr)
del _captured, _rest
