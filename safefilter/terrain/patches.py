"""Robot-centred, yaw-aligned elevation patches (the T-CBF input).

Patch geometry
--------------
A patch is a ``rows × cols`` grid of sample points fixed to the robot (default
100 × 40 at 0.008 m, i.e. 0.8 m along the heading × 0.32 m across). In the
robot frame (x forward along the heading, y to the robot's left) the sample
``patch[r, c]`` lies at

    s_r = forward_offset + (r − (rows − 1)/2) · resolution        (along the heading)
    l_c = (c − (cols − 1)/2) · resolution                          (to the left)

so, like :class:`~safefilter.terrain.HeightMap` itself, **the first patch axis
runs along the robot's x (heading) and the second along its y (left)**:

* ``patch[0, :]`` is the **back** edge, ``patch[-1, :]`` the **front** edge;
* ``patch[:, 0]`` is the **right** edge, ``patch[:, -1]`` the **left** edge.

At yaw 0 a patch is an ordinary sub-grid of the map (no transposition, no flip).
The world point of a sample is

    X = x + cos(yaw)·s_r − sin(yaw)·l_c,    Y = y + sin(yaw)·s_r + cos(yaw)·l_c.

Forward offset
--------------
``forward_offset`` [m] is the distance from the robot's centre to the patch
centre along the heading. The default, 0.14 m, puts the default patch's
samples at s ∈ [−0.256, +0.536] m and its cells (half a cell around each
sample) at [−0.26, +0.54] m: the whole 0.523 m body (rear bumper at −0.2615 m),
both axles (±0.156 m) with their wheels, and ≈ 0.28 m of ground ahead of the
front bumper — the terrain the robot stands on plus what a 0.1 s step at full
speed drives onto. (RobotiXX's public code crops its patch ahead of the
robot; we keep the wheels in it because roll, pitch and getting stuck are
decided under them.)

Heights
-------
Patches hold heights **relative to the robot**: ``h − z_ref`` per pose, where
``z_ref`` is given (e.g. the robot's z) or defaults to the map's height under
the robot's centre (on the filled map). :func:`normalize_heights` gives the
public code's normalized form, ``clip(h − z_robot, ±0.5 m) / 0.5``.

Unknown cells
-------------
A sample is *valid* when it lies on the map and every cell with a nonzero
bilinear weight in it is known (the rule of :meth:`HeightMap.height_at`).
Values are computed on a filled copy of the map (see :meth:`HeightMap.filled`;
default: the lowest known height), so they are always finite and the torch
version never produces NaN gradients; pass ``nan_unknown=True`` to get NaN at
invalid samples instead. Off the map, lookups clamp to the border (zero
gradient there).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from safefilter.errors import ConfigError, InputError
from safefilter.terrain.heightmap import HeightMap, bilinear_coefficients

__all__ = [
    "PatchSpec",
    "Patches",
    "MapTensor",
    "patch_points",
    "extract_patches",
    "extract_patches_torch",
    "normalize_heights",
    "NORMALIZE_CLIP",
]

NORMALIZE_CLIP = 0.5
"""Clip and scale [m] of the public code's normalized patch heights."""


@dataclass(frozen=True)
class PatchSpec:
    """Size, resolution and placement of a robot-centred patch.

    Attributes
    ----------
    rows : int
        Samples along the heading (first patch axis; row 0 = back).
    cols : int
        Samples across the heading (second patch axis; column 0 = right).
    resolution : float
        Sample spacing [m].
    forward_offset : float
        Distance from the robot's centre to the patch centre along the heading [m]
        (positive = ahead).
    """

    rows: int = 100
    cols: int = 40
    resolution: float = 0.008
    forward_offset: float = 0.14

    def __post_init__(self) -> None:
        for name in ("rows", "cols"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ConfigError(f"PatchSpec.{name} must be a positive integer, got {v!r}")
        if not np.isfinite(self.resolution) or self.resolution <= 0:
            raise ConfigError(f"PatchSpec.resolution must be a positive number of metres, got {self.resolution!r}")
        if not np.isfinite(self.forward_offset):
            raise ConfigError(f"PatchSpec.forward_offset must be finite [m], got {self.forward_offset!r}")

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols)."""
        return (int(self.rows), int(self.cols))

    @property
    def length(self) -> float:
        """Span along the heading between the first and last sample [m]."""
        return (self.rows - 1) * self.resolution

    @property
    def width(self) -> float:
        """Span across the heading between the first and last sample [m]."""
        return (self.cols - 1) * self.resolution

    def along(self) -> np.ndarray:
        """Offsets s_r [m] of the rows along the heading, shape (rows,), increasing (back → front)."""
        return self.forward_offset + (np.arange(self.rows) - (self.rows - 1) / 2) * self.resolution

    def across(self) -> np.ndarray:
        """Offsets l_c [m] of the columns to the robot's left, shape (cols,), increasing (right → left)."""
        return (np.arange(self.cols) - (self.cols - 1) / 2) * self.resolution


DEFAULT_SPEC = PatchSpec()


@dataclass(frozen=True)
class Patches:
    """Extracted patches (numpy arrays or torch tensors, matching the call).

    Attributes
    ----------
    heights : array, shape (B, rows, cols) or (rows, cols)
        Heights relative to ``z_ref`` [m], or normalized (dimensionless) when
        asked; unknown samples hold the filled map's value, or NaN with
        ``nan_unknown=True``.
    valid : bool array, same shape
        True where the sample is on the map and every cell it interpolates (nonzero weight) is known.
    z_ref : array, shape (B,) or ()
        The reference height subtracted per pose [m].
    """

    heights: Any
    valid: Any
    z_ref: Any


def normalize_heights(rel, clip: float = NORMALIZE_CLIP):
    """The public code's normalized patch: ``clip(rel, −clip, clip) / clip``.

    Parameters
    ----------
    rel : numpy array or torch tensor
        Heights relative to the robot [m] (NaN stays NaN).
    clip : float
        Clip range and scale [m] (default 0.5).
    """
    if not clip > 0:
        raise ConfigError(f"clip must be positive [m], got {clip!r}")
    if _is_tensor(rel):
        return rel.clamp(-clip, clip) / clip
    return np.clip(rel, -clip, clip) / clip


def _is_tensor(x: Any) -> bool:
    try:
        import torch
    except ImportError:  # pragma: no cover - torch is a core dependency
        return False
    return isinstance(x, torch.Tensor)


def _check_poses_np(poses) -> tuple[np.ndarray, bool]:
    p = np.asarray(poses, dtype=np.float64)
    single = p.ndim == 1
    if single:
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"poses must have shape (3,) or (B, 3) as (x [m], y [m], yaw [rad]), got {np.shape(poses)}")
    if not np.all(np.isfinite(p)):
        raise InputError("poses contain NaN or inf")
    return p, single


def patch_points(poses, spec: PatchSpec = DEFAULT_SPEC) -> tuple[np.ndarray, np.ndarray]:
    """World coordinates (X, Y) [m] of every patch sample, each (B, rows, cols) (or (rows, cols) for one pose)."""
    p, single = _check_poses_np(poses)
    s = spec.along()[None, :, None]
    lat = spec.across()[None, None, :]
    c = np.cos(p[:, 2])[:, None, None]
    sn = np.sin(p[:, 2])[:, None, None]
    X = p[:, 0, None, None] + c * s - sn * lat
    Y = p[:, 1, None, None] + sn * s + c * lat
    if single:
        return X[0], Y[0]
    return X, Y


# ---------------------------------------------------------------------- numpy
class _FilledGrid:
    """Lookup tables of one map and fill rule, built once (cached on the map).

    ``coef`` (the numpy path's bilinear table) is built on first use: the torch path
    (:class:`MapTensor`, ``grid_sample``) never reads it.
    """

    __slots__ = ("heights", "known", "block_known", "all_known", "_coef")

    def __init__(self, heights: np.ndarray, known: np.ndarray, block_known: np.ndarray, all_known: bool) -> None:
        self.heights = heights  # (nx, ny) float64, finite (unknown cells filled)
        self.known = known  # (nx, ny) bool
        self.block_known = block_known  # ((nx-1)·(ny-1),) bool: all four corners of the block known
        self.all_known = all_known
        self._coef: np.ndarray | None = None

    @property
    def coef(self) -> np.ndarray:
        """((nx-1)·(ny-1), 4): bilinear a + b·fi + c·fj + d·fi·fj per cell block."""
        if self._coef is None:
            coef = bilinear_coefficients(self.heights)
            coef.flags.writeable = False
            self._coef = coef
        return self._coef


def _build_grid(hm: HeightMap, fill) -> _FilledGrid:
    H = hm.filled_view(fill)
    K = hm.known
    bk = (K[:-1, :-1] & K[1:, :-1] & K[:-1, 1:] & K[1:, 1:]).reshape(-1)
    bk.flags.writeable = False
    return _FilledGrid(H, K, bk, bool(K.all()))


def _filled_grid(hm: HeightMap, fill) -> _FilledGrid:
    """Filled heights, known mask and lookup tables of a map (cached on the immutable map)."""
    key = fill if fill is None or isinstance(fill, str) else float(fill)
    return hm.derived(("patch_grid", key), lambda: _build_grid(hm, fill))


def _locate_np(hm: HeightMap, X: np.ndarray, Y: np.ndarray):
    """Block index k (into the (nx-1)·(ny-1) tables), fractions, on-map flag."""
    nx, ny = hm.shape
    i = (X - hm.origin[0]) / hm.resolution
    j = (Y - hm.origin[1]) / hm.resolution
    inside = (i >= 0) & (i <= nx - 1) & (j >= 0) & (j <= ny - 1)
    np.clip(i, 0, nx - 1, out=i)
    np.clip(j, 0, ny - 1, out=j)
    i0 = np.minimum(i.astype(np.intp), nx - 2)  # i ≥ 0, so truncation is floor
    j0 = np.minimum(j.astype(np.intp), ny - 2)
    return i0 * (ny - 1) + j0, i0, j0, i - i0, j - j0, inside


def _bilinear_np(grid: _FilledGrid, k, fi, fj) -> np.ndarray:
    c = grid.coef[k]
    return c[..., 0] + c[..., 1] * fi + c[..., 2] * fj + c[..., 3] * (fi * fj)


def _known_np(K: np.ndarray, i0, j0, fi, fj) -> np.ndarray:
    """Every cell with a nonzero bilinear weight is known."""
    return (
        (K[i0, j0] | ((fi == 1) | (fj == 1)))
        & (K[i0 + 1, j0] | ((fi == 0) | (fj == 1)))
        & (K[i0, j0 + 1] | ((fi == 1) | (fj == 0)))
        & (K[i0 + 1, j0 + 1] | ((fi == 0) | (fj == 0)))
    )


def _valid_np(grid: _FilledGrid, k, i0, j0, fi, fj, inside) -> np.ndarray:
    if grid.all_known:
        return inside
    valid = inside & grid.block_known[k]
    # blocks with an unknown corner: known only if every corner with nonzero weight is
    redo = inside & ~valid
    if redo.any():
        valid[redo] = _known_np(grid.known, i0[redo], j0[redo], fi[redo], fj[redo])
    return valid


def extract_patches(
    heightmap: HeightMap,
    poses,
    spec: PatchSpec = DEFAULT_SPEC,
    *,
    z_ref=None,
    normalize: bool = False,
    nan_unknown: bool = False,
    fill: float | str | None = None,
) -> Patches:
    """Robot-centred patches of a height map, in numpy (batched over poses).

    Parameters
    ----------
    heightmap : HeightMap
        The terrain.
    poses : array_like, shape (B, 3) or (3,)
        Robot poses (x [m], y [m], yaw [rad]).
    spec : PatchSpec
        Patch size, resolution and forward offset (module docstring: index convention).
    z_ref : float or array_like (B,), optional
        Height subtracted per pose [m] (e.g. the robot's z); default the filled
        map's bilinear height under each robot centre.
    normalize : bool
        Return :func:`normalize_heights` of the relative heights.
    nan_unknown : bool
        Put NaN at invalid samples (default: the filled map's value).
    fill : float or {"min", "nearest"}, optional
        How unknown cells are filled before interpolation (see :meth:`HeightMap.filled`).

    Returns
    -------
    Patches
        ``heights`` and ``valid`` of shape (B, rows, cols) (or (rows, cols) for a
        single pose) and ``z_ref`` of shape (B,) (or ()).
    """
    if not isinstance(heightmap, HeightMap):
        raise InputError(f"heightmap must be a HeightMap, got {type(heightmap).__name__}")
    p, single = _check_poses_np(poses)
    grid = _filled_grid(heightmap, fill)
    X, Y = patch_points(p, spec)
    k, i0, j0, fi, fj, inside = _locate_np(heightmap, X, Y)
    vals = _bilinear_np(grid, k, fi, fj)
    valid = _valid_np(grid, k, i0, j0, fi, fj, inside)
    B = p.shape[0]
    if z_ref is None:
        ck, _, _, cfi, cfj, _ = _locate_np(heightmap, p[:, 0], p[:, 1])
        zr = _bilinear_np(grid, ck, cfi, cfj)
    else:
        zr = np.asarray(z_ref, dtype=np.float64)
        if zr.ndim > 1 or (zr.ndim == 1 and zr.shape[0] != B):
            raise InputError(f"z_ref must be a scalar or shape ({B},), got {zr.shape}")
        if not np.all(np.isfinite(zr)):
            raise InputError("z_ref contains NaN or inf")
        zr = np.broadcast_to(zr, (B,)).astype(np.float64)
    rel = vals - zr[:, None, None]
    if normalize:
        rel = normalize_heights(rel)
    if nan_unknown:
        rel = np.where(valid, rel, np.nan)
    if single:
        return Patches(rel[0], valid[0], zr[0])
    return Patches(rel, valid, zr)


# ---------------------------------------------------------------------- torch
class MapTensor:
    """A height map converted once to torch for repeated, differentiable patch extraction.

    Holds the filled heights as a (1, 1, nx, ny) tensor for
    ``torch.nn.functional.grid_sample`` and the known-cell mask as a bool
    (nx, ny) tensor. Copies for other dtypes/devices are made on first use and
    cached, so float32 and float64 calls both work without re-conversion.

    Parameters
    ----------
    heightmap : HeightMap
        The terrain.
    dtype : torch.dtype
        Dtype of the stored heights (default float32).
    device : torch.device or str, optional
    fill : float or {"min", "nearest"}, optional
        How unknown cells are filled (see :meth:`HeightMap.filled`).
    """

    def __init__(self, heightmap: HeightMap, *, dtype=None, device=None, fill: float | str | None = None) -> None:
        import torch

        if not isinstance(heightmap, HeightMap):
            raise InputError(f"heightmap must be a HeightMap, got {type(heightmap).__name__}")
        dtype = torch.float32 if dtype is None else dtype
        if not dtype.is_floating_point:
            raise InputError(f"dtype must be a floating dtype, got {dtype}")
        self.heightmap = heightmap
        self.resolution = heightmap.resolution
        self.origin = heightmap.origin
        self.shape: tuple[int, int] = heightmap.shape
        grid = _filled_grid(heightmap, fill)
        self._filled_np = grid.heights
        self.heights = (
            torch.from_numpy(np.array(grid.heights)).to(dtype=dtype, device=device).reshape(1, 1, *self.shape)
        )
        self.known = torch.from_numpy(np.array(grid.known)).to(device=device)
        self._known_np = grid.known
        self.all_known = grid.all_known
        self._block_known_np = grid.block_known
        self._cache: dict[tuple, tuple[Any, Any]] = {(dtype, self.heights.device): (self.heights, self.known)}

    @classmethod
    def from_heightmap(cls, heightmap: HeightMap, **kwargs) -> MapTensor:
        """Same as ``MapTensor(heightmap, **kwargs)``."""
        return cls(heightmap, **kwargs)

    def tensors(self, dtype, device) -> tuple[Any, Any]:
        """(heights (1, 1, nx, ny), known (nx, ny)) for a dtype and device (cached)."""
        import torch

        key = (dtype, torch.device(device))
        if key not in self._cache:
            h = torch.from_numpy(np.array(self._filled_np)).to(dtype=dtype, device=device).reshape(1, 1, *self.shape)
            self._cache[key] = (h, self.known.to(device))
        return self._cache[key]

    def _sample(self, X, Y):
        """Bilinear heights and validity at world points X, Y (same shape (N, M)); differentiable in X, Y."""
        import torch
        import torch.nn.functional as F

        H = self.tensors(X.dtype, X.device)[0]
        nx, ny = self.shape
        i = (X - self.origin[0]) / self.resolution
        j = (Y - self.origin[1]) / self.resolution
        # grid_sample, align_corners=True: -1 / +1 are the first / last cell centres;
        # grid[..., 0] indexes the last input axis (j, i.e. y), grid[..., 1] the first (i, x).
        grid = torch.stack((2.0 * j / (ny - 1) - 1.0, 2.0 * i / (nx - 1) - 1.0), dim=-1)
        out = F.grid_sample(H, grid.reshape(1, *X.shape, 2), mode="bilinear", padding_mode="border", align_corners=True)
        vals = out.reshape(X.shape)
        # validity: no gradient, many small gathers, so in NumPy (the same float ops as above, in the
        # same dtype, so every comparison decides as torch would)
        i_np = (X.detach().cpu().numpy() - self.origin[0]) / self.resolution
        j_np = (Y.detach().cpu().numpy() - self.origin[1]) / self.resolution
        valid = (i_np >= 0) & (i_np <= nx - 1) & (j_np >= 0) & (j_np <= ny - 1)
        if not self.all_known:
            ic, jc = np.clip(i_np, 0, nx - 1), np.clip(j_np, 0, ny - 1)
            i0, j0 = np.minimum(np.floor(ic), nx - 2), np.minimum(np.floor(jc), ny - 2)
            fi, fj = ic - i0, jc - j0
            a, b = i0.astype(np.intp), j0.astype(np.intp)
            inside = valid
            valid = inside & self._block_known_np[a * (ny - 1) + b]
            redo = inside & ~valid  # a corner is unknown: known only if its weight is zero
            if redo.any():
                valid[redo] = _known_np(self._known_np, a[redo], b[redo], fi[redo], fj[redo])
        return vals, torch.from_numpy(valid).to(X.device)

    def sample_patches(self, poses, along, across):
        """Bilinear heights and validity (B, rows, cols) at the patch samples of poses (B, 3), unchecked.

        The core of :func:`extract_patches_torch` for callers that have checked their inputs
        (finite poses in the dtype they want) and keep the sample offsets as tensors:
        ``along`` (1, rows, 1) and ``across`` (1, 1, cols) [m] (``spec.along()`` / ``spec.across()``).
        Differentiable in the poses.
        """
        import torch

        x, y, yaw = poses[:, 0, None, None], poses[:, 1, None, None], poses[:, 2, None, None]
        c, sn = torch.cos(yaw), torch.sin(yaw)
        X = x + c * along - sn * across  # (B, rows, cols)
        Y = y + sn * along + c * across
        B, R, C = X.shape
        vals, valid = self._sample(X.reshape(B * R, C), Y.reshape(B * R, C))
        return vals.reshape(B, R, C), valid.reshape(B, R, C)

    def height_at(self, x, y):
        """Bilinear height [m] of the filled map and validity at world points (tensors of one shape).

        Returns
        -------
        heights, valid : tensors of the input's shape; differentiable in x and y.
        """
        import torch

        x = torch.as_tensor(x)
        y = torch.as_tensor(y, dtype=x.dtype, device=x.device)
        if not x.dtype.is_floating_point:
            x = x.to(self.heights.dtype)
            y = y.to(self.heights.dtype)
        x, y = torch.broadcast_tensors(x, y)
        shape = x.shape
        vals, valid = self._sample(x.reshape(1, -1), y.reshape(1, -1))
        return vals.reshape(shape), valid.reshape(shape)

    def __repr__(self) -> str:
        return f"MapTensor(shape={self.shape}, resolution={self.resolution:g} m, dtype={self.heights.dtype})"


def extract_patches_torch(
    terrain: MapTensor | HeightMap,
    poses,
    spec: PatchSpec = DEFAULT_SPEC,
    *,
    z_ref=None,
    normalize: bool = False,
    nan_unknown: bool = False,
) -> Patches:
    """Robot-centred patches in torch via ``grid_sample``, differentiable w.r.t. the poses.

    Parameters
    ----------
    terrain : MapTensor or HeightMap
        Build a :class:`MapTensor` once and reuse it; a HeightMap is converted
        on every call.
    poses : torch.Tensor, shape (B, 3) or (3,)
        (x [m], y [m], yaw [rad]); float32 or float64. Gradients flow to x, y
        and yaw (bilinear interpolation: the gradient jumps at cell boundaries).
    spec : PatchSpec
        Patch size, resolution and forward offset.
    z_ref : float or tensor (B,), optional
        Height subtracted per pose [m]; default the filled map's height under
        each robot centre (differentiable in x, y as well).
    normalize : bool
        Return :func:`normalize_heights` of the relative heights.
    nan_unknown : bool
        NaN at invalid samples in the returned values (gradients stay finite:
        the NaN is a constant branch of ``torch.where``).

    Returns
    -------
    Patches
        Tensors: ``heights`` (B, rows, cols), ``valid`` bool (B, rows, cols),
        ``z_ref`` (B,) — without the batch axis for a single pose.
    """
    import torch

    if isinstance(terrain, HeightMap):
        terrain = MapTensor(terrain)
    if not isinstance(terrain, MapTensor):
        raise InputError(f"terrain must be a MapTensor or HeightMap, got {type(terrain).__name__}")
    if not isinstance(poses, torch.Tensor):
        poses = torch.as_tensor(np.asarray(poses, dtype=np.float64), dtype=terrain.heights.dtype)
    if not poses.dtype.is_floating_point:
        raise InputError(f"poses must be a floating tensor, got {poses.dtype}")
    single = poses.ndim == 1
    p = poses[None, :] if single else poses
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"poses must have shape (3,) or (B, 3) as (x, y, yaw), got {tuple(poses.shape)}")
    if not bool(torch.isfinite(p).all()):
        raise InputError("poses contain NaN or inf")
    dt, dev = p.dtype, p.device
    s = torch.as_tensor(spec.along(), dtype=dt, device=dev)[None, :, None]
    lat = torch.as_tensor(spec.across(), dtype=dt, device=dev)[None, None, :]
    vals, valid = terrain.sample_patches(p, s, lat)
    B = p.shape[0]
    if z_ref is None:
        zr, _ = terrain._sample(p[None, :, 0], p[None, :, 1])
        zr = zr.reshape(B)
    else:
        zr = torch.as_tensor(z_ref, dtype=dt, device=dev)
        if zr.ndim > 1 or (zr.ndim == 1 and zr.shape[0] != B):
            raise InputError(f"z_ref must be a scalar or shape ({B},), got {tuple(zr.shape)}")
        if not bool(torch.isfinite(zr).all()):
            raise InputError("z_ref contains NaN or inf")
        zr = zr.expand(B)
    rel = vals - zr[:, None, None]
    if normalize:
        rel = normalize_heights(rel)
    if nan_unknown:
        rel = torch.where(valid, rel, torch.full_like(rel, float("nan")).detach())
    if single:
        return Patches(rel[0], valid[0], zr[0])
    return Patches(rel, valid, zr)
