"""From a :class:`~safefilter.sim.TerrainEnv` step to what barriers and planners read.

The closed loop (:func:`safefilter.eval.episode.run_episode`) and the gymnasium
wrapper (:class:`safefilter.sim.wrappers.SafetyFilterWrapper`) both turn every
``(obs, info)`` pair the environment returns into one
:class:`~safefilter.barriers.observation.TerrainObservation` with an
:class:`EnvObserver`:

* ``state`` — ``info["state"][:6]`` (float64, the true pose), or
  ``obs["state"][:6]`` (float32) when the info has none;
* ``heightmap`` — chosen by name from :data:`MAP_SOURCES`:

  - ``"local"`` (default): the robot's local elevation map of the observation
    as a :class:`~safefilter.terrain.HeightMap` (NaN where the camera has not
    seen the terrain), through :func:`~safefilter.sim.localmap.local_heightmap`
    with the float64 ``info["map_origin"]`` (the float32 ``obs["map_origin"]``
    can sit 1e-8 m off the grid). This is what a real robot has;
  - ``"full"``: the whole testbed (``env.heightmap``, every cell known) —
    privileged information a real robot does not have, for upper-bound
    experiments and for controllers that need a map beyond the local window;

* ``last_command`` — ``info["command"]``: the command the environment applied
  over the previous step (after clipping to its action box; zeros after
  ``reset``);
* ``dt`` — the control period ``1 / env.control_rate`` [s].

Unknown cells stay NaN in the observation; the barriers and the planner's
:class:`~safefilter.dynamics.HeightField` fill them with the lowest known
height (conservative for a tilt prediction). Note that at the start of an
episode the cells under the robot are unknown (the camera looks ahead, from
``min_range`` beyond its mount), until the robot has driven over terrain it saw.

Only NumPy is needed here: nothing imports MuJoCo or gymnasium.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

from safefilter.barriers.observation import TerrainObservation
from safefilter.errors import ConfigError, InputError
from safefilter.sim.localmap import local_heightmap
from safefilter.terrain.heightmap import HeightMap

__all__ = ["EnvObserver", "MAP_SOURCES", "terrain_observation", "local_map_of"]


def local_map_of(obs: dict, info: dict | None, resolution: float) -> HeightMap:
    """The local elevation map of one env step as a HeightMap (NaN = unknown).

    Uses ``info["map_origin"]`` (float64) when present, else ``obs["map_origin"]``.
    """
    if info is not None and "map_origin" in info:
        try:
            obs = {"elevation": obs["elevation"], "known": obs["known"], "map_origin": info["map_origin"]}
        except (KeyError, TypeError) as exc:
            raise InputError(f"obs must hold 'elevation' and 'known': {exc}") from exc
    return local_heightmap(obs, resolution)


def _local(observer: "EnvObserver", obs: dict, info: dict | None) -> HeightMap:
    return local_map_of(obs, info, observer.resolution)


def _full(observer: "EnvObserver", obs: dict, info: dict | None) -> HeightMap:
    if observer.env is None:
        raise ConfigError("map='full' needs the environment: EnvObserver(env, map='full')")
    hm = getattr(observer.env.unwrapped, "heightmap", None)
    if not isinstance(hm, HeightMap):
        raise ConfigError(f"map='full' needs an env with a .heightmap (TerrainEnv), got {type(observer.env).__name__}")
    return hm


#: Registry of map sources: name → ``source(observer, obs, info) -> HeightMap``.
MAP_SOURCES: dict[str, Callable[["EnvObserver", dict, dict | None], HeightMap]] = {
    "local": _local,
    "full": _full,
}


def _state_of(obs: dict, info: dict | None) -> np.ndarray:
    raw = info.get("state") if info is not None else None
    if raw is None:
        try:
            raw = obs["state"]
        except (KeyError, TypeError) as exc:
            raise InputError(f"obs must hold 'state' (or info 'state'): {exc}") from exc
    s = np.asarray(raw, dtype=np.float64).reshape(-1)
    if s.shape[0] < 6:
        raise InputError(f"the state must have at least 6 entries (x, y, z, roll, pitch, yaw), got {s.shape[0]}")
    return s[:6]


def terrain_observation(
    obs: dict,
    info: dict | None = None,
    *,
    resolution: float,
    dt: float,
    heightmap: HeightMap | None = None,
) -> TerrainObservation:
    """One :class:`TerrainObservation` from a TerrainEnv ``obs`` (and its ``info``).

    Parameters
    ----------
    obs : dict
        ``"state"`` (12,), ``"elevation"``, ``"known"``, ``"map_origin"``.
    info : dict, optional
        ``"state"`` (float64), ``"map_origin"`` (float64), ``"command"`` (the applied command).
    resolution : float
        Local map cell size [m].
    dt : float
        Control period [s].
    heightmap : HeightMap, optional
        Use this map instead of the observation's local map.
    """
    hm = local_map_of(obs, info, resolution) if heightmap is None else heightmap
    last = (0.0, 0.0)
    if info is not None and info.get("command") is not None:
        last = info["command"]
    return TerrainObservation(state=_state_of(obs, info), heightmap=hm, last_command=last, dt=dt)


class EnvObserver:
    """Callable ``(obs, info) -> TerrainObservation`` for one environment (see the module docstring).

    Parameters
    ----------
    env : gymnasium.Env, optional
        A :class:`~safefilter.sim.TerrainEnv` (or a wrapper of one): gives the
        default ``resolution`` and ``dt`` and, for ``map="full"``, the testbed.
    map : str
        Key of :data:`MAP_SOURCES`: ``"local"`` (default) or ``"full"``.
    resolution : float, optional
        Local map cell size [m]; default ``env.local_map_config.resolution``.
    dt : float, optional
        Control period [s]; default ``1 / env.control_rate``.

    Raises
    ------
    ConfigError
        Unknown map source, or ``resolution``/``dt`` neither given nor known from ``env``.
    """

    def __init__(self, env: Any = None, *, map: str = "local", resolution: float | None = None,
                 dt: float | None = None) -> None:
        if map not in MAP_SOURCES:
            raise ConfigError(f"unknown map source {map!r}; choose one of {sorted(MAP_SOURCES)}")
        base = getattr(env, "unwrapped", env)
        if resolution is None:
            cfg = getattr(base, "local_map_config", None)
            resolution = getattr(cfg, "resolution", None)
        if dt is None:
            rate = getattr(base, "control_rate", None)
            dt = None if rate is None else 1.0 / float(rate)
        self.env = env
        self.map = map
        self.resolution = _positive(resolution, "resolution [m] (or an env with local_map_config)")
        self.dt = _positive(dt, "dt [s] (or an env with control_rate)")
        self._source = MAP_SOURCES[map]

    def __call__(self, obs: dict, info: dict | None = None) -> TerrainObservation:
        return terrain_observation(
            obs, info, resolution=self.resolution, dt=self.dt, heightmap=self._source(self, obs, info)
        )

    def __repr__(self) -> str:
        return f"EnvObserver(map={self.map!r}, resolution={self.resolution:g}, dt={self.dt:g})"


def _positive(value: Any, what: str) -> float:
    if value is None:
        raise ConfigError(f"missing {what}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{what} must be a positive number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise ConfigError(f"{what} must be a positive number, got {value!r}")
    return v
