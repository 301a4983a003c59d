"""MuJoCo physics world of the crawler on a heightfield, a gymnasium environment, event detection.

Needs the ``sim`` extra (``pip install 'safefilter[sim]'``: MuJoCo and gymnasium).
The MuJoCo-free parts import on their own: :mod:`safefilter.sim.events`
(event detection on state sequences), :mod:`safefilter.sim.localmap`
(local elevation map, :func:`~safefilter.sim.localmap.local_heightmap`),
:mod:`safefilter.sim.ackermann` and :mod:`safefilter.sim.model` (MJCF text).
The MuJoCo-backed names (``World``, ``TerrainEnv``, ...) are imported on first
access; without MuJoCo or gymnasium that access raises
:class:`~safefilter.errors.SimulationError` saying what to install.
``VectorSafetyFilterWrapper`` (filtering the actions of a ``gymnasium.vector.VectorEnv``
of TerrainEnvs or any other env) is defined with the other wrappers in
:mod:`safefilter.loop.vector` and named here too; it is imported on first access only,
so nothing here imports the closed loop.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "World",
    "RobotState",
    "STATE_FIELDS",
    "TerrainEnv",
    "RewardWeights",
    "CrawlerParams",
    "LocalMapConfig",
    "LocalMapper",
    "local_heightmap",
    "EventDetector",
    "EventRecord",
    "first_event",
    "EVENTS",
    "TERMINAL_EVENTS",
    "ackermann_targets",
    "VectorSafetyFilterWrapper",
]

# name -> submodule that defines it (imported lazily so that the MuJoCo-free parts
# work without the sim extra)
_LOCATIONS = {
    "World": "world",
    "RobotState": "world",
    "STATE_FIELDS": "world",
    "TerrainEnv": "env",
    "RewardWeights": "env",
    "CrawlerParams": "model",
    "LocalMapConfig": "localmap",
    "LocalMapper": "localmap",
    "local_heightmap": "localmap",
    "EventDetector": "events",
    "EventRecord": "events",
    "first_event": "events",
    "EVENTS": "events",
    "TERMINAL_EVENTS": "events",
    "ackermann_targets": "ackermann",
    # defined with the other gymnasium wrappers (a full module path: outside safefilter.sim)
    "VectorSafetyFilterWrapper": "safefilter.loop.vector",
}


def __getattr__(name: str) -> Any:
    try:
        module = _LOCATIONS[name]
    except KeyError:
        raise AttributeError(f"module 'safefilter.sim' has no attribute {name!r}") from None
    return getattr(importlib.import_module(module if "." in module else f"safefilter.sim.{module}"), name)


def __dir__() -> list[str]:
    return sorted(list(globals()) + __all__)
