"""Moved: the closed loop lives in :mod:`safefilter.loop.episode`; this module re-exports it."""

from safefilter.loop.episode import PLANNER_MAPS, UNSAFE_EVENTS, EpisodeResult, accepts_obs, run_episode

__all__ = ["EpisodeResult", "run_episode", "PLANNER_MAPS", "UNSAFE_EVENTS", "accepts_obs"]
