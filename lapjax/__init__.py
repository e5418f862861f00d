"""lapjax: JAX-accelerated laparoscope-arm planning and RL positioning (Yu et al., 2019).

Public API (lazy: importing :mod:`lapjax` does not import brax or the learner):

* planner: :class:`PlannerParams`, :func:`plan`, :class:`Plan`, :class:`Reason`, :func:`validate`
* environment: :class:`LaparoscopeEnv`, :class:`EnvParams`
* learner: :func:`make_train`, :class:`TrainConfig`

With gymnasium installed, ``import lapjax`` also registers the gymnasium ids
``"lapjax/Laparoscope-v0"`` and ``"lapjax/LaparoscopeGoal-v0"`` (lazily: when gymnasium is
imported; :mod:`lapjax.env._gymreg`).
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_EXPORTS = {
    "PlannerParams": "lapjax.model.planner",
    "Plan": "lapjax.model.planner",
    "Reason": "lapjax.model.planner",
    "plan": "lapjax.model.planner",
    "validate": "lapjax.model.planner",
    "LaparoscopeEnv": "lapjax.env.laparoscope",
    "EnvParams": "lapjax.env.laparoscope",
    "make_train": "lapjax.train.program",
    "TrainConfig": "lapjax.train.program",
}

__all__ = sorted(_EXPORTS) + ["__version__"]

from lapjax.env import _gymreg  # noqa: E402  (imports neither gymnasium nor JAX)

_gymreg.install()


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'lapjax' has no attribute {name!r}")
