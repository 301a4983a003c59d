"""A coarse picture of the terrain a run saw: robot-centred maps pasted onto one world-fixed grid.

For plots only: each cell of the mosaic takes the nearest cell of the latest map
that knows it (nearest-neighbour, no blending); cells no map knew stay NaN.
"""

from __future__ import annotations

import math

import numpy as np

from safefilter.errors import InputError
from safefilter.terrain.heightmap import HeightMap

__all__ = ["MapMosaic"]


class MapMosaic:
    """A world-fixed grid filled from maps as they come.

    Parameters
    ----------
    origin : (float, float)
        World (x, y) of cell [0, 0]'s centre [m].
    shape : (int, int)
        Cells along x and y.
    resolution : float
        [m].
    """

    def __init__(self, origin: tuple[float, float], shape: tuple[int, int], resolution: float) -> None:
        if not (math.isfinite(resolution) and resolution > 0) or min(shape) < 2:
            raise InputError(f"a mosaic needs a positive resolution and ≥ 2 × 2 cells, got {resolution}, {shape}")
        self.origin = (float(origin[0]), float(origin[1]))
        self.resolution = float(resolution)
        self.heights = np.full((int(shape[0]), int(shape[1])), np.nan)
        self.maps = 0

    @classmethod
    def around(cls, xy: np.ndarray, *, margin: float, resolution: float, max_cells: int = 1200) -> MapMosaic:
        """A mosaic covering the points ``xy`` (k, 2) plus ``margin`` [m] (coarser when it would exceed ``max_cells``)."""
        lo = np.nanmin(xy, axis=0) - margin
        hi = np.nanmax(xy, axis=0) + margin
        res = max(float(resolution), float(np.max(hi - lo)) / max_cells)
        shape = (int(math.ceil((hi[0] - lo[0]) / res)) + 1, int(math.ceil((hi[1] - lo[1]) / res)) + 1)
        return cls((float(lo[0]), float(lo[1])), shape, res)

    def add(self, hm: HeightMap) -> None:
        """Paste the known cells of ``hm`` (nearest cell) over what the mosaic holds."""
        x0, x1, y0, y1 = hm.extent
        res = self.resolution
        i0 = max(int(math.ceil((x0 - self.origin[0]) / res)), 0)
        i1 = min(int(math.floor((x1 - self.origin[0]) / res)), self.heights.shape[0] - 1)
        j0 = max(int(math.ceil((y0 - self.origin[1]) / res)), 0)
        j1 = min(int(math.floor((y1 - self.origin[1]) / res)), self.heights.shape[1] - 1)
        if i1 < i0 or j1 < j0:
            return
        xs = self.origin[0] + np.arange(i0, i1 + 1) * res
        ys = self.origin[1] + np.arange(j0, j1 + 1) * res
        a = np.clip(np.rint((xs - hm.origin[0]) / hm.resolution).astype(np.intp), 0, hm.shape[0] - 1)
        b = np.clip(np.rint((ys - hm.origin[1]) / hm.resolution).astype(np.intp), 0, hm.shape[1] - 1)
        patch = hm.heights[np.ix_(a, b)]
        known = ~np.isnan(patch)
        view = self.heights[i0 : i1 + 1, j0 : j1 + 1]
        view[known] = patch[known]
        self.maps += 1

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the cell centres [m]."""
        nx, ny = self.heights.shape
        return (
            self.origin[0],
            self.origin[0] + (nx - 1) * self.resolution,
            self.origin[1],
            self.origin[1] + (ny - 1) * self.resolution,
        )
