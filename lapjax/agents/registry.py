"""The agents the training loop can drive, by the settings key ``agent``.

One line per agent: its module (imported when first used) and the names of its
builders.  A module provides ``make(obs_size, action_size, spec)``, the agent's numeric
hyperparameter struct (``HParams``, whose fields are its ``update`` rows of the settings
table) and ``spec_from_settings(settings)`` (its static choices, hashable).  Adding an
agent: a module, a line here and its rows in :mod:`lapjax.train.settings`.
"""

from __future__ import annotations

import importlib
from typing import Any

#: agent name -> module implementing :class:`lapjax.agents.base.Agent`
AGENTS: dict[str, str] = {
    "ddpg": "lapjax.agents.ddpg",
    "td3": "lapjax.agents.ddpg",  # DDPG with td3 = true (twin critics, target smoothing)
    "sac": "lapjax.agents.sac",
    "crossq": "lapjax.agents.crossq",
}


def names() -> list[str]:
    return sorted(AGENTS)


def module(name: str):
    if name not in AGENTS:
        raise ValueError(f"agent: got {name!r}, allowed {', '.join(names())}")
    return importlib.import_module(AGENTS[name])


def spec(name: str, settings: dict) -> Any:
    """The agent's static spec from a (validated) setting."""
    return module(name).spec_from_settings(settings)


def build(name: str, obs_size: int, action_size: int, agent_spec: Any):
    """The agent object the loop drives."""
    return module(name).make(obs_size, action_size, agent_spec)


def hparams(name: str, values: dict) -> Any:
    """The agent's numeric hyperparameter struct from ``{field: array}``."""
    return module(name).HParams(**values)
