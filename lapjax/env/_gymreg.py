"""lapjax's gymnasium ids, registered lazily: ``import lapjax`` imports neither gymnasium
nor JAX for it.

* ``"lapjax/Laparoscope-v0"``: :class:`lapjax.env.gym_adapter.LaparoscopeGymEnv`, vector entry
  point :class:`lapjax.env.gym_adapter.LaparoscopeVectorEnv`
  (``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")``);
* ``"lapjax/LaparoscopeGoal-v0"``: :class:`lapjax.env.gym_adapter.LaparoscopeGoalEnv`.

gymnasium 1.x loads no plugin entry points, so the registration is done here: at once when
gymnasium is already imported, otherwise by a one-shot import hook (a ``sys.meta_path``
finder) that registers the ids right after gymnasium's own import finishes.  Without
gymnasium installed nothing happens.  Registering uses only the entry-point strings; the
env module (and JAX) are imported by ``gymnasium.make``.
"""

from __future__ import annotations

import importlib.abc
import importlib.util
import sys

IDS = {
    "lapjax/Laparoscope-v0": {
        "entry_point": "lapjax.env.gym_adapter:LaparoscopeGymEnv",
        "vector_entry_point": "lapjax.env.gym_adapter:LaparoscopeVectorEnv",
    },
    "lapjax/LaparoscopeGoal-v0": {
        "entry_point": "lapjax.env.gym_adapter:LaparoscopeGoalEnv",
    },
}


def register() -> None:
    """Register :data:`IDS` with gymnasium (imports it; ids already there are kept)."""
    import gymnasium

    for env_id, kw in IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, **kw)


class _Loader(importlib.abc.Loader):
    """gymnasium's own loader, then :func:`register`."""

    def __init__(self, loader):
        self._loader = loader

    def create_module(self, spec):
        return self._loader.create_module(spec)

    def exec_module(self, module):
        module.__loader__ = self._loader  # gymnasium keeps its real loader
        if getattr(module, "__spec__", None) is not None:
            module.__spec__.loader = self._loader
        self._loader.exec_module(module)
        _uninstall()
        try:
            register()
        except Exception as e:  # never break gymnasium's import
            import warnings

            warnings.warn(f"lapjax: registering the gymnasium ids failed: {e}", stacklevel=2)

    def __getattr__(self, name):
        return getattr(self._loader, name)


class _Hook(importlib.abc.MetaPathFinder):
    """Finds gymnasium with the other finders and wraps its loader in :class:`_Loader`."""

    _busy = False

    def find_spec(self, fullname, path=None, target=None):
        if fullname != "gymnasium" or self._busy:
            return None
        self._busy = True
        try:
            spec = importlib.util.find_spec(fullname)
        finally:
            self._busy = False
        if spec is None or spec.loader is None:
            return None
        spec.loader = _Loader(spec.loader)
        return spec


def _uninstall() -> None:
    sys.meta_path[:] = [f for f in sys.meta_path if not isinstance(f, _Hook)]


def install() -> None:
    """Register now if gymnasium is imported, else when it is (called by ``import lapjax``)."""
    if "gymnasium" in sys.modules:
        try:
            register()
        except Exception:  # a gymnasium still being imported: nothing to register with yet
            pass
        return
    if not any(isinstance(f, _Hook) for f in sys.meta_path):
        sys.meta_path.insert(0, _Hook())
