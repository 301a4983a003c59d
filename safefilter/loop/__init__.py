"""The closed loop: observe, plan, filter, step.

* :func:`run_episode` / :class:`EpisodeResult` — one episode of a
  :class:`~safefilter.sim.TerrainEnv`, recorded step by step (:mod:`safefilter.loop.episode`).
* :class:`EnvObserver` — from an env's ``(obs, info)`` to the
  :class:`~safefilter.barriers.TerrainObservation` barriers and planners read
  (:mod:`safefilter.loop.observe`).
* :class:`SafetyFilterWrapper` — a gymnasium wrapper filtering any policy's
  actions (:mod:`safefilter.loop.wrappers`; needs gymnasium, imported on first access).
* :class:`VectorSafetyFilterWrapper` — the same for a ``gymnasium.vector.VectorEnv``:
  one ``filter_batch`` call per step for all sub-environments (:mod:`safefilter.loop.vector`;
  needs gymnasium, imported on first access; also ``safefilter.sim.VectorSafetyFilterWrapper``).
* :func:`simulate_unicycle` — the unicycle demo's loop (:mod:`safefilter.loop.unicycle`).
* :func:`rk4_hold` — continuous dynamics under a held command, for sampled-data checks
  (:mod:`safefilter.loop.integrate`).

Everything here but the wrappers imports without MuJoCo or gymnasium: the env
is built (and imported) by the caller.
"""

from __future__ import annotations

import importlib
from typing import Any

from safefilter.loop.episode import PLANNER_MAPS, UNSAFE_EVENTS, EpisodeResult, accepts_obs, run_episode
from safefilter.loop.integrate import rk4_hold
from safefilter.loop.observe import MAP_SOURCES, EnvObserver, FootprintPrior, local_map_of, terrain_observation
from safefilter.loop.unicycle import UnicycleRun, simulate_unicycle

__all__ = [
    "run_episode",
    "EpisodeResult",
    "accepts_obs",
    "PLANNER_MAPS",
    "UNSAFE_EVENTS",
    "EnvObserver",
    "FootprintPrior",
    "MAP_SOURCES",
    "terrain_observation",
    "local_map_of",
    "SafetyFilterWrapper",
    "filter_summary",
    "VectorSafetyFilterWrapper",
    "simulate_unicycle",
    "UnicycleRun",
    "rk4_hold",
]

# needs gymnasium: imported on first access
_LAZY = {"SafetyFilterWrapper": "wrappers", "filter_summary": "wrappers", "VectorSafetyFilterWrapper": "vector"}


def __getattr__(name: str) -> Any:
    try:
        module = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module 'safefilter.loop' has no attribute {name!r}") from None
    return getattr(importlib.import_module(f"safefilter.loop.{module}"), name)


def __dir__() -> list[str]:
    return sorted(list(globals()) + __all__)
