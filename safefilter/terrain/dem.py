"""Real elevation models (DEMs) as robot-scale height maps.

A DEM of a hillside becomes a test terrain by shrinking it: lengths are
multiplied by ``horizontal_scale`` and heights by ``vertical_scale`` (which
defaults to the horizontal one — **equal factors keep every slope**, so a 30°
hillside stays a 30° slope under the robot).

Sources
-------
* :func:`from_array`: a 2-D array with its cell size;
* :func:`load_dem`: a ``.npz`` file (arrays ``heights`` [m] and ``resolution``
  [m/cell]; optional ``origin`` (2,) [m] and ``nodata``), written by
  :func:`save_dem`, loaded with ``allow_pickle=False``; or a GeoTIFF (needs
  ``tifffile``: ``pip install 'safefilter[geo]'``) whose cell size comes from
  its ``ModelPixelScaleTag`` (or ``resolution=``) and whose ``GDAL_NODATA``
  value becomes NaN.

Array layouts (:data:`LAYOUTS`)
-------------------------------
* ``"xy"``: ``heights[i, j]`` at x = i·res_x, y = j·res_y — the
  :class:`HeightMap` convention (default for arrays and ``.npz``);
* ``"raster"``: image/GeoTIFF order — row 0 is the northern (largest-y) edge,
  columns run east (x). Converted with ``heights[::-1, :].T``.

Cells that are not square (``resolution=(res_x, res_y)``) are resampled to a
square grid (bilinear). ``target_resolution`` resamples the scaled map to a
given cell size, e.g. 0.02 m for the MuJoCo world. Unknown cells (NaN, or the
``nodata`` value) stay NaN; a resampled cell is unknown when its interpolation
touches one.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import cast

import numpy as np

from safefilter.errors import FileFormatError, TerrainError
from safefilter.terrain.heightmap import HeightMap, bilinear
from safefilter.validation import check_positive

__all__ = ["from_array", "load_dem", "save_dem", "resample", "LAYOUTS"]

LAYOUTS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "xy": lambda a: a,
    "raster": lambda a: a[::-1, :].T,
}
"""Array layout name → function turning such an array into HeightMap order (first axis x)."""

# GeoTIFF keys (GeoTIFF 1.0 spec)
_GT_MODEL_TYPE = 1024  # 1 projected, 2 geographic (degrees), 3 geocentric
_PROJ_LINEAR_UNITS = 3076
_LINEAR_UNITS_M = {9001: 1.0, 9002: 0.3048, 9003: 1200.0 / 3937.0}  # metre, foot, US survey foot


def _cell_size(resolution, err=TerrainError) -> tuple[float, float]:
    """(res_x, res_y) [m] from a number or a pair."""
    try:
        r = np.asarray(resolution, dtype=np.float64)
    except (TypeError, ValueError):
        raise err(f"resolution must be a cell size [m] or a pair (res_x, res_y), got {resolution!r}") from None
    if r.ndim > 1 or r.size not in (1, 2):
        raise err(f"resolution must be a cell size [m] or a pair (res_x, res_y), got {resolution!r}")
    vals = r.reshape(-1)
    return check_positive(vals[0], "resolution", error=err), check_positive(vals[-1], "resolution", error=err)


def _nodata_mask(a: np.ndarray, nodata: float) -> np.ndarray:
    """Cells equal to ``nodata``, compared in the array's own dtype (float32 sentinels match)."""
    nd = float(nodata)
    if np.isnan(nd):
        return np.zeros(a.shape, dtype=bool)
    if a.dtype.kind in "iu":
        info = np.iinfo(a.dtype)
        if nd != np.floor(nd) or not info.min <= nd <= info.max:
            return np.zeros(a.shape, dtype=bool)
    return a == np.array(nd).astype(a.dtype)


def _to_square(h: np.ndarray, rx: float, ry: float, res: float) -> np.ndarray:
    """Resample an (nx, ny) grid with cells rx × ry [m] to square cells of ``res`` over the same extent."""
    sx, sy = (h.shape[0] - 1) * rx, (h.shape[1] - 1) * ry
    eps = 1e-9
    nx = int(np.floor(sx / res + eps)) + 1
    ny = int(np.floor(sy / res + eps)) + 1
    if nx < 2 or ny < 2:
        raise TerrainError(f"target resolution {res:g} m is too coarse for a DEM of {sx:g} × {sy:g} m")
    fi = np.minimum(np.arange(nx) * res, sx) / rx
    fj = np.minimum(np.arange(ny) * res, sy) / ry
    return bilinear(h, fi[:, None], fj[None, :])


def resample(heightmap: HeightMap, resolution: float) -> HeightMap:
    """The map on a grid of another cell size [m] (bilinear; see :meth:`HeightMap.resampled`)."""
    if not isinstance(heightmap, HeightMap):
        raise TerrainError(f"heightmap must be a HeightMap, got {type(heightmap).__name__}")
    return heightmap.resampled(resolution)


def from_array(
    heights,
    resolution,
    *,
    horizontal_scale: float = 1.0,
    vertical_scale: float | None = None,
    origin=(0.0, 0.0),
    layout: str = "xy",
    nodata: float | None = None,
    target_resolution: float | None = None,
    subtract_min: bool = False,
) -> HeightMap:
    """A height map from a DEM array, rescaled to the robot's world.

    Parameters
    ----------
    heights : array_like, 2-D
        Elevations in the DEM's units (metres for real DEMs); NaN = unknown.
    resolution : float or (float, float)
        DEM cell size [m/cell], or (along x, along y) for non-square cells.
    horizontal_scale : float
        Factor on lengths (e.g. 1e-4 turns 100 m cells into 1 cm cells).
    vertical_scale : float, optional
        Factor on heights; default ``horizontal_scale`` (slopes preserved).
    origin : (float, float)
        World (x, y) of the first cell's centre in the result [m].
    layout : {"xy", "raster"}
        How the array is ordered (see :data:`LAYOUTS`).
    nodata : float, optional
        Value marking unknown cells (becomes NaN).
    target_resolution : float, optional
        Resample the scaled map to this cell size [m]; non-square cells are
        otherwise resampled to the smaller scaled side.
    subtract_min : bool
        Shift heights so the lowest known cell is at 0.

    Raises
    ------
    TerrainError
        Bad array, cell size, factor or layout.
    """
    if layout not in LAYOUTS:
        raise TerrainError(f"layout must be one of {sorted(LAYOUTS)}, got {layout!r}")
    a = np.asarray(heights)
    if a.dtype.kind not in "iuf" or a.ndim != 2:
        raise TerrainError(f"heights must be a 2-D numeric array, got dtype {a.dtype} and shape {a.shape}")
    h = a.astype(np.float64)
    if nodata is not None:
        h[_nodata_mask(a, nodata)] = np.nan
    if np.isinf(h).any():
        raise TerrainError("heights contain ±inf; use NaN or nodata for unknown cells")
    h = LAYOUTS[layout](h)
    rx, ry = _cell_size(resolution)
    hs = check_positive(horizontal_scale, "horizontal_scale", error=TerrainError)
    vs = hs if vertical_scale is None else check_positive(vertical_scale, "vertical_scale", error=TerrainError)
    h = h * vs
    rx, ry = rx * hs, ry * hs
    if target_resolution is not None:
        res = check_positive(target_resolution, "target_resolution", error=TerrainError)
        h = h if (rx == ry == res) else _to_square(h, rx, ry, res)
    elif rx != ry:
        res = min(rx, ry)
        h = _to_square(h, rx, ry, res)
    else:
        res = rx
    if subtract_min:
        known = h[~np.isnan(h)]
        if known.size:
            h = h - known.min()
    return HeightMap(h, res, origin)


# ---------------------------------------------------------------------- files
def save_dem(path: str | os.PathLike, heightmap: HeightMap) -> Path:
    """Write a map as ``.npz`` (``heights``, ``resolution``, ``origin``; HeightMap layout) that :func:`load_dem` reads."""
    if not isinstance(heightmap, HeightMap):
        raise TerrainError(f"heightmap must be a HeightMap, got {type(heightmap).__name__}")
    p = Path(path)
    if p.suffix != ".npz":
        p = p.with_suffix(p.suffix + ".npz") if p.suffix else p.with_suffix(".npz")
    np.savez(
        p,
        heights=np.asarray(heightmap.heights),
        resolution=np.float64(heightmap.resolution),
        origin=np.asarray(heightmap.origin, dtype=np.float64),
    )
    return p


def _read_npz(p: Path) -> dict:
    try:
        with np.load(p, allow_pickle=False) as z:
            files = set(z.files)
            for key in ("heights", "resolution"):
                if key not in files:
                    raise FileFormatError(f"{p}: missing array {key!r} (found {sorted(files)})")
            out = {"heights": z["heights"], "resolution": z["resolution"]}
            if "origin" in files:
                out["origin"] = z["origin"]
            if "nodata" in files:
                out["nodata"] = z["nodata"]
    except FileFormatError:
        raise
    except MemoryError as e:
        raise FileFormatError(f"{p}: not a readable .npz DEM (an array claims more memory than there is)") from e
    except Exception as e:  # numpy's header parser and zipfile raise many kinds on corrupted bytes
        raise FileFormatError(f"{p}: not a readable .npz DEM ({type(e).__name__}: {e})") from e
    h = out["heights"]
    if h.ndim != 2 or h.dtype.kind not in "iuf":
        raise FileFormatError(f"{p}: 'heights' must be a 2-D numeric array, got dtype {h.dtype} and shape {h.shape}")
    try:
        out["resolution"] = _cell_size(out["resolution"], FileFormatError)
    except FileFormatError as e:
        raise FileFormatError(f"{p}: bad 'resolution': {e}") from None
    if "origin" in out:
        o = out["origin"]
        if o.shape != (2,) or o.dtype.kind not in "iuf" or not np.all(np.isfinite(o)):
            raise FileFormatError(f"{p}: 'origin' must be two finite numbers [m], got {o!r}")
        out["origin"] = (float(o[0]), float(o[1]))
    if "nodata" in out:
        nd = out["nodata"]
        if nd.shape != () or nd.dtype.kind not in "iuf":
            raise FileFormatError(f"{p}: 'nodata' must be a number, got {nd!r}")
        out["nodata"] = float(nd)
    out["layout"] = "xy"
    return out


MAX_DEM_CELLS = 200_000_000
"""Largest DEM (cells) :func:`load_dem` reads; a bigger claim means a corrupted header."""


def _geokeys(tag_value) -> dict[int, int]:
    v = [int(x) for x in tag_value]
    if len(v) < 4:
        return {}
    n = v[3]
    keys = {}
    for k in range(n):
        key, loc, count, value = v[4 + 4 * k : 8 + 4 * k]
        if loc == 0 and count == 1:  # value stored in place
            keys[key] = value
    return keys


def _read_geotiff(p: Path, resolution) -> dict:
    try:
        import tifffile
    except ImportError:
        raise TerrainError(
            "reading GeoTIFF DEMs needs tifffile: pip install tifffile (or pip install 'safefilter[geo]')"
        ) from None
    try:
        with tifffile.TiffFile(p) as tf:
            page = cast("tifffile.TiffPage", tf.pages[0])  # the first page is always a TiffPage
            cells = int(np.prod(page.shape, dtype=np.float64))
            if cells > MAX_DEM_CELLS:
                raise FileFormatError(
                    f"{p}: the GeoTIFF claims {page.shape} cells ({cells:.3g}), more than the "
                    f"{MAX_DEM_CELLS:.0e} a DEM may have; the file is corrupted or not a DEM"
                )
            data = page.asarray()
            tags = page.tags
            scale_tag = tags.get("ModelPixelScaleTag")
            scale = tuple(float(s) for s in scale_tag.value) if scale_tag is not None else None
            gk = tags.get("GeoKeyDirectoryTag")
            geokeys = _geokeys(gk.value) if gk is not None else {}
            nd = tags.get("GDAL_NODATA")
            nodata = nd.value if nd is not None else None
    except FileFormatError:
        raise
    except MemoryError as e:
        raise FileFormatError(f"{p}: not a readable GeoTIFF (it claims more memory than there is)") from e
    except Exception as e:  # tifffile raises many kinds (TypeError, struct.error, ...) on corrupted tags
        raise FileFormatError(f"{p}: not a readable GeoTIFF ({type(e).__name__}: {e})") from e
    data = np.asarray(data)
    if data.ndim == 3 and 1 in (data.shape[0], data.shape[-1]):  # one band stored as (1, H, W) or (H, W, 1)
        data = data.reshape(data.shape[1:] if data.shape[0] == 1 else data.shape[:2])
    if data.ndim != 2 or data.dtype.kind not in "iuf":
        raise FileFormatError(
            f"{p}: expected one band of numeric elevations, got dtype {data.dtype} shape {data.shape}"
        )
    out: dict = {"heights": data, "layout": "raster"}
    if resolution is None:
        if scale is None or len(scale) < 2:
            raise FileFormatError(f"{p}: no ModelPixelScaleTag; pass resolution= (cell size in metres)")
        if geokeys.get(_GT_MODEL_TYPE) == 2:
            raise FileFormatError(
                f"{p}: the pixel scale is in degrees (geographic coordinates); pass resolution= in metres"
            )
        unit = geokeys.get(_PROJ_LINEAR_UNITS, 9001)
        if unit not in _LINEAR_UNITS_M:
            raise FileFormatError(f"{p}: unsupported linear unit code {unit}; pass resolution= in metres")
        f = _LINEAR_UNITS_M[unit]
        try:
            out["resolution"] = _cell_size((scale[0] * f, scale[1] * f), FileFormatError)
        except FileFormatError as e:
            raise FileFormatError(f"{p}: bad ModelPixelScaleTag {scale}: {e}") from None
    if nodata is not None:
        try:
            out["nodata"] = float(str(nodata).strip().strip("\x00"))
        except ValueError:
            raise FileFormatError(f"{p}: GDAL_NODATA {nodata!r} is not a number") from None
    return out


_READERS = {".npz": lambda p, res: _read_npz(p), ".tif": _read_geotiff, ".tiff": _read_geotiff}


def load_dem(
    path: str | os.PathLike,
    resolution=None,
    *,
    horizontal_scale: float = 1.0,
    vertical_scale: float | None = None,
    origin=None,
    layout: str | None = None,
    nodata: float | None = None,
    target_resolution: float | None = None,
    subtract_min: bool = False,
) -> HeightMap:
    """Read a DEM file (``.npz`` or GeoTIFF) and rescale it (see :func:`from_array`).

    Parameters
    ----------
    path : str or PathLike
        ``.npz``, ``.tif`` or ``.tiff``.
    resolution : float or (float, float), optional
        Cell size [m]; overrides the file's (required for a GeoTIFF without a
        pixel scale, or one in degrees).
    origin : (float, float), optional
        Default: the ``.npz`` file's ``origin``, else (0, 0).
    layout : {"xy", "raster"}, optional
        Default: "xy" for ``.npz``, "raster" for GeoTIFF.
    nodata : float, optional
        Default: the file's (``.npz`` array ``nodata``, GeoTIFF ``GDAL_NODATA``).
    horizontal_scale, vertical_scale, target_resolution, subtract_min
        As in :func:`from_array`.

    Raises
    ------
    FileFormatError
        Missing file, unknown extension, unreadable or malformed content.
    TerrainError
        tifffile missing for a GeoTIFF, or bad scaling arguments.
    """
    p = Path(path)
    reader = _READERS.get(p.suffix.lower())
    if reader is None:
        raise FileFormatError(f"{p}: unknown DEM format {p.suffix!r}; use one of {sorted(_READERS)}")
    if not p.is_file():
        raise FileFormatError(f"DEM file not found: {p}")
    data = reader(p, resolution)
    res = resolution if resolution is not None else data["resolution"]
    return from_array(
        data["heights"],
        res,
        horizontal_scale=horizontal_scale,
        vertical_scale=vertical_scale,
        origin=origin if origin is not None else data.get("origin", (0.0, 0.0)),
        layout=layout if layout is not None else data["layout"],
        nodata=nodata if nodata is not None else data.get("nodata"),
        target_resolution=target_resolution,
        subtract_min=subtract_min,
    )
