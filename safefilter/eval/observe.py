"""Moved: the observer lives in :mod:`safefilter.loop.observe`; this module re-exports it."""

from safefilter.loop.observe import MAP_SOURCES, EnvObserver, FootprintPrior, local_map_of, terrain_observation

__all__ = ["EnvObserver", "FootprintPrior", "MAP_SOURCES", "terrain_observation", "local_map_of"]
