"""The benchmark's testbeds: a terrain with its start and goal, generated or a user's DEM.

* :class:`TestbedSpec` names one: a generated testbed by difficulty and seed
  (:func:`generated_testbeds`, from the eval seed split), or a start/goal pair
  on a user's DEM (:func:`safefilter.eval.custom_terrain.dem_testbeds`).
* :func:`load_testbed` builds its ``(heightmap, start, goal, hazards)``
  through :data:`TERRAIN_SOURCES` (terrain kind → loader).
* :func:`load_terrain` reads a ``.npz`` (arrays ``heights`` [m] and
  ``resolution`` [m/cell]) or GeoTIFF through :func:`safefilter.terrain.load_dem`,
  multiplies lengths by ``scale`` (heights by ``vertical_scale``, default the
  same, so slopes are kept), shifts the lowest cell to 0, resamples to the
  physics grid (``resolution``, 0.02 m like the generated testbeds) and fills
  unknown cells with the nearest known height (the physics world needs a
  complete terrain; the fill is logged).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from safefilter.errors import ConfigError, TerrainError
from safefilter.terrain.heightmap import HeightMap

__all__ = [
    "TestbedSpec",
    "TERRAIN_SOURCES",
    "DEFAULT_RESOLUTION",
    "generated_testbeds",
    "load_testbed",
    "load_terrain",
]

logger = logging.getLogger(__name__)

DEFAULT_RESOLUTION = 0.02
"""Cell size of the physics terrain [m] (that of the generated testbeds)."""


@dataclass(frozen=True)
class TestbedSpec:
    """One terrain with its start and goal.

    Attributes
    ----------
    id : str
        Unique name (``"medium-10003"``; ``"<dem stem>-<k>"`` for DEM pairs).
    difficulty : str
        ``"low"``/``"medium"``/``"high"`` for generated testbeds, ``"custom"`` for a DEM.
    seed : int
        Testbed seed (generated) or pair index (DEM).
    terrain : dict
        Where the map comes from: ``{"kind": "generated", "difficulty", "seed"}`` or
        ``{"kind": "dem", "path", "scale", "vertical_scale", "resolution"}``
        (see :data:`TERRAIN_SOURCES`).
    start : (x, y, yaw) or None
        [m, m, rad]; None: the generated testbed's own.
    goal : (x, y) or None
        [m]; None: the generated testbed's own.
    """

    __test__ = False

    id: str
    difficulty: str
    seed: int
    terrain: dict
    start: tuple[float, float, float] | None = None
    goal: tuple[float, float] | None = None


def generated_testbeds(
    n_per_difficulty: int = 10,
    difficulties: Sequence[str] = ("low", "medium", "high"),
    *,
    offset: int = 0,
    split: str = "eval",
) -> list[TestbedSpec]:
    """``n`` testbeds per difficulty from a seed split.

    ``split="eval"`` (default) gives the eval testbeds (never used in training); ``split="train"``
    gives training-split testbeds, for choices (models, γ, thresholds) made in the closed loop —
    pick an ``offset`` past the seeds any collection drove on.
    """
    from safefilter.terrain.generate import testbed_seeds

    out = []
    for diff in difficulties:
        for s in testbed_seeds(diff, n_per_difficulty, split=split, offset=offset):
            terrain = {"kind": "generated", "difficulty": diff, "seed": int(s)}
            out.append(TestbedSpec(f"{diff}-{s}", diff, int(s), terrain))
    return out


def load_terrain(
    path: str | os.PathLike,
    *,
    scale: float = 1.0,
    vertical_scale: float | None = None,
    resolution: float = DEFAULT_RESOLUTION,
) -> HeightMap:
    """The DEM at ``path`` in the robot's world (see the module docstring).

    Raises
    ------
    FileFormatError
        Missing or malformed file.
    TerrainError
        Bad scale or resolution, or a DEM without any known cell.
    """
    from safefilter.terrain.dem import load_dem

    hm = load_dem(
        path, horizontal_scale=scale, vertical_scale=vertical_scale, target_resolution=resolution, subtract_min=True
    )
    known = hm.known
    if not known.any():
        raise TerrainError(f"{path}: the DEM has no known cell")
    if not known.all():
        logger.info("%s: filling %d unknown cells with the nearest known height", path, int((~known).sum()))
        hm = hm.with_heights(hm.filled("nearest"))
    return hm


def _load_generated(terrain: dict) -> tuple[Any, tuple, tuple, list]:
    from safefilter.terrain.generate import generate

    tb = generate(terrain["difficulty"], seed=int(terrain["seed"]))
    return tb.heightmap, tuple(tb.start), tuple(tb.goal), list(tb.hazards)


def _load_dem_source(terrain: dict) -> tuple[Any, None, None, list]:
    return (
        load_terrain(
            terrain["path"],
            scale=terrain["scale"],
            vertical_scale=terrain.get("vertical_scale"),
            resolution=terrain["resolution"],
        ),
        None,
        None,
        [],
    )


TERRAIN_SOURCES: dict[str, Callable[[dict], tuple[Any, Any, Any, list]]] = {
    "generated": _load_generated,
    "dem": _load_dem_source,
}
"""Registry: terrain kind → ``load(terrain dict) -> (HeightMap, start or None, goal or None, hazards)``."""


def load_testbed(testbed: TestbedSpec) -> tuple[Any, tuple, tuple, list]:
    """``(heightmap, start (x, y, yaw), goal (x, y), hazards)`` of a testbed."""
    kind = testbed.terrain.get("kind")
    if kind not in TERRAIN_SOURCES:
        raise ConfigError(
            f"testbed {testbed.id!r}: unknown terrain kind {kind!r}; choose from {sorted(TERRAIN_SOURCES)}"
        )
    hm, start, goal, hazards = TERRAIN_SOURCES[kind](testbed.terrain)
    start = testbed.start if testbed.start is not None else start
    goal = testbed.goal if testbed.goal is not None else goal
    if start is None or goal is None:
        raise ConfigError(f"testbed {testbed.id!r} has no start or goal")
    return hm, tuple(float(v) for v in start), tuple(float(v) for v in goal), hazards
