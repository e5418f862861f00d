"""Strict JSON (RFC 8259) for everything lapjax prints with ``--json`` or writes to a file.

JSON has no NaN or Infinity, and strict parsers (``jq``, JavaScript's ``JSON.parse``,
Python's ``json.loads(..., parse_constant=...)`` set to refuse them) reject the bare
``NaN`` that :func:`json.dumps` writes by default.  :func:`dumps` writes every
non-finite float as ``null`` (an undefined statistic, or a target never reached: the
file that holds it says which) and refuses anything else that is not JSON.
"""

from __future__ import annotations

import json
import math


def finite_or_none(x):
    """A copy of ``x`` with every NaN / ±inf float (also NumPy scalars) replaced by ``None``."""
    if isinstance(x, dict):
        return {k: finite_or_none(y) for k, y in x.items()}
    if isinstance(x, (list, tuple)):
        return [finite_or_none(y) for y in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if type(x).__module__ == "numpy" and hasattr(x, "item"):  # NumPy scalar
        return finite_or_none(x.item())
    return x


def dumps(x, **kw) -> str:
    """``json.dumps`` with NaN / ±inf as ``null``; ``allow_nan=False`` refuses any left."""
    return json.dumps(finite_or_none(x), allow_nan=False, **kw)


def loads_strict(text: str):
    """``json.loads`` that refuses ``NaN``, ``Infinity`` and ``-Infinity`` (tests use it)."""

    def refuse(name):
        raise ValueError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=refuse)
