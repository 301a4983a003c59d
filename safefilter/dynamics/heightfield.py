"""``HeightField``: a torch view of a :class:`~safefilter.terrain.HeightMap` for
batched, differentiable height lookups.

Built once per map (the planner and the barriers reuse it every control step).

Unknown cells
-------------
NaN cells of the map are *filled* before any lookup, by ``fill`` when given and
otherwise by the **lowest known height** of the map (the same default as
:meth:`HeightMap.filled`). Treating unknown terrain as a hole at the lowest
known level is the conservative choice for a model that predicts roll and
pitch: a wheel over an unknown cell drops, the predicted tilt grows, and a
tilt barrier becomes more cautious there. A map with no known cell is filled
with 0.0 and a warning. :meth:`HeightField.is_known` tells whether a lookup
touched only known cells.

Off the map
-----------
Lookups **clamp to the border**: a point outside the covered area gets the
height of the nearest border point, and the gradient with respect to the
clamped coordinate is zero there. Use :meth:`HeightField.contains` (or
:meth:`KinodynamicModel.on_map`) to detect it.

Interpolation
-------------
Bilinear between the four surrounding cell centres, exactly as
:meth:`HeightMap.height_at` on the map's covered area; the result is
continuous, piecewise bilinear, and its gradient with respect to (x, y) jumps
at cell boundaries. Internally one table holds, per cell, the four bilinear
coefficients, so a lookup is a single gather plus a few multiply-adds.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import torch

from safefilter.errors import InputError, TerrainError
from safefilter.terrain.heightmap import HeightMap, bilinear_coefficients

__all__ = ["HeightField", "as_heightfield"]


class HeightField:
    """Filled heights of a :class:`HeightMap` as a torch tensor, with bilinear lookup.

    Parameters
    ----------
    heightmap : HeightMap
        The terrain; ``heights[i, j]`` is at x = origin[0] + i·res, y = origin[1] + j·res.
    fill : float, optional
        Height [m] given to unknown (NaN) cells; default the lowest known height.
    dtype : torch.dtype
        Floating dtype of :attr:`heights` and the default for lookups with
        non-tensor inputs. Lookups with tensors use the tensors' dtype and device
        (tables for other dtypes are built once, on first use, and cached here).
    device : torch.device or str, optional

    Attributes
    ----------
    heightmap : HeightMap
    fill : float
        The value used for unknown cells [m].
    heights : torch.Tensor, shape (nx, ny)
        Filled heights [m].
    known : torch.Tensor of bool, shape (nx, ny)
        Which cells were known in the map.
    """

    def __init__(
        self,
        heightmap: HeightMap,
        *,
        fill: float | None = None,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str | None = None,
    ) -> None:
        if not isinstance(heightmap, HeightMap):
            raise TerrainError(f"HeightField needs a safefilter.terrain.HeightMap, got {type(heightmap).__name__}")
        if not (isinstance(dtype, torch.dtype) and dtype.is_floating_point):
            raise InputError(f"dtype must be a floating torch dtype, got {dtype!r}")
        raw = heightmap.heights
        unknown = np.isnan(raw)
        if fill is None:
            if unknown.all():
                warnings.warn("height map has no known cell; filling it with 0.0 m", RuntimeWarning, stacklevel=2)
                fill = 0.0
            else:
                fill = float(raw[~unknown].min())
        fill = float(fill)
        if not np.isfinite(fill):
            raise TerrainError(f"fill must be a finite height in metres, got {fill!r}")
        filled = np.where(unknown, fill, raw)

        self.heightmap = heightmap
        self.fill = fill
        self.heights = torch.tensor(filled, dtype=dtype, device=device)
        filled.flags.writeable = False
        self._filled = filled  # float64, read-only source of the tables for every dtype
        self.known = torch.as_tensor(~unknown, device=device).clone()
        self.dtype = dtype
        self.device = self.heights.device
        self.resolution = heightmap.resolution
        self.origin = heightmap.origin
        self.shape: tuple[int, int] = heightmap.shape
        self._coef_cache: dict[tuple[torch.dtype, torch.device], torch.Tensor] = {}
        self._known_cache: dict[torch.device, torch.Tensor] = {}
        self._grid_cache: dict[tuple[torch.dtype, torch.device], tuple[torch.Tensor, ...]] = {}

    # ------------------------------------------------------------------ geometry
    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) [m] between the outer cell centres."""
        return self.heightmap.extent

    def contains(self, x: Any, y: Any, margin: float = 0.0) -> torch.Tensor:
        """Whether world points lie inside the covered area, at least ``margin`` [m] from its edge.

        Returns a bool tensor of the broadcast shape of ``x`` and ``y``.
        """
        x, y = self._coerce(x, y)
        x0, x1, y0, y1 = self.extent
        return (x >= x0 + margin) & (x <= x1 - margin) & (y >= y0 + margin) & (y <= y1 - margin)

    # ------------------------------------------------------------------ lookup
    def height(self, x: Any, y: Any) -> torch.Tensor:
        """Bilinear terrain height [m] at world points, differentiable in x and y.

        Parameters
        ----------
        x, y : tensor or array_like, broadcastable shapes (...)
            World coordinates [m]. Non-tensors become tensors of :attr:`dtype`.

        Returns
        -------
        z : torch.Tensor, shape broadcast(x, y)
            Heights [m] (unknown cells filled, off-map points clamped to the border).
        """
        x, y = self._coerce(x, y)
        return self.height_xy(torch.stack([x, y], dim=-1))

    def height_xy(self, xy: torch.Tensor) -> torch.Tensor:
        """:meth:`height` of points stacked as ``xy`` (..., 2) [m] (a floating tensor); returns (...).

        The per-cell coefficients come from the table of every cell (built on the first lookup of
        more than :attr:`FEW_POINTS` points in a dtype, then kept) or, for a few points while there
        is no table yet (a barrier's four wheels on a fresh map), from those cells alone: the same
        float64 arithmetic, so the same numbers.
        """
        f, cell = self._locate_xy(xy)
        key = (xy.dtype, xy.device)
        if key not in self._coef_cache and cell.numel() <= self.FEW_POINTS:
            c = torch.as_tensor(self._cell_coefficients(cell.reshape(-1).cpu().numpy()), dtype=xy.dtype)
            c = c.to(xy.device).reshape(*cell.shape, 4)
        else:
            coef = self._coefficients(xy.dtype, xy.device)
            c = coef.index_select(0, cell.reshape(-1)).reshape(*cell.shape, 4)
        fi, fj = f.unbind(-1)
        c0, c1, c2, c3 = c.unbind(-1)
        return c0 + fi * c1 + fj * (c2 + fi * c3)

    __call__ = height

    def is_known(self, x: Any, y: Any) -> torch.Tensor:
        """Whether the lookup at (x, y) uses only known cells (bool, broadcast shape).

        Points off the map count as unknown.
        """
        x, y = self._coerce(x, y)
        with torch.no_grad():
            fi, fj, cell = self._locate(x, y)
        known = self._known_cells(x.device)
        return known.index_select(0, cell.reshape(-1)).reshape(cell.shape) & self.contains(x, y)

    def to(self, dtype: torch.dtype | None = None, device: torch.device | str | None = None) -> HeightField:
        """A height field of the same map and fill with another default dtype / device."""
        return HeightField(
            self.heightmap,
            fill=self.fill,
            dtype=dtype or self.dtype,
            device=device if device is not None else self.device,
        )

    # ------------------------------------------------------------------ internals
    def _coerce(self, x: Any, y: Any) -> tuple[torch.Tensor, torch.Tensor]:
        if not isinstance(x, torch.Tensor) and not isinstance(y, torch.Tensor):
            x = torch.as_tensor(x, dtype=self.dtype, device=self.device)
            y = torch.as_tensor(y, dtype=self.dtype, device=self.device)
        else:
            ref = x if isinstance(x, torch.Tensor) else y
            x = torch.as_tensor(x, device=ref.device)
            y = torch.as_tensor(y, device=ref.device)
            dtype = torch.promote_types(x.dtype, y.dtype)
            if not dtype.is_floating_point:
                dtype = self.dtype
            x, y = x.to(dtype), y.to(dtype)
        if x.shape != y.shape:
            try:
                x, y = torch.broadcast_tensors(x, y)
            except RuntimeError as exc:
                raise InputError(f"x and y do not broadcast: shapes {tuple(x.shape)} and {tuple(y.shape)}") from exc
        return x, y

    def _locate(self, x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Fractions inside the cell (differentiable) and flat cell index (long)."""
        f, cell = self._locate_xy(torch.stack([x, y], dim=-1))
        return f[..., 0], f[..., 1], cell

    def _locate_xy(self, xy: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Fractions (..., 2) inside the cell (differentiable) and flat cell index (..., long)."""
        origin, zero, upper, last, stride = self._grid_constants(xy.dtype, xy.device)
        ij = torch.clamp((xy - origin) * (1.0 / self.resolution), min=zero, max=upper)
        ij0 = torch.minimum(torch.floor(ij.detach()), last)
        cell = ij0.long() @ stride
        return ij - ij0, cell

    def _grid_constants(self, dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, ...]:
        """(origin, 0, largest index, largest cell index) as ``dtype`` tensors, and the integer cell strides."""
        key = (dtype, torch.device(device))
        consts = self._grid_cache.get(key)
        if consts is None:
            nx, ny = self.shape
            consts = tuple(
                torch.tensor(v, dtype=dtype, device=device)
                for v in (self.origin, (0.0, 0.0), (nx - 1.0, ny - 1.0), (nx - 2.0, ny - 2.0))
            ) + (torch.tensor((ny - 1, 1), dtype=torch.long, device=device),)
            self._grid_cache[key] = consts
        return consts

    FEW_POINTS = 64
    """Lookups of at most this many points before the coefficient table exists read their cells alone."""

    def _cell_coefficients(self, cells: np.ndarray) -> np.ndarray:
        """The rows (k, 4) of the coefficient table for flat cell indices ``cells`` (k,), in float64."""
        i, j = np.divmod(cells, self.shape[1] - 1)
        return bilinear_coefficients(self._filled, i, j)

    def _coefficients(self, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
        """Per-cell bilinear coefficients (a, b, c, d): z = a + b·fi + c·fj + d·fi·fj."""
        key = (dtype, torch.device(device))
        coef = self._coef_cache.get(key)
        if coef is None:
            table = bilinear_coefficients(self._filled)
            coef = torch.as_tensor(table, dtype=dtype, device=device).contiguous()
            self._coef_cache[key] = coef
        return coef

    def _known_cells(self, device: torch.device) -> torch.Tensor:
        key = torch.device(device)
        k = self._known_cache.get(key)
        if k is None:
            m = ~np.isnan(self.heightmap.heights)
            cells = m[:-1, :-1] & m[1:, :-1] & m[:-1, 1:] & m[1:, 1:]
            k = torch.as_tensor(cells.reshape(-1), device=device)
            self._known_cache[key] = k
        return k

    def __repr__(self) -> str:
        return f"HeightField({self.heightmap!r}, fill={self.fill:g} m, dtype={self.dtype})"


def as_heightfield(terrain: HeightField | HeightMap, dtype: torch.dtype = torch.float32) -> HeightField:
    """``terrain`` itself if it is a :class:`HeightField`, else a new one built from the map.

    Building one costs a pass over the map; callers that look up every step should
    build it once and pass the :class:`HeightField`.
    """
    if isinstance(terrain, HeightField):
        return terrain
    if isinstance(terrain, HeightMap):
        return HeightField(terrain, dtype=dtype)
    raise TerrainError(f"expected a HeightField or HeightMap, got {type(terrain).__name__}")
