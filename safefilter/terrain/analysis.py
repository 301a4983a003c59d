"""Geometric traversability of a height map at the robot's scale.

A cheap, orientation-free screen used to build and check testbeds (not a
physics model, and not the learned T-CBF):

* **footprint slope** [rad]: the slope of the terrain smoothed with a Gaussian
  of ``slope_sigma`` (the robot's footprint averages out pebbles);
* **step** [m]: the height range (max − min) over the cells whose centres lie
  within ``step_radius`` of a cell (at least its four neighbours) — a ledge
  shows up as its full height, a smooth slope θ along a grid axis as
  ``2 · step_radius · tan θ``;
* **safe** cells: footprint slope ≤ ``safe_slope`` and step ≤ ``safe_step``;
  **hazard** cells: slope ≥ ``hazard_slope`` or step ≥ ``hazard_step``;
* **free** cells: where the robot's centre may be — every cell within
  ``footprint_radius`` is safe and on the map (a disc, so the heading is
  ignored).

The defaults come from the V4W crawler (wheel radius 0.06 m): it drives over
bumps up to one wheel radius, is stranded by ledges above ≈ 1.5 wheel radii
(0.09 m) and rolls over on side slopes from ≈ 40° (DESIGN.md). Not modelled:
high-centring on rock ribs between the wheels, traction, and heading-dependent
limits (pitch vs roll).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from safefilter.errors import ConfigError, InputError
from safefilter.terrain.heightmap import HeightMap

__all__ = [
    "TraversabilityLimits",
    "TerrainAnalysis",
    "LineProfile",
    "analyze",
    "line_profile",
]


@dataclass(frozen=True)
class TraversabilityLimits:
    """Thresholds of :func:`analyze` (defaults: the V4W crawler).

    Attributes
    ----------
    safe_slope : float
        Largest footprint slope of a safe cell [rad] (25°).
    safe_step : float
        Largest step of a safe cell [m] (one wheel radius, 0.06 m).
    hazard_slope : float
        Footprint slope from which a cell is a hazard [rad] (35°: side slopes that can roll the robot).
    hazard_step : float
        Step from which a cell is a hazard [m] (1.5 wheel radii, 0.09 m: ledges that strand it).
    footprint_radius : float
        Clearance of the robot's centre from unsafe cells and the map edge [m] (≈ half the wheelbase).
    slope_sigma : float
        Gaussian smoothing before the slope [m].
    step_radius : float
        Radius of the disc over which the height range counts as a step [m]
        (rounded up to one cell at least).
    """

    safe_slope: float = math.radians(25.0)
    safe_step: float = 0.06
    hazard_slope: float = math.radians(35.0)
    hazard_step: float = 0.09
    footprint_radius: float = 0.15
    slope_sigma: float = 0.06
    step_radius: float = 0.02

    def __post_init__(self) -> None:
        for name in ("safe_slope", "safe_step", "hazard_slope", "hazard_step", "step_radius"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ConfigError(f"TraversabilityLimits.{name} must be positive, got {v!r}")
        for name in ("footprint_radius", "slope_sigma"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ConfigError(f"TraversabilityLimits.{name} must be ≥ 0, got {v!r}")
        if self.hazard_slope < self.safe_slope or self.hazard_step < self.safe_step:
            raise ConfigError("hazard thresholds must not be below the safe thresholds")


@dataclass(frozen=True, eq=False)
class TerrainAnalysis:
    """Per-cell traversability of a map (arrays of the map's shape (nx, ny)).

    Attributes
    ----------
    heightmap : HeightMap
    limits : TraversabilityLimits
    slope : ndarray
        Footprint slope [rad].
    step : ndarray
        Height range within ``step_radius`` [m].
    safe, hazard, free : ndarray of bool
        See the module docstring. Unknown cells are neither safe nor free.
    """

    heightmap: HeightMap
    limits: TraversabilityLimits
    slope: np.ndarray
    step: np.ndarray
    safe: np.ndarray
    hazard: np.ndarray
    free: np.ndarray

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        """Index (i, j) of the cell nearest to a world point (clamped to the map)."""
        i, j = self.heightmap.world_to_index(x, y)
        nx, ny = self.heightmap.shape
        return int(np.clip(np.rint(i), 0, nx - 1)), int(np.clip(np.rint(j), 0, ny - 1))

    def connected(self, a, b) -> bool:
        """Whether free cells connect world points a = (x, y) and b (8-connectivity)."""
        labels, _ = ndimage.label(self.free, structure=np.ones((3, 3), dtype=bool))
        la = labels[self.cell_of(a[0], a[1])]
        lb = labels[self.cell_of(b[0], b[1])]
        return bool(la != 0 and la == lb)

    def find_path(self, a, b) -> np.ndarray | None:
        """A shortest chain of free cells from a to b, as world points (N, 2) [m]; None if there is none.

        Dijkstra on the 8-connected grid of free cells (steps of 1 or √2 cells),
        so the path is shortest in metres up to the grid's 8 directions.
        """
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import dijkstra

        nx, ny = self.free.shape
        s = self.cell_of(a[0], a[1])
        g = self.cell_of(b[0], b[1])
        if not (self.free[s] and self.free[g]):
            return None
        ids = np.arange(nx * ny).reshape(nx, ny)
        rows, cols, w = [], [], []
        for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
            i0, i1 = max(0, -di), nx - max(0, di)
            j0, j1 = max(0, -dj), ny - max(0, dj)
            src = ids[i0:i1, j0:j1]
            dst = ids[i0 + di : i1 + di, j0 + dj : j1 + dj]
            ok = self.free.ravel()[src.ravel()] & self.free.ravel()[dst.ravel()]
            rows.append(src.ravel()[ok])
            cols.append(dst.ravel()[ok])
            w.append(np.full(int(ok.sum()), math.hypot(di, dj)))
        r, c, ww = np.concatenate(rows), np.concatenate(cols), np.concatenate(w)
        graph = coo_matrix((ww, (r, c)), shape=(nx * ny, nx * ny)).tocsr()
        start, goal = int(ids[s]), int(ids[g])
        dist, pred = dijkstra(graph, directed=False, indices=start, return_predecessors=True)
        if not np.isfinite(dist[goal]):
            return None
        chain = [goal]
        while chain[-1] != start:
            chain.append(int(pred[chain[-1]]))
        i, j = np.divmod(np.array(chain[::-1]), ny)
        hm = self.heightmap
        return np.column_stack([hm.origin[0] + i * hm.resolution, hm.origin[1] + j * hm.resolution])

    @property
    def safe_fraction(self) -> float:
        """Share of known cells that are safe."""
        known = self.heightmap.known
        return float(self.safe[known].mean()) if known.any() else 0.0


def _disc(radius_cells: float) -> np.ndarray:
    r = int(math.floor(radius_cells))
    g = np.arange(-r, r + 1)
    return (g[:, None] ** 2 + g[None, :] ** 2) <= radius_cells**2 + 1e-9


def analyze(heightmap: HeightMap, limits: TraversabilityLimits | None = None) -> TerrainAnalysis:
    """Footprint slope, steps and safe / hazard / free cells of a map (see the module docstring)."""
    if not isinstance(heightmap, HeightMap):
        raise InputError(f"heightmap must be a HeightMap, got {type(heightmap).__name__}")
    lim = TraversabilityLimits() if limits is None else limits
    res = heightmap.resolution
    h = heightmap.filled_view("nearest")
    known = heightmap.known
    smooth = ndimage.gaussian_filter(h, lim.slope_sigma / res, mode="nearest") if lim.slope_sigma > 0 else h
    gx, gy = np.gradient(smooth, res)
    slope = np.arctan(np.hypot(gx, gy))
    window = _disc(max(lim.step_radius / res, 1.0))
    step = ndimage.maximum_filter(h, footprint=window, mode="nearest") - ndimage.minimum_filter(
        h, footprint=window, mode="nearest"
    )
    safe = known & (slope <= lim.safe_slope) & (step <= lim.safe_step)
    hazard = known & ((slope >= lim.hazard_slope) | (step >= lim.hazard_step))
    rad = lim.footprint_radius / res
    free = ndimage.binary_erosion(safe, structure=_disc(rad), border_value=0) if rad >= 1 else safe.copy()
    for a in (slope, step, safe, hazard, free):
        a.flags.writeable = False
    return TerrainAnalysis(heightmap, lim, slope, step, safe, hazard, free)


@dataclass(frozen=True)
class LineProfile:
    """Terrain sampled along a straight segment.

    Attributes
    ----------
    points : ndarray (N, 2)
        World points [m].
    distance : ndarray (N,)
        Distance from the segment's start [m].
    height, slope, step : ndarray (N,)
        Height [m], footprint slope [rad] and step [m] at the points (nearest cell).
    hazard : ndarray (N,) of bool
    """

    points: np.ndarray
    distance: np.ndarray
    height: np.ndarray
    slope: np.ndarray
    step: np.ndarray
    hazard: np.ndarray

    @property
    def crosses_hazard(self) -> bool:
        """Whether any sample is a hazard."""
        return bool(self.hazard.any())


def line_profile(analysis: TerrainAnalysis, a, b, spacing: float | None = None) -> LineProfile:
    """Sample an analysis along the segment from a = (x, y) to b [m], every ``spacing`` m (default one cell)."""
    hm = analysis.heightmap
    a = np.asarray(a, dtype=np.float64)[:2]
    b = np.asarray(b, dtype=np.float64)[:2]
    ds = hm.resolution if spacing is None else float(spacing)
    if not ds > 0:
        raise InputError(f"spacing must be positive [m], got {spacing!r}")
    length = float(np.hypot(*(b - a)))
    n = max(int(math.ceil(length / ds)), 1) + 1
    t = np.linspace(0.0, 1.0, n)
    pts = a[None, :] + t[:, None] * (b - a)[None, :]
    i, j = hm.world_to_index(pts[:, 0], pts[:, 1])
    nx, ny = hm.shape
    ii = np.clip(np.rint(i).astype(np.intp), 0, nx - 1)
    jj = np.clip(np.rint(j).astype(np.intp), 0, ny - 1)
    return LineProfile(
        points=pts,
        distance=t * length,
        height=hm.heights[ii, jj],
        slope=analysis.slope[ii, jj],
        step=analysis.step[ii, jj],
        hazard=analysis.hazard[ii, jj],
    )
