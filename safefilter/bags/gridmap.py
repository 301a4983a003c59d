"""grid_map messages ↔ :class:`~safefilter.terrain.HeightMap`: storage order, circular buffer, pose.

How grid_map lays out a map (grid_map_core / grid_map_ros)
-----------------------------------------------------------
* ``info.resolution`` [m/cell], ``info.length_x``/``length_y`` [m] = cells · resolution,
  ``info.pose.position`` = the map's **centre** in the header's frame.
* Each layer is a ``std_msgs/Float32MultiArray`` holding an (nx, ny) matrix in
  **column-major** order (``layout.dim[0].label == "column_index"``, size ny;
  ``dim[1]`` ``"row_index"``, size nx): element (r, c) is ``data[c · nx + r]``.
  (A row-major layout, ``dim[0].label == "row_index"``, is read too.)
* The matrix is a **circular buffer**: storage index s holds the cell whose
  unwrapped index is ``(s − start) mod n``, with ``start = (outer_start_index,
  inner_start_index)`` along (x, y).
* Unwrapped index (0, 0) is the cell at the map's **max-x / max-y** corner;
  index i grows towards −x, j towards −y. The centre of unwrapped cell (i, j) is

      x = cx + length_x / 2 − (i + ½) · resolution,   y = cy + length_y / 2 − (j + ½) · resolution.

* NaN marks an unknown cell (as in safefilter).

A :class:`HeightMap` has cell [0, 0] at the min-x / min-y corner and its first
axis along +x, so ``heights = unwrapped[::-1, ::-1]`` and
``origin = (cx − length_x/2 + res/2, cy − length_y/2 + res/2)``.

Orientation. grid_map maps are aligned with their frame, and grid_map itself
ignores ``info.pose.orientation``. Here an identity (or all-zero, i.e. unset)
quaternion is the usual case and keeps every cell exactly; a rotation about z
alone is honoured by resampling the map (bilinear, NaN where a sample touches an
unknown cell) onto a grid aligned with the frame at the same resolution; any roll
or pitch is refused. Heights are taken as they are (grid_map stores them in the
header's frame; the pose's z is not added).

Round trip. :func:`gridmap_arrays` writes a HeightMap the same way, so
HeightMap → message → HeightMap gives the same float32 heights and the same
origin up to one rounding of float64 arithmetic (≈ 1e-16 m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from safefilter.bags.errors import BrokenMessageError, MissingTopicError
from safefilter.terrain.heightmap import HeightMap

__all__ = ["GridMapGeometry", "heightmap_from_gridmap", "gridmap_arrays", "unwrap", "yaw_of_quaternion"]

_ROT_TOL = 1e-9  # |yaw| below this is no rotation [rad]
_TILT_TOL = 1e-6  # largest roll / pitch of a map pose taken as level [rad]


@dataclass(frozen=True)
class GridMapGeometry:
    """Where a grid_map message lies: what :func:`gridmap_arrays` returns besides the data.

    Attributes
    ----------
    resolution : float
        [m/cell].
    length_x, length_y : float
        [m].
    center : (float, float)
        Map centre (x, y) in the frame [m].
    """

    resolution: float
    length_x: float
    length_y: float
    center: tuple[float, float]


def unwrap(storage: np.ndarray, start: tuple[int, int]) -> np.ndarray:
    """The unwrapped matrix of a circular buffer: ``out[u] = storage[(u + start) mod n]`` per axis."""
    return np.roll(storage, (-int(start[0]), -int(start[1])), axis=(0, 1))


def yaw_of_quaternion(x: float, y: float, z: float, w: float) -> tuple[float, float, float]:
    """(roll, pitch, yaw) [rad] of a ROS (x, y, z, w) quaternion; an all-zero one counts as identity."""
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if n == 0.0:
        return 0.0, 0.0, 0.0
    x, y, z, w = x / n, y / n, z / n, w / n
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def _layer_matrix(msg: Any, index: int, nx: int, ny: int, where: str) -> np.ndarray:
    arr = msg.data[index]
    data = np.asarray(arr.data, dtype=np.float32).reshape(-1)
    if data.size != nx * ny:
        raise BrokenMessageError(f"{where}: layer holds {data.size} values, the geometry needs {nx} × {ny}")
    dims = list(getattr(arr.layout, "dim", []) or [])
    labels = [str(getattr(d, "label", "")) for d in dims]
    row_major = bool(labels) and labels[0] == "row_index"
    if len(dims) >= 2:
        sizes = [int(d.size) for d in dims[:2]]
        expect = [nx, ny] if row_major else [ny, nx]
        if sizes != expect:
            raise BrokenMessageError(f"{where}: layout sizes {sizes} do not match the geometry {nx} × {ny}")
    offset = int(getattr(arr.layout, "data_offset", 0) or 0)
    if offset:
        raise BrokenMessageError(f"{where}: a layout data_offset ({offset}) is not supported")
    return data.reshape(nx, ny) if row_major else data.reshape(ny, nx).T


def heightmap_from_gridmap(msg: Any, layer: str = "elevation", *, where: str = "grid_map") -> HeightMap:
    """The ``layer`` of a deserialized grid_map message as a HeightMap in the message's frame.

    Parameters
    ----------
    msg : grid_map_msgs/msg/GridMap (ROS 1 or ROS 2 layout)
    layer : str
        Layer name (grid_map's usual elevation layer is ``"elevation"``).
    where : str
        Names the message in errors (e.g. ``"topic '/elevation_map' (grid_map_msgs/msg/GridMap) message 12"``).

    Raises
    ------
    MissingTopicError
        The message has no such layer.
    BrokenMessageError
        Impossible geometry (non-positive resolution, lengths that are not whole cells,
        data of the wrong size, a tilted pose).
    """
    info = msg.info
    res = float(info.resolution)
    if not (math.isfinite(res) and res > 0):
        raise BrokenMessageError(f"{where}: resolution {res!r} is not a positive number of metres")
    sizes = []
    for name in ("length_x", "length_y"):
        length = float(getattr(info, name))
        n = round(length / res) if math.isfinite(length) else -1
        if n < 2 or abs(n * res - length) > 1e-6 * max(1.0, length):
            raise BrokenMessageError(f"{where}: {name} = {length!r} m is not a whole number (≥ 2) of {res} m cells")
        sizes.append(int(n))
    nx, ny = sizes
    layers = [str(s) for s in msg.layers]
    if layer not in layers:
        raise MissingTopicError(f"{where}: no layer {layer!r}; the map has layers {layers}")
    k = layers.index(layer)
    if len(msg.data) != len(layers):
        raise BrokenMessageError(f"{where}: {len(layers)} layer names but {len(msg.data)} data arrays")
    storage = _layer_matrix(msg, k, nx, ny, where)
    start = (int(msg.outer_start_index), int(msg.inner_start_index))
    if not (0 <= start[0] < nx and 0 <= start[1] < ny):
        raise BrokenMessageError(f"{where}: start index {start} outside the {nx} × {ny} buffer")
    heights = unwrap(storage, start)[::-1, ::-1].astype(np.float64)
    if np.isinf(heights).any():
        heights[np.isinf(heights)] = np.nan  # grid_map uses NaN for unknown; ±inf is no height either
    p = info.pose.position
    q = info.pose.orientation
    cx, cy = float(p.x), float(p.y)
    if not (math.isfinite(cx) and math.isfinite(cy)):
        raise BrokenMessageError(f"{where}: the map pose is not finite")
    roll, pitch, yaw = yaw_of_quaternion(float(q.x), float(q.y), float(q.z), float(q.w))
    if abs(roll) > _TILT_TOL or abs(pitch) > _TILT_TOL:
        raise BrokenMessageError(
            f"{where}: the map pose is tilted (roll {roll:.3g}, pitch {pitch:.3g} rad); a 2.5D map must be level"
        )
    half = ((nx - 1) * res / 2.0, (ny - 1) * res / 2.0)
    hm = HeightMap(heights, res, (cx - half[0], cy - half[1]))
    if abs(yaw) <= _ROT_TOL:
        return hm
    return _rotated(hm, (cx, cy), yaw)


def _rotated(hm: HeightMap, center: tuple[float, float], yaw: float) -> HeightMap:
    """``hm`` (built in the map's own axes around ``center``) turned by ``yaw`` about it, resampled on the frame's axes."""
    res = hm.resolution
    c, s = math.cos(yaw), math.sin(yaw)
    hx, hy = hm.size[0] / 2.0, hm.size[1] / 2.0
    ex = abs(c) * hx + abs(s) * hy
    ey = abs(s) * hx + abs(c) * hy
    nx = int(math.floor(2 * ex / res + 1e-9)) + 1
    ny = int(math.floor(2 * ey / res + 1e-9)) + 1
    ox, oy = center[0] - (nx - 1) * res / 2.0, center[1] - (ny - 1) * res / 2.0
    X = ox + np.arange(nx)[:, None] * res
    Y = oy + np.arange(ny)[None, :] * res
    # frame → map axes: rotate back by −yaw around the centre
    dx, dy = X - center[0], Y - center[1]
    mx = center[0] + c * dx + s * dy
    my = center[1] - s * dx + c * dy
    return HeightMap(hm.height_at(mx, my), res, (ox, oy))


def gridmap_arrays(
    hm: HeightMap, *, start: tuple[int, int] = (0, 0)
) -> tuple[np.ndarray, GridMapGeometry, tuple[int, int]]:
    """A HeightMap in grid_map's layout: the column-major float32 data, the geometry and the start index.

    Parameters
    ----------
    hm : HeightMap
    start : (int, int)
        Circular-buffer start index (outer, inner) to write (0, 0: no wrap), e.g. to test readers.

    Returns
    -------
    data : ndarray of float32, shape (nx · ny,)
        ``Float32MultiArray.data`` (column-major storage; NaN = unknown).
    geometry : GridMapGeometry
    size : (int, int)
        (nx, ny): ``layout.dim[0]`` is ``("column_index", ny, nx · ny)``, ``dim[1]`` ``("row_index", nx, nx)``.
    """
    nx, ny = hm.shape
    res = hm.resolution
    unwrapped = np.asarray(hm.heights)[::-1, ::-1]
    storage = np.roll(unwrapped, (int(start[0]) % nx, int(start[1]) % ny), axis=(0, 1))
    data = np.asarray(storage, dtype=np.float32).flatten(order="F")
    center = (hm.origin[0] + (nx - 1) * res / 2.0, hm.origin[1] + (ny - 1) * res / 2.0)
    return data, GridMapGeometry(res, nx * res, ny * res, center), (nx, ny)
