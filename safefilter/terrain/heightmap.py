"""``HeightMap``: an immutable 2.5D elevation grid.

Axis convention
---------------
``heights[i, j]`` is the terrain height [m] at the cell *centre*

    x = origin[0] + i · resolution,    y = origin[1] + j · resolution,

so the **first array axis is x** and the second is y (world frame, z up).
The map covers ``x ∈ [x_min, x_max]``, ``y ∈ [y_min, y_max]`` between the
first and last cell centres. ``NaN`` marks an unknown cell; lookups that touch
an unknown cell, or fall outside the map, return ``NaN``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from safefilter.errors import TerrainError

__all__ = ["HeightMap"]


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
        return self.heights.shape  # type: ignore[return-value]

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
        i, j = self.world_to_index(x, y)
        i, j = np.broadcast_arrays(i, j)
        nx, ny = self.shape
        inside = (i >= 0) & (i <= nx - 1) & (j >= 0) & (j <= ny - 1)
        ic = np.clip(i, 0, nx - 1)
        jc = np.clip(j, 0, ny - 1)
        i0 = np.minimum(np.floor(ic).astype(np.intp), nx - 2)
        j0 = np.minimum(np.floor(jc).astype(np.intp), ny - 2)
        fi = ic - i0
        fj = jc - j0
        H = self.heights
        z = (
            H[i0, j0] * (1 - fi) * (1 - fj)
            + H[i0 + 1, j0] * fi * (1 - fj)
            + H[i0, j0 + 1] * (1 - fi) * fj
            + H[i0 + 1, j0 + 1] * fi * fj
        )
        return np.where(inside, z, np.nan)

    def slope(self) -> np.ndarray:
        """Per-cell slope angle [rad], shape (nx, ny), from central differences (NaN near unknown cells)."""
        gx, gy = np.gradient(self.heights, self.resolution)
        return np.arctan(np.hypot(gx, gy))

    def filled(self, value: float | None = None) -> np.ndarray:
        """A copy of the heights with unknown cells replaced (by ``value``, default the known minimum)."""
        h = np.array(self.heights)
        if np.isnan(h).any():
            if value is None:
                known = h[~np.isnan(h)]
                value = float(known.min()) if known.size else 0.0
            h[np.isnan(h)] = value
        return h

    def with_heights(self, heights: np.ndarray) -> "HeightMap":
        """A new map of the same grid with other heights."""
        return HeightMap(heights, self.resolution, self.origin)

    def __repr__(self) -> str:
        nan = int(np.isnan(self.heights).sum())
        return (
            f"HeightMap(shape={self.shape}, resolution={self.resolution:g} m, origin={self.origin}, "
            f"size={self.size[0]:.2f}×{self.size[1]:.2f} m, unknown={nan})"
        )
