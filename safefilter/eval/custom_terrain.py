"""A user's own DEM as benchmark terrain: start/goal pairs on safe ground, and the testbeds.

* :func:`~safefilter.eval.testbeds.load_terrain` (re-exported here) reads the
  DEM into the robot's world (see :mod:`safefilter.eval.testbeds`).
* :func:`choose_pairs` draws start/goal pairs with
  :func:`safefilter.terrain.analyze`: both on **free** cells (the robot's
  footprint on safe ground: footprint slope ≤ 25°, steps ≤ one wheel radius),
  at least ``edge_margin`` inside the map, connected by free cells, at least
  ``min_distance`` apart; the start faces the goal. Seeded
  (``numpy.random.Generator``).
* :func:`dem_testbeds` turns them into :class:`~safefilter.eval.testbeds.TestbedSpec`\\ s
  (difficulty ``"custom"``).
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from safefilter.errors import ConfigError, InputError, TerrainError
from safefilter.eval.testbeds import DEFAULT_RESOLUTION, TestbedSpec, load_terrain
from safefilter.terrain.heightmap import HeightMap

__all__ = ["DEFAULT_RESOLUTION", "load_terrain", "choose_pairs", "dem_testbeds", "check_pair"]

logger = logging.getLogger(__name__)


def check_pair(heightmap: HeightMap, start: Sequence[float], goal: Sequence[float]) -> tuple[tuple, tuple]:
    """``start`` (x, y, yaw) and ``goal`` (x, y) as float tuples on the map, else :class:`InputError`.

    A point that is not on free ground (:func:`safefilter.terrain.analyze`) is allowed, with a warning.
    """
    from safefilter.terrain.analysis import analyze

    s = np.asarray(start, dtype=np.float64).reshape(-1)
    g = np.asarray(goal, dtype=np.float64).reshape(-1)
    if s.shape != (3,) or not np.isfinite(s).all():
        raise InputError(f"start must be three finite numbers (x [m], y [m], yaw [rad]), got {start!r}")
    if g.shape != (2,) or not np.isfinite(g).all():
        raise InputError(f"goal must be two finite numbers (x [m], y [m]), got {goal!r}")
    for name, p in (("start", s), ("goal", g)):
        if not bool(heightmap.contains(p[0], p[1])):
            raise InputError(f"{name} ({p[0]:g}, {p[1]:g}) lies off the map {heightmap.extent}")
    an = analyze(heightmap)
    for name, p in (("start", s), ("goal", g)):
        if not an.free[an.cell_of(p[0], p[1])]:
            logger.warning("%s (%g, %g) is not on free (safe) ground", name, p[0], p[1])
    return (float(s[0]), float(s[1]), float(s[2])), (float(g[0]), float(g[1]))


def choose_pairs(
    heightmap: HeightMap,
    n: int,
    *,
    seed: int = 0,
    min_distance: float | None = None,
    edge_margin: float = 0.4,
    max_tries: int = 200,
) -> list[tuple[tuple[float, float, float], tuple[float, float]]]:
    """``n`` (start (x, y, yaw), goal (x, y)) pairs on connected free ground (see the module docstring).

    Parameters
    ----------
    heightmap : HeightMap
    n : int
        Pairs (≥ 1).
    seed : int
        Seed of the draw.
    min_distance : float, optional
        Least start–goal distance [m]; default 60 % of the map's longer side, at most 4 m.
    edge_margin : float
        Least distance of start and goal from the map edge [m].
    max_tries : int
        Draws of a start per pair before giving up.

    Raises
    ------
    TerrainError
        Not enough free, connected ground for ``n`` pairs this far apart.
    """
    from scipy import ndimage

    from safefilter.terrain.analysis import analyze

    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ConfigError(f"n must be a positive integer, got {n!r}")
    if min_distance is None:
        min_distance = min(0.6 * max(heightmap.size), 4.0)
    if not (math.isfinite(min_distance) and min_distance > 0):
        raise ConfigError(f"min_distance must be a positive distance [m], got {min_distance!r}")
    an = analyze(heightmap)
    nx, ny = heightmap.shape
    res = heightmap.resolution
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    x = heightmap.origin[0] + i * res
    y = heightmap.origin[1] + j * res
    x0, x1, y0, y1 = heightmap.extent
    inside = (x >= x0 + edge_margin) & (x <= x1 - edge_margin) & (y >= y0 + edge_margin) & (y <= y1 - edge_margin)
    ok = an.free & inside
    labels, _ = ndimage.label(an.free, structure=np.ones((3, 3), dtype=bool))
    cand = np.flatnonzero(ok.ravel())
    if cand.size < 2:
        raise TerrainError(
            f"the map has {cand.size} free cell(s) {edge_margin} m inside its edge; no start/goal pair fits "
            "(is --scale right? the robot is 0.52 m long)"
        )
    rng = np.random.default_rng(seed)
    xs, ys, lab = x.ravel(), y.ravel(), labels.ravel()
    pairs = []
    for _ in range(n):
        for _ in range(max_tries):
            s = int(rng.choice(cand))
            d = np.hypot(xs[cand] - xs[s], ys[cand] - ys[s])
            goals = cand[(lab[cand] == lab[s]) & (d >= min_distance)]
            if goals.size:
                g = int(rng.choice(goals))
                yaw = math.atan2(ys[g] - ys[s], xs[g] - xs[s])
                pairs.append(((float(xs[s]), float(ys[s]), float(yaw)), (float(xs[g]), float(ys[g]))))
                break
        else:
            raise TerrainError(
                f"found no start/goal pair on connected free ground at least {min_distance:.2f} m apart "
                f"after {max_tries} draws; lower min_distance or check --scale"
            )
    return pairs


def dem_testbeds(
    path: str | os.PathLike,
    *,
    scale: float = 1.0,
    vertical_scale: float | None = None,
    resolution: float = DEFAULT_RESOLUTION,
    n_pairs: int = 3,
    seed: int = 0,
    start: Sequence[float] | None = None,
    goal: Sequence[float] | None = None,
    min_distance: float | None = None,
) -> list[TestbedSpec]:
    """Benchmark testbeds on a DEM: the given start/goal, or ``n_pairs`` chosen on safe ground.

    Returns
    -------
    list[TestbedSpec]
        Ids ``"<file stem>-<k>"``, difficulty ``"custom"``, seed k.
    """
    if (start is None) != (goal is None):
        raise ConfigError("give both start and goal, or neither (pairs are then chosen on safe ground)")
    p = Path(path).resolve()
    hm = load_terrain(p, scale=scale, vertical_scale=vertical_scale, resolution=resolution)
    terrain = {
        "kind": "dem",
        "path": str(p),
        "scale": float(scale),
        "vertical_scale": None if vertical_scale is None else float(vertical_scale),
        "resolution": float(resolution),
    }
    if start is not None:
        assert goal is not None  # both or neither, checked above
        pairs = [check_pair(hm, start, goal)]
    else:
        pairs = choose_pairs(hm, n_pairs, seed=seed, min_distance=min_distance)
    return [TestbedSpec(f"{p.stem}-{k}", "custom", k, terrain, s, g) for k, (s, g) in enumerate(pairs)]
