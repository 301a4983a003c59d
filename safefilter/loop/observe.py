"""From a :class:`~safefilter.sim.TerrainEnv` step to what barriers and planners read.

The closed loop (:func:`safefilter.loop.episode.run_episode`) and the gymnasium
wrapper (:class:`safefilter.loop.wrappers.SafetyFilterWrapper`) both turn every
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
height (conservative for a tilt prediction).

The ground under the robot at the start (footprint prior)
---------------------------------------------------------
The camera looks ahead, from ``min_range`` beyond its mount, so at the start
of an episode the cells under the robot are unknown, and they stay unknown
until the robot has driven far enough to stand on terrain it saw. A barrier
that (rightly) treats unknown terrain as unsafe then forbids every command
and the robot never moves: the shipped T-CBF gives h ≈ −0.1 for every
command at the start of every medium testbed without the prior, +0.14 to
+0.16 at rest with it (measured on eval seeds 10000, 10003, 10007). Elevation
mapping software offers the same start-up initialization (a planar patch
under the robot): the robot stands on its wheels, so the ground under its
footprint is known to be the plane under them. With
``footprint_prior=True`` (default) the observer records, at the first
observation of each episode, the plane through the contact points under the
body (the chassis origin lies at wheel-centre height: the plane is
``wheel_radius`` below it along the body z axis) over the body's rectangle
(``robot.length`` × ``robot.width``) plus ``footprint_margin`` on each side,
and fills every still-unknown cell of that rectangle with it in every
observation of the episode; once the camera has seen a cell, its measured
height is used. The prior is what the robot knows by standing there, not a
look at the terrain around it.

Only NumPy is needed here: nothing imports MuJoCo or gymnasium.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from safefilter.barriers.observation import TerrainObservation
from safefilter.dynamics.frames import rotation_matrix_from_rpy
from safefilter.errors import ConfigError, InputError
from safefilter.sim.localmap import local_heightmap
from safefilter.terrain.heightmap import HeightMap
from safefilter.validation import check_positive

__all__ = ["EnvObserver", "FootprintPrior", "MAP_SOURCES", "terrain_observation", "local_map_of"]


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


def _local(observer: EnvObserver, obs: dict, info: dict | None) -> HeightMap:
    return local_map_of(obs, info, observer.resolution)


def _full(observer: EnvObserver, obs: dict, info: dict | None) -> HeightMap:
    if observer.env is None:
        raise ConfigError("map='full' needs the environment: EnvObserver(env, map='full')")
    hm = getattr(observer.env.unwrapped, "heightmap", None)
    if not isinstance(hm, HeightMap):
        raise ConfigError(f"map='full' needs an env with a .heightmap (TerrainEnv), got {type(observer.env).__name__}")
    return hm


#: Registry of map sources: name → ``source(observer, obs, info) -> HeightMap``.
MAP_SOURCES: dict[str, Callable[[EnvObserver, dict, dict | None], HeightMap]] = {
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


class FootprintPrior:
    """The ground plane under the robot's body at one pose, on a world-fixed grid (see the module docstring).

    Parameters
    ----------
    state : array_like (≥ 6,)
        (x, y, z, roll, pitch, yaw) of the chassis origin (at wheel-centre height) [m, rad].
    length, width : float
        Body size [m]; the rectangle is centred on (x, y) and aligned with the yaw.
    wheel_radius : float
        [m]: the ground plane lies this far below the chassis origin along the body z axis.
    margin : float
        Added to the rectangle on every side [m].
    grid_origin : (float, float)
        World (x, y) of any cell centre of the grid the maps use [m].
    resolution : float
        Cell size [m].

    Attributes
    ----------
    x, y, heights : ndarray (k,)
        Centres [m] and prior heights [m] of the k cells inside the rectangle.
    """

    def __init__(
        self,
        state,
        *,
        length: float,
        width: float,
        wheel_radius: float,
        margin: float,
        grid_origin: tuple[float, float],
        resolution: float,
    ) -> None:
        s = np.asarray(state, dtype=np.float64).reshape(-1)[:6]
        R = rotation_matrix_from_rpy(s[3], s[4], s[5])
        n = R[:, 2]  # body z axis in the world
        p0 = s[:3] - wheel_radius * n  # a point of the ground plane under the wheels
        half_l, half_w = 0.5 * length + margin, 0.5 * width + margin
        reach = math.hypot(half_l, half_w)
        ox, oy = float(grid_origin[0]), float(grid_origin[1])
        res = float(resolution)
        kx = np.arange(math.floor((s[0] - reach - ox) / res), math.ceil((s[0] + reach - ox) / res) + 1)
        ky = np.arange(math.floor((s[1] - reach - oy) / res), math.ceil((s[1] + reach - oy) / res) + 1)
        X, Y = np.meshgrid(ox + kx * res, oy + ky * res, indexing="ij")
        c, sn = math.cos(s[5]), math.sin(s[5])
        fwd = (X - s[0]) * c + (Y - s[1]) * sn
        lat = -(X - s[0]) * sn + (Y - s[1]) * c
        inside = (np.abs(fwd) <= half_l + 1e-9) & (np.abs(lat) <= half_w + 1e-9)
        nz = n[2] if abs(n[2]) > 1e-6 else 1e-6  # (a robot on its side has no floor under it)
        H = p0[2] - (n[0] * (X - p0[0]) + n[1] * (Y - p0[1])) / nz
        self.x, self.y, self.heights = X[inside], Y[inside], H[inside]

    def apply(self, hm: HeightMap) -> HeightMap:
        """``hm`` with its unknown cells inside the rectangle filled (the same map if none is)."""
        res = hm.resolution
        i = np.rint((self.x - hm.origin[0]) / res).astype(np.intp)
        j = np.rint((self.y - hm.origin[1]) / res).astype(np.intp)
        nx, ny = hm.shape
        ok = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
        i, j, h = i[ok], j[ok], self.heights[ok]
        unknown = np.isnan(hm.heights[i, j])
        if not unknown.any():
            return hm
        heights = np.array(hm.heights)
        heights[i[unknown], j[unknown]] = h[unknown]
        return HeightMap(heights, res, hm.origin)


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
    last: Any = (0.0, 0.0)  # array_like (v, omega); TerrainObservation converts it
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
    footprint_prior : bool
        Fill unknown cells under the robot's start pose with the ground plane under its
        wheels (see the module docstring; only for ``map="local"``). Needs the robot's
        size: ``robot`` or ``env.params.robot``.
    footprint_margin : float
        Added to the body's rectangle on every side [m].
    robot : RobotSpec, optional
        Body size and wheel radius (default ``env.params.robot``, else the V4W).

    Raises
    ------
    ConfigError
        Unknown map source, or ``resolution``/``dt`` neither given nor known from ``env``.

    Notes
    -----
    The observer is stateful with the footprint prior: it records the prior at the
    first observation of an episode, recognized by ``info["time"] == 0`` (what
    TerrainEnv's ``reset`` returns) or by a call of :meth:`reset`.
    """

    def __init__(
        self,
        env: Any = None,
        *,
        map: str = "local",
        resolution: float | None = None,
        dt: float | None = None,
        footprint_prior: bool = True,
        footprint_margin: float = 0.0,
        robot: Any = None,
    ) -> None:
        if map not in MAP_SOURCES:
            raise ConfigError(f"unknown map source {map!r}; choose one of {sorted(MAP_SOURCES)}")
        base = getattr(env, "unwrapped", env)
        if resolution is None:
            cfg = getattr(base, "local_map_config", None)
            resolution = getattr(cfg, "resolution", None)
        if dt is None:
            rate = getattr(base, "control_rate", None)
            dt = None if rate is None else 1.0 / float(rate)
        if robot is None:
            robot = getattr(getattr(base, "params", None), "robot", None)
        if robot is None:
            from safefilter.robot import V4W

            robot = V4W
        if not isinstance(footprint_prior, bool):
            raise ConfigError(f"footprint_prior must be True or False, got {footprint_prior!r}")
        try:
            margin = float(footprint_margin)
        except (TypeError, ValueError):
            raise ConfigError(f"footprint_margin must be a number [m], got {footprint_margin!r}") from None
        if not (math.isfinite(margin) and margin >= 0):
            raise ConfigError(f"footprint_margin must be ≥ 0 [m], got {footprint_margin!r}")
        self.env = env
        self.map = map
        self.resolution = check_positive(resolution, "resolution [m] (or an env with local_map_config)")
        self.dt = check_positive(dt, "dt [s] (or an env with control_rate)")
        self.footprint_prior = footprint_prior and map == "local"
        self.footprint_margin = margin
        self.robot = robot
        self._source = MAP_SOURCES[map]
        self._prior: FootprintPrior | None = None
        self._fresh = True

    def reset(self) -> None:
        """Forget the footprint prior: the next observation starts an episode."""
        self._prior = None
        self._fresh = True

    @property
    def prior(self) -> FootprintPrior | None:
        """The current episode's footprint prior (None before the first observation or when off)."""
        return self._prior

    def __call__(self, obs: dict, info: dict | None = None) -> TerrainObservation:
        hm = self._source(self, obs, info)
        if self.footprint_prior:
            start = info is not None and info.get("time") is not None and float(info["time"]) <= 0.0
            if self._fresh or start:
                r = self.robot
                self._prior = FootprintPrior(
                    _state_of(obs, info),
                    length=r.length,
                    width=r.width,
                    wheel_radius=r.wheel_radius,
                    margin=self.footprint_margin,
                    grid_origin=hm.origin,
                    resolution=hm.resolution,
                )
                self._fresh = False
            assert self._prior is not None  # built above at the episode's first observation
            hm = self._prior.apply(hm)
        return terrain_observation(obs, info, resolution=self.resolution, dt=self.dt, heightmap=hm)

    def __repr__(self) -> str:
        return (
            f"EnvObserver(map={self.map!r}, resolution={self.resolution:g}, dt={self.dt:g}, "
            f"footprint_prior={self.footprint_prior})"
        )
