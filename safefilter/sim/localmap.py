"""The robot's local elevation map, as a forward-looking depth camera would build it.

Pure NumPy (no MuJoCo), so barriers and logged-data tools can use
:func:`local_heightmap` without the physics extra.

Model
-----
* **Window**: a square of ``size`` [m] at ``resolution`` [m] per cell
  (default 2.88 m at 0.008 m = 360 × 360, the real robot's map), axis-aligned
  with the world, centred on the robot and snapped to a world-fixed grid
  (cell centres at ``terrain.origin + k · resolution``), so cells do not
  shift under the robot between steps. Cell ``[i, j]`` lies at
  ``map_origin + (i, j) · resolution`` (first axis x, as in
  :class:`~safefilter.terrain.HeightMap`).
* **Heights**: the true terrain (bilinear) at the window's cells, where known.
* **Visibility** (a vectorized 2.5D approximation): a camera ``camera_height``
  above the ground (on flat ground at rest) and ``camera_forward`` ahead of
  the chassis origin, looking along the robot's heading, pitched down by
  ``camera_pitch`` plus the robot's pitch. Rays fan out over the horizontal
  field of view ``hfov``; along each ray the terrain is sampled every
  ``visibility_resolution`` up to ``max_range``, and a sample is seen when its
  elevation angle from the camera is at least that of every closer sample
  (nothing closer occludes it), it lies inside the vertical field of view
  ``vfov`` and beyond ``min_range``. The robot's roll is ignored.
* **Memory**: cells seen at earlier steps of the episode stay known (as
  elevation mapping keeps them), on a grid of ``visibility_resolution``
  (default: the terrain's own cell size, 0.02 m in the sim); a fine cell is
  known when the visibility cell it falls in was seen. Cells outside the
  terrain are never known.

Observations carry the map as ``"elevation"`` (float32 heights [m], unknown
cells 0), ``"known"`` (uint8 mask) and ``"map_origin"`` (x, y of cell [0, 0]);
:func:`local_heightmap` turns them back into a HeightMap with NaN = unknown.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from safefilter.errors import ConfigError, InputError
from safefilter.terrain.heightmap import HeightMap

__all__ = ["LocalMapConfig", "LocalMapper", "local_heightmap"]


@dataclass(frozen=True)
class LocalMapConfig:
    """Window, camera and memory of the local elevation map.

    Attributes
    ----------
    size : float
        Side of the square window [m].
    resolution : float
        Cell size of the window [m]; ``round(size / resolution)`` cells per side.
    visibility_resolution : float or None
        Cell size of the visibility computation and memory [m]; ``None`` = the terrain's.
    camera_forward, camera_height : float
        Camera position: ahead of the chassis origin [m], and above the ground with the
        robot at rest on flat ground [m].
    camera_pitch : float
        Downward tilt of the optical axis relative to the chassis [rad].
    hfov, vfov : float
        Horizontal and vertical fields of view [rad] (defaults: a RealSense D435's depth, 87° × 58°).
    min_range, max_range : float
        Depth range [m] (horizontal distance from the camera).
    memory : bool
        Keep cells seen earlier in the episode.
    """

    size: float = 2.88
    resolution: float = 0.008
    visibility_resolution: float | None = None
    camera_forward: float = 0.2
    camera_height: float = 0.3
    camera_pitch: float = 0.35
    hfov: float = math.radians(87.0)
    vfov: float = math.radians(58.0)
    min_range: float = 0.2
    max_range: float = 2.5
    memory: bool = True

    def __post_init__(self) -> None:
        for name in ("size", "resolution", "camera_height", "hfov", "vfov", "max_range"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"LocalMapConfig.{name} must be a positive number, got {value!r}")
        if self.visibility_resolution is not None and not (
            math.isfinite(self.visibility_resolution) and self.visibility_resolution > 0
        ):
            raise ConfigError(
                f"LocalMapConfig.visibility_resolution must be positive or None, got {self.visibility_resolution!r}"
            )
        if self.n_cells < 2:
            raise ConfigError(f"the local map needs at least 2 cells per side, got size/resolution = {self.n_cells}")
        if not (0 <= self.min_range < self.max_range):
            raise ConfigError(f"need 0 ≤ min_range < max_range, got {self.min_range!r}, {self.max_range!r}")
        if not (self.hfov <= 2 * math.pi and self.vfov < math.pi):
            raise ConfigError(f"fields of view out of range: hfov={self.hfov!r}, vfov={self.vfov!r}")

    @property
    def n_cells(self) -> int:
        """Cells per side of the window."""
        return int(round(self.size / self.resolution))


def local_heightmap(obs: dict, resolution: float) -> HeightMap:
    """The local map of an observation as a HeightMap (NaN where unknown).

    Parameters
    ----------
    obs : dict
        An observation of :class:`~safefilter.sim.env.TerrainEnv` (keys ``"elevation"``,
        ``"known"``, ``"map_origin"``).
    resolution : float
        The map's cell size [m] (``LocalMapConfig.resolution``, default 0.008).
    """
    try:
        elev = np.asarray(obs["elevation"], dtype=np.float64)
        known = np.asarray(obs["known"])
        origin = np.asarray(obs["map_origin"], dtype=np.float64).reshape(-1)
    except (KeyError, TypeError) as exc:
        raise InputError(f"obs must hold 'elevation', 'known' and 'map_origin': {exc}") from exc
    if elev.ndim != 2 or known.shape != elev.shape or origin.shape != (2,):
        raise InputError(
            f"elevation and known must be equal 2-D arrays and map_origin two numbers, got {elev.shape}, "
            f"{known.shape}, {origin.shape}"
        )
    return HeightMap(np.where(known.astype(bool), elev, np.nan), resolution, (float(origin[0]), float(origin[1])))


class LocalMapper:
    """One episode's local map: visibility memory over a terrain, and windows of it.

    Parameters
    ----------
    config : LocalMapConfig
    terrain : HeightMap
        The true terrain (finite heights).
    """

    def __init__(self, config: LocalMapConfig, terrain: HeightMap):
        self.config = config
        self.terrain = terrain
        c = config
        ox, oy = terrain.origin
        x0, x1, y0, y1 = terrain.extent
        n = c.n_cells
        res = c.resolution
        # ---- fine grid (window cells), padded so that windows around a robot near or a bit
        # beyond the edge never leave it
        pad = n // 2 + int(math.ceil(0.6 / res)) + 1
        kx = np.arange(-pad, int(math.floor((x1 - ox) / res + 1e-9)) + 1 + pad)
        ky = np.arange(-pad, int(math.floor((y1 - oy) / res + 1e-9)) + 1 + pad)
        self._fine_k0 = (int(kx[0]), int(ky[0]))
        fx = ox + kx * res
        fy = oy + ky * res
        inside_x = (fx >= x0 - 1e-9) & (fx <= x1 + 1e-9)
        inside_y = (fy >= y0 - 1e-9) & (fy <= y1 + 1e-9)
        heights = np.zeros((fx.size, fy.size), dtype=np.float32)
        ix, iy = np.nonzero(inside_x)[0], np.nonzero(inside_y)[0]
        sub = terrain.height_at(np.clip(fx[ix], x0, x1)[:, None], np.clip(fy[iy], y0, y1)[None, :])
        heights[ix[0] : ix[-1] + 1, iy[0] : iy[-1] + 1] = sub
        self._fine_heights = heights
        # ---- visibility / memory grid
        vres = terrain.resolution if c.visibility_resolution is None else float(c.visibility_resolution)
        self._vres = vres
        nvx = int(math.floor((x1 - x0) / vres + 1e-9)) + 1
        nvy = int(math.floor((y1 - y0) / vres + 1e-9)) + 1
        if abs(vres - terrain.resolution) <= 1e-12:
            vis_heights = np.array(terrain.heights, dtype=np.float64)
        else:
            vx = x0 + np.arange(nvx) * vres
            vy = y0 + np.arange(nvy) * vres
            vis_heights = terrain.height_at(vx[:, None], vy[None, :])
        # padded by rays' reach with -inf ("nothing there": never occludes, never seen), so
        # ray samples need no bounds checks; the memory grid has the same padding
        vpad = int(math.ceil(c.max_range / vres)) + 2
        self._vpad = vpad
        padded = np.full((nvx + 2 * vpad, nvy + 2 * vpad), -np.inf)
        padded[vpad : vpad + nvx, vpad : vpad + nvy] = vis_heights
        self._vis_heights = padded
        self._vis_heights_flat = padded.reshape(-1)
        self._seen = np.zeros(padded.shape, dtype=bool)
        self._seen_flat = self._seen.reshape(-1)  # a view
        # fine index -> padded visibility index (separable: the terrain is a rectangle);
        # fine cells off the terrain point at the corner cell [0, 0], which is never seen
        cx = np.rint((fx - x0) / vres).astype(np.intp)
        cy = np.rint((fy - y0) / vres).astype(np.intp)
        bad_x = ~inside_x | (cx < 0) | (cx >= nvx)
        bad_y = ~inside_y | (cy < 0) | (cy >= nvy)
        cx = cx + vpad
        cy = cy + vpad
        cx[bad_x] = 0
        cy[bad_y] = 0
        self._fine_to_vis = (cx, cy)
        # ---- ray fan (relative angles and ranges); rays close enough to hit every cell at max_range
        n_rays = max(2, int(math.ceil(c.hfov * c.max_range / vres)) + 1)
        angles = np.linspace(-0.5 * c.hfov, 0.5 * c.hfov, n_rays)
        self._ray_cos = np.cos(angles)
        self._ray_sin = np.sin(angles)
        steps = np.arange(1, int(math.floor(c.max_range / vres)) + 1, dtype=np.float64)
        self._steps = steps  # ranges in visibility cells
        self._inv_ranges = 1.0 / (steps * vres)
        self._too_close = steps * vres < c.min_range
        self._nv = (nvx, nvy)
        self._observed: list[tuple[float, float, float, float, float]] = []

    # ------------------------------------------------------------------ visibility
    def observe(self, camera_position, yaw: float, pitch: float = 0.0) -> int:
        """Mark what the camera at ``camera_position`` (x, y, z) [m] sees, heading ``yaw`` [rad].

        ``pitch`` [rad] is the robot's pitch (positive = nose down), added to the camera's
        downward tilt. Returns the number of ray samples that saw the terrain.
        """
        c = self.config
        cam = np.asarray(camera_position, dtype=np.float64).reshape(-1)
        if cam.shape != (3,) or not np.all(np.isfinite(cam)) or not (np.isfinite(yaw) and np.isfinite(pitch)):
            raise InputError(f"camera pose must be finite: position {camera_position!r}, yaw {yaw!r}")
        self._observed.append((float(cam[0]), float(cam[1]), float(cam[2]), float(yaw), float(pitch)))
        if not c.memory:
            self._seen[:] = False
        x0, _, y0, _ = self.terrain.extent
        cy_, sy_ = math.cos(yaw), math.sin(yaw)
        dir_x = cy_ * self._ray_cos - sy_ * self._ray_sin  # unit ray directions (n_rays,)
        dir_y = sy_ * self._ray_cos + cy_ * self._ray_sin
        fx = (cam[0] - x0) / self._vres + self._vpad
        fy = (cam[1] - y0) / self._vres + self._vpad
        nx, ny = self._vis_heights.shape
        # samples laid out (range step, ray) so the running maximum runs down axis 0
        ix = np.rint(fx + np.multiply.outer(self._steps, dir_x)).astype(np.intp)
        iy = np.rint(fy + np.multiply.outer(self._steps, dir_y)).astype(np.intp)
        np.clip(ix, 0, nx - 1, out=ix)
        np.clip(iy, 0, ny - 1, out=iy)
        flat = ix * ny + iy
        # tangent of the elevation angle from the camera (−inf off the terrain)
        s = (np.take(self._vis_heights_flat, flat) - cam[2]) * self._inv_ranges[:, None]
        closer_max = np.empty_like(s)
        closer_max[0] = -np.inf
        np.maximum.accumulate(s[:-1], axis=0, out=closer_max[1:])
        visible = s >= closer_max
        tilt = c.camera_pitch + float(pitch)  # optical axis this far below the horizon
        lo = -tilt - 0.5 * c.vfov
        hi = -tilt + 0.5 * c.vfov
        visible &= s >= (math.tan(lo) if lo > -0.5 * math.pi else -np.finfo(np.float64).max)
        if hi < 0.5 * math.pi:
            visible &= s <= math.tan(hi)
        visible[self._too_close] = False
        self._seen_flat[flat[visible]] = True
        return int(np.count_nonzero(visible))

    @property
    def observations(self) -> np.ndarray:
        """Every :meth:`observe` call so far, in order: rows (camera x, y, z [m], yaw, pitch [rad]).

        :meth:`replay` of these rows on a fresh mapper of the same terrain and config rebuilds
        the same memory exactly (drive logs store them instead of maps).
        """
        return np.array(self._observed, dtype=np.float64).reshape(-1, 5)

    def replay(self, observations) -> None:
        """Apply :meth:`observe` for each row (camera x, y, z [m], yaw, pitch [rad]) of ``observations``."""
        rows = np.asarray(observations, dtype=np.float64)
        if rows.ndim != 2 or rows.shape[1] != 5:
            raise InputError(f"observations must have shape (M, 5), got {rows.shape}")
        for x, y, z, yaw, pitch in rows:
            self.observe((x, y, z), yaw=yaw, pitch=pitch)

    @property
    def seen(self) -> np.ndarray:
        """Visibility-grid mask of the cells seen so far, shape of the terrain at ``visibility_resolution``."""
        p = self._vpad
        nvx, nvy = self._nv
        return self._seen[p : p + nvx, p : p + nvy]

    # ------------------------------------------------------------------ windows
    def _window_start(self, x: float, y: float) -> tuple[int, int]:
        """Fine-grid array index of the window's cell [0, 0] for a robot at (x, y)."""
        n = self.config.n_cells
        res = self.config.resolution
        ox, oy = self.terrain.origin
        kx = int(round((x - ox) / res)) - n // 2
        ky = int(round((y - oy) / res)) - n // 2
        fh = self._fine_heights
        ax = min(max(kx - self._fine_k0[0], 0), fh.shape[0] - n)
        ay = min(max(ky - self._fine_k0[1], 0), fh.shape[1] - n)
        return ax, ay

    def window_origin(self, x: float, y: float) -> np.ndarray:
        """World (x, y) [m] of cell [0, 0] of the window around a robot at (x, y)."""
        ax, ay = self._window_start(x, y)
        res = self.config.resolution
        ox, oy = self.terrain.origin
        return np.array([ox + (ax + self._fine_k0[0]) * res, oy + (ay + self._fine_k0[1]) * res])

    def window(self, x: float, y: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The window centred on (x, y) [m] (snapped to the grid).

        Returns
        -------
        elevation : ndarray, float32 (n, n)
            Heights [m], 0 where unknown.
        known : ndarray, uint8 (n, n)
        map_origin : ndarray, float64 (2,)
            World (x, y) of cell [0, 0] [m].
        """
        n = self.config.n_cells
        ax, ay = self._window_start(x, y)
        cx, cy = self._fine_to_vis
        known = self._seen[cx[ax : ax + n]][:, cy[ay : ay + n]].view(np.uint8)
        elev = self._fine_heights[ax : ax + n, ay : ay + n] * known  # fine heights are finite
        return elev, known, self.window_origin(x, y)
