"""``HeightMap``: an immutable 2.5D elevation grid.

Axis convention
---------------
``heights[i, j]`` is the terrain height [m] at the cell *centre*

    x = origin[0] + i · resolution,    y = origin[1] + j · resolution,

so the **first array axis is x** and the second is y (world frame, z up).
The map covers ``x ∈ [x_min, x_max]``, ``y ∈ [y_min, y_max]`` between the
first and last cell centres. ``NaN`` marks an unknown cell; lookups that give
an unknown cell a nonzero bilinear weight, or fall outside the map, return
``NaN`` (a point exactly on a known cell centre is known even when a
neighbour is not).

A ``HeightMap`` never changes after it is built (its array is read-only);
derived arrays (gradient, known-cell mask, filled copies) are computed once on
first use and cached on the instance.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from safefilter.errors import TerrainError

__all__ = ["HeightMap", "bilinear", "bilinear_coefficients"]


def bilinear_coefficients(grid: np.ndarray, i: np.ndarray | None = None, j: np.ndarray | None = None) -> np.ndarray:
    """Per-cell bilinear coefficients (a, b, c, d), with ``z = a + b·fi + c·fj + d·fi·fj`` inside the
    cell whose lower corner is (i, j).

    Parameters
    ----------
    grid : ndarray, shape (nx, ny)
        Heights (finite: unknown cells filled).
    i, j : int arrays of one shape, optional
        The cells wanted; None: every cell, as a table ((nx − 1)·(ny − 1), 4), row ``i·(ny − 1) + j``.

    Returns
    -------
    ndarray, shape i.shape + (4,) or ((nx − 1)·(ny − 1), 4)
        The same numbers either way (the same operations, cell by cell).
    """
    if i is None or j is None:
        h00, h10, h01, h11 = grid[:-1, :-1], grid[1:, :-1], grid[:-1, 1:], grid[1:, 1:]
        return np.stack([h00, h10 - h00, h01 - h00, h11 - h10 - h01 + h00], axis=-1).reshape(-1, 4)
    h00, h10, h01, h11 = grid[i, j], grid[i + 1, j], grid[i, j + 1], grid[i + 1, j + 1]
    return np.stack([h00, h10 - h00, h01 - h00, h11 - h10 - h01 + h00], axis=-1)


def bilinear(grid: np.ndarray, i, j) -> np.ndarray:
    """Bilinear interpolation of ``grid`` (nx, ny) at fractional indices i, j (broadcastable, within range).

    A cell contributes only where its weight is nonzero, so an unknown (NaN)
    neighbour spoils a sample only when the sample actually depends on it.
    """
    nx, ny = grid.shape
    i = np.asarray(i, dtype=np.float64)
    j = np.asarray(j, dtype=np.float64)
    i0 = np.minimum(np.floor(i).astype(np.intp), nx - 2)
    j0 = np.minimum(np.floor(j).astype(np.intp), ny - 2)
    fi = i - i0
    fj = j - j0
    out = np.zeros(np.broadcast(i, j).shape)
    for di, dj, w in (
        (0, 0, (1 - fi) * (1 - fj)),
        (1, 0, fi * (1 - fj)),
        (0, 1, (1 - fi) * fj),
        (1, 1, fi * fj),
    ):
        out = out + np.where(w != 0, grid[i0 + di, j0 + dj] * w, 0.0)
    return out


@dataclass(frozen=True, eq=False)
class HeightMap:
    """Terrain heights on a regular grid.

    Parameters
    ----------
    heights : array_like, shape (nx, ny)
        Heights [m]; NaN = unknown. Copied and made read-only.
    resolution : float
        Cell size [m].
    origin : (float, float)
        World (x, y) of the centre of cell ``[0, 0]`` [m].
    """

    heights: np.ndarray
    resolution: float
    origin: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        h = np.array(self.heights, dtype=np.float64, copy=True)
        if h.ndim != 2 or min(h.shape) < 2:
            raise TerrainError(f"heights must be a 2-D array of at least 2 × 2, got shape {h.shape}")
        if np.any(np.isinf(h)):
            raise TerrainError("heights contain ±inf; use NaN for unknown cells")
        res = float(self.resolution)
        if not np.isfinite(res) or res <= 0:
            raise TerrainError(f"resolution must be a positive number of metres, got {self.resolution!r}")
        origin = tuple(float(v) for v in np.asarray(self.origin, dtype=np.float64).reshape(-1))
        if len(origin) != 2 or not all(np.isfinite(origin)):
            raise TerrainError(f"origin must be two finite numbers, got {self.origin!r}")
        h.flags.writeable = False
        object.__setattr__(self, "heights", h)
        object.__setattr__(self, "resolution", res)
        object.__setattr__(self, "origin", origin)

    # ------------------------------------------------------------------ geometry
    @property
    def shape(self) -> tuple[int, int]:
        """(nx, ny) cells."""
        return self.heights.shape

    @property
    def x_max(self) -> float:
        """x of the last cell centre [m]."""
        return self.origin[0] + (self.shape[0] - 1) * self.resolution

    @property
    def y_max(self) -> float:
        """y of the last cell centre [m]."""
        return self.origin[1] + (self.shape[1] - 1) * self.resolution

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) [m] between the outer cell centres."""
        return (self.origin[0], self.x_max, self.origin[1], self.y_max)

    @property
    def size(self) -> tuple[float, float]:
        """Covered length along x and y [m]."""
        return (self.x_max - self.origin[0], self.y_max - self.origin[1])

    def contains(self, x, y, margin: float = 0.0) -> np.ndarray:
        """Whether (x, y) lies inside the map, at least ``margin`` [m] from its edge."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        return (
            (x >= self.origin[0] + margin)
            & (x <= self.x_max - margin)
            & (y >= self.origin[1] + margin)
            & (y <= self.y_max - margin)
        )

    def world_to_index(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Fractional array indices (i, j) of world points."""
        i = (np.asarray(x, dtype=np.float64) - self.origin[0]) / self.resolution
        j = (np.asarray(y, dtype=np.float64) - self.origin[1]) / self.resolution
        return i, j

    # ------------------------------------------------------------------ lookup
    def height_at(self, x, y) -> np.ndarray:
        """Bilinear height [m] at world points (any broadcastable shapes).

        NaN where a neighbouring cell is unknown or the point is off the map.
        """
        return self._bilinear(self.heights, x, y)

    def _bilinear(self, grid: np.ndarray, x, y) -> np.ndarray:
        """Bilinear interpolation of a per-cell array on this map's grid (NaN off the map)."""
        i, j = self.world_to_index(x, y)
        i, j = np.broadcast_arrays(i, j)
        nx, ny = self.shape
        inside = (i >= 0) & (i <= nx - 1) & (j >= 0) & (j <= ny - 1)
        z = bilinear(grid, np.clip(i, 0, nx - 1), np.clip(j, 0, ny - 1))
        return np.where(inside, z, np.nan)

    # ------------------------------------------------------------------ derived
    @cached_property
    def known(self) -> np.ndarray:
        """Read-only bool array (nx, ny): True where the height is known (not NaN)."""
        k = ~np.isnan(self.heights)
        k.flags.writeable = False
        return k

    @cached_property
    def _gradient(self) -> tuple[np.ndarray, np.ndarray]:
        gx, gy = np.gradient(self.heights, self.resolution)
        gx.flags.writeable = False
        gy.flags.writeable = False
        return gx, gy

    def gradient(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-cell height gradient (∂h/∂x, ∂h/∂y) [m/m], each (nx, ny), from central differences.

        One-sided differences on the map's edge; NaN next to unknown cells.
        The arrays are read-only and cached.
        """
        return self._gradient

    def slope(self) -> np.ndarray:
        """Per-cell slope angle [rad], shape (nx, ny), from central differences (NaN near unknown cells)."""
        gx, gy = self._gradient
        return np.arctan(np.hypot(gx, gy))

    def slope_at(self, x, y) -> np.ndarray:
        """Slope angle [rad] at world points (any broadcastable shapes).

        The per-cell gradient of :meth:`gradient` is interpolated bilinearly and
        turned into an angle, ``arctan(|∇h|)``; NaN off the map and next to
        unknown cells.
        """
        gx, gy = self._gradient
        return np.arctan(np.hypot(self._bilinear(gx, x, y), self._bilinear(gy, x, y)))

    def filled(self, value: float | str | None = None) -> np.ndarray:
        """A copy of the heights with unknown cells replaced.

        Parameters
        ----------
        value : float or {"min", "nearest"}, optional
            A height [m]; ``"min"`` (the default, also for ``None``) the lowest
            known height; ``"nearest"`` the height of the nearest known cell.
            A map without any known cell is filled with 0.0 (or ``value``).
        """
        h = np.array(self.heights)
        unknown = np.isnan(h)
        if not unknown.any():
            return h
        if not (~unknown).any():
            h[:] = value if isinstance(value, (int, float)) else 0.0
            return h
        if value is None or (isinstance(value, str) and value == "min"):
            h[unknown] = float(h[~unknown].min())
        elif isinstance(value, str) and value == "nearest":
            from scipy.ndimage import distance_transform_edt

            idx = distance_transform_edt(unknown, return_distances=False, return_indices=True)
            h = h[idx[0], idx[1]]
        elif isinstance(value, (int, float, np.floating, np.integer)) and np.isfinite(value):
            h[unknown] = float(value)
        else:
            raise TerrainError(f"fill value must be a finite height [m], 'min' or 'nearest', got {value!r}")
        return h

    @cached_property
    def _filled_cache(self) -> dict:
        return {}

    def filled_view(self, value: float | str | None = None) -> np.ndarray:
        """Like :meth:`filled`, but read-only and cached per ``value`` (no copy on repeated calls)."""
        key = value if value is None or isinstance(value, str) else float(value)
        cache = self._filled_cache
        if key not in cache:
            h = self.filled(value)
            h.flags.writeable = False
            cache[key] = h
        return cache[key]

    def derived(self, key, factory):
        """Memo for data derived from this (immutable) map: ``factory()`` runs once per ``key``.

        For modules that build lookup tables from a map (e.g. patch extraction);
        the result should be treated as read-only.
        """
        cache = self._filled_cache
        k = ("derived", key)
        if k not in cache:
            cache[k] = factory()
        return cache[k]

    def resampled(self, resolution: float) -> HeightMap:
        """This terrain on a grid of another cell size [m], by bilinear interpolation.

        The new grid starts at the same origin and covers as much of the old
        extent as whole cells allow. Cells whose interpolation touches an unknown
        cell are unknown. Coarsening does not low-pass filter first (heights are
        sampled, not averaged).
        """
        res = float(resolution)
        if not np.isfinite(res) or res <= 0:
            raise TerrainError(f"resolution must be a positive number of metres, got {resolution!r}")
        sx, sy = self.size
        eps = 1e-9
        nx = int(np.floor(sx / res + eps)) + 1
        ny = int(np.floor(sy / res + eps)) + 1
        if nx < 2 or ny < 2:
            raise TerrainError(f"resolution {res:g} m is too coarse for a map of {sx:g} × {sy:g} m")
        xs = self.origin[0] + np.minimum(np.arange(nx) * res, sx)
        ys = self.origin[1] + np.minimum(np.arange(ny) * res, sy)
        h = self.height_at(xs[:, None], ys[None, :])
        return HeightMap(h, res, self.origin)

    def with_heights(self, heights: np.ndarray) -> HeightMap:
        """A new map of the same grid with other heights."""
        return HeightMap(heights, self.resolution, self.origin)

    def __repr__(self) -> str:
        nan = int(np.isnan(self.heights).sum())
        return (
            f"HeightMap(shape={self.shape}, resolution={self.resolution:g} m, origin={self.origin}, "
            f"size={self.size[0]:.2f}×{self.size[1]:.2f} m, unknown={nan})"
        )
