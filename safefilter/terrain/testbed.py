"""What every generated testbed shares: the layout, the :class:`Testbed` record, seeding and the drawing canvas.

The rock beds (:mod:`safefilter.terrain.generate`) and the natural families
(:mod:`safefilter.terrain.natural`) both build on this module; it imports neither.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import cast

import numpy as np

from safefilter.errors import ConfigError, TerrainError
from safefilter.terrain.heightmap import HeightMap

__all__ = ["Range", "TestbedLayout", "Hazard", "Testbed", "Drawn"]

Range = tuple[float, float]


@dataclass(frozen=True)
class TestbedLayout:
    """Geometry shared by every difficulty (lengths in metres).

    Attributes
    ----------
    length, width : float
        Extent along x and y between the outer cell centres.
    resolution : float
        Cell size.
    max_height : float
        Heights are clipped to ``[-max_height / 2, max_height]``.
    border, edge_blend : float
        Flat floor band (z = 0) around the map and the ramp from it into the bed.
    start_x : float
        Start's distance from x = 0; the goal sits as far from x = length.
    end_jitter : float
        Start and goal y are drawn within ± this of the centre line.
    pad_radius, pad_blend : float
        Rock-free pad around start and goal, and its blend into the rocks.
    lane_half_width, lane_blend, lane_offset : float / Range
        The gentle lane's half width, blend, and lateral offset from the straight line.
    """

    __test__ = False  # not a pytest class

    length: float = 5.0
    width: float = 3.1
    resolution: float = 0.02
    max_height: float = 0.6
    border: float = 0.12
    edge_blend: float = 0.15
    start_x: float = 0.45
    end_jitter: float = 0.6
    pad_radius: float = 0.3
    pad_blend: float = 0.25
    lane_half_width: float = 0.36
    lane_blend: float = 0.2
    lane_offset: Range = (0.75, 1.05)

    def __post_init__(self) -> None:
        for name in ("length", "width", "resolution", "max_height", "pad_blend", "edge_blend", "lane_blend"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ConfigError(f"TestbedLayout.{name} must be positive, got {v!r}")
        if not 0 < self.start_x < self.length / 2:
            raise ConfigError(f"TestbedLayout.start_x must lie in (0, length/2), got {self.start_x!r}")
        if self.border < 0 or 2 * (self.border + self.edge_blend) >= min(self.length, self.width):
            raise ConfigError("TestbedLayout.border and edge_blend leave no room for the bed")
        if self.resolution > min(self.length, self.width) / 4:
            raise ConfigError(f"TestbedLayout.resolution {self.resolution!r} m is too coarse for the bed")


@dataclass(frozen=True)
class Hazard:
    """A feature the generator placed on purpose (for plots and checks).

    Attributes
    ----------
    kind : str
        "rock", "ledge", "mound" or "gap".
    x, y : float
        Centre [m].
    size : float
        Largest horizontal half-extent [m].
    height : float
        Peak height above the relief (negative: depth of a gap) [m].
    on_line : bool
        Placed across the straight start–goal line.
    """

    kind: str
    x: float
    y: float
    size: float
    height: float
    on_line: bool = False


@dataclass(frozen=True, eq=False)
class Testbed:
    """A generated testbed.

    Attributes
    ----------
    heightmap : HeightMap
    start : (float, float, float)
        (x [m], y [m], yaw [rad]); yaw faces the goal.
    goal : (float, float)
        (x [m], y [m]).
    difficulty : str
        The terrain kind that built it: a rock difficulty or a natural family
        (a name in :data:`TERRAIN_KINDS`).
    seed : int
        The seed that reproduces it with :func:`generate`.
    hazards : list[Hazard]
        Ledges, mounds, gaps and the line hazards (not every steep rock); on
        natural terrain hilltops, the steepest spots of slopes, ridge crests
        (kind "mound") and gullies (kind "gap").
    lane : ndarray (N, 2) or None
        Waypoints [m] of the gentle lane (medium, high; None on natural terrain).
    attempts : int
        Draws needed to satisfy the checks.
    """

    __test__ = False

    heightmap: HeightMap
    start: tuple[float, float, float]
    goal: tuple[float, float]
    difficulty: str
    seed: int
    hazards: list[Hazard] = field(default_factory=list)
    lane: np.ndarray | None = None
    attempts: int = 1


def _seed(seed: int | None) -> int:
    """A valid seed (``None``: one drawn from the OS); ConfigError for anything else."""
    if seed is None:
        seed = int(cast(int, np.random.SeedSequence().entropy) % (2**63))  # int when drawn from the OS
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"seed must be a non-negative integer, got {seed!r}")
    return int(seed)


Drawn = tuple[HeightMap, tuple[float, float, float], tuple[float, float], list[Hazard], np.ndarray | None]
"""One draw: height map, start (x, y, yaw), goal (x, y), hazards and lane (or None)."""


def _draw_until(
    kind: str,
    code: int,
    seed: int | None,
    max_attempts: int,
    draw: Callable[[np.random.Generator], Drawn | None],
) -> Testbed:
    """Draw from ``default_rng([seed, code])`` until ``draw`` returns a testbed (None: it failed its checks)."""
    s = _seed(seed)
    rng = np.random.default_rng([s, int(code)])
    for attempt in range(1, max_attempts + 1):
        drawn = draw(rng)
        if drawn is not None:
            hm, start, goal, hazards, lane = drawn
            return Testbed(hm, start, goal, kind, s, hazards, lane, attempt)
    raise TerrainError(f"no {kind!r} testbed with seed {s} passed the traversability checks in {max_attempts} draws")


# ---------------------------------------------------------------------- shapes
def _smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _u(rng: np.random.Generator, r: Range) -> float:
    return float(rng.uniform(r[0], r[1]))


def _count(rng: np.random.Generator, r: tuple[int, int]) -> int:
    return int(rng.integers(r[0], r[1] + 1))


class _Canvas:
    """Grid coordinates and in-place stamping of features over their bounding boxes."""

    def __init__(self, layout: TestbedLayout) -> None:
        res = layout.resolution
        self.res = res
        self.nx = int(round(layout.length / res)) + 1
        self.ny = int(round(layout.width / res)) + 1
        self.x = np.arange(self.nx) * res
        self.y = np.arange(self.ny) * res

    def index(self, x: float, y: float) -> tuple[int, int]:
        return (
            int(np.clip(round(x / self.res), 0, self.nx - 1)),
            int(np.clip(round(y / self.res), 0, self.ny - 1)),
        )

    def window(self, cx: float, cy: float, r: float):
        i0 = max(int(math.floor((cx - r) / self.res)), 0)
        i1 = min(int(math.ceil((cx + r) / self.res)) + 1, self.nx)
        j0 = max(int(math.floor((cy - r) / self.res)), 0)
        j1 = min(int(math.ceil((cy + r) / self.res)) + 1, self.ny)
        if i0 >= i1 or j0 >= j1:
            return None
        X = self.x[i0:i1, None] - cx
        Y = self.y[None, j0:j1] - cy
        return (slice(i0, i1), slice(j0, j1)), X, Y


def _rotate(X, Y, phi):
    c, s = math.cos(phi), math.sin(phi)
    return c * X + s * Y, -s * X + c * Y
