"""NumPy twins of the torch geometry around the T-CBF network, for the torch-free ONNX barrier.

:class:`~safefilter.barriers.tcbf.onnx_barrier.OnnxTCBFBarrier` runs the exported
networks on onnxruntime; the map crop, the patches at poses (and their derivative in
the pose) and the input guard's statistics are here (the kinodynamic step is in
:mod:`~safefilter.barriers.tcbf.onnx_kinematics`), in NumPy, computed in float32 with the
operations of the torch code they mirror, in the same order, so that the two barriers see
the same numbers:

==============================  ===================================================================
here                            torch original
==============================  ===================================================================
:func:`reachable_crop`          (shared: ``TCBFBarrier`` calls it too)
:class:`MapGrid`                :class:`~safefilter.terrain.MapTensor` (``grid_sample``, bilinear,
                                border padding, ``align_corners=True``; the validity rule) and
                                :class:`~safefilter.dynamics.HeightField` (the coefficient table)
:func:`patches_at`              :func:`~safefilter.terrain.extract_patches_torch` (``nan_unknown``)
:func:`patches_dot`             the same and the tangents autograd gives through ``grid_sample``
:func:`guard_flags`             :meth:`PatchGuard.flags` (impulse, plateau, tilt, height)
==============================  ===================================================================

Bitwise equality is not promised (``cos``, ``sin`` and ``atan`` of NumPy and torch may differ in the
last bit); the agreement is measured in ``tests/barriers/tcbf/test_onnx_export.py`` and
``docs/deploy.md``. Nothing here imports torch.
"""

from __future__ import annotations

import math
from functools import cached_property, lru_cache
from typing import Any

import numpy as np

from safefilter.robot import V4W
from safefilter.terrain.heightmap import HeightMap, bilinear_coefficients
from safefilter.terrain.patches import PatchSpec

__all__ = [
    "F32",
    "reachable_crop",
    "MapGrid",
    "patches_at",
    "patches_dot",
    "guard_flags",
]

F32 = np.float32

FEW_POINTS = 64
"""Wheel lookups of at most this many points read their cells' coefficients alone (no table)."""


def reachable_crop(hm: HeightMap, x: float, y: float, half: float | None) -> tuple[HeightMap, float | None]:
    """The square of half-side ``half`` [m] around (x, y) cut from ``hm`` (all of it for None) and the
    lowest known height of the whole map (the fill that keeps the crop's lookups identical). NumPy only:
    :class:`~safefilter.barriers.tcbf.TCBFBarrier` crops with it too."""
    fill = hm.derived(("lowest_known",), lambda: _lowest_known(hm))
    if half is None:
        return hm, fill
    nx, ny = hm.shape
    res = hm.resolution
    i0 = min(max(int(math.floor((x - half - hm.origin[0]) / res)), 0), nx - 2)
    j0 = min(max(int(math.floor((y - half - hm.origin[1]) / res)), 0), ny - 2)
    i1 = max(min(int(math.ceil((x + half - hm.origin[0]) / res)) + 1, nx), i0 + 2)
    j1 = max(min(int(math.ceil((y + half - hm.origin[1]) / res)) + 1, ny), j0 + 2)
    if (i0, j0, i1, j1) == (0, 0, nx, ny):
        return hm, fill
    crop = HeightMap(hm.heights[i0:i1, j0:j1], res, (hm.origin[0] + i0 * res, hm.origin[1] + j0 * res))
    return crop, fill


def _lowest_known(hm: HeightMap) -> float | None:
    """The lowest known height of a map [m] (None when no cell is known)."""
    h = hm.heights
    if np.isnan(h).all():
        return None
    return float(np.nanmin(h))


class MapGrid:
    """A (cropped) map as float32 tables for patch sampling and wheel-contact lookups.

    Parameters
    ----------
    hm : HeightMap
        The terrain (NaN = unknown).
    fill : float, optional
        Height [m] of unknown cells before interpolation (default: the map's lowest known height).
    """

    def __init__(self, hm: HeightMap, fill: float | None = None) -> None:
        self.shape: tuple[int, int] = hm.shape
        self.resolution = float(hm.resolution)
        self.origin = (float(hm.origin[0]), float(hm.origin[1]))
        self._filled = hm.filled_view(fill)  # float64, unknown cells filled
        known = hm.known
        self.known = known
        self.all_known = bool(known.all())

    # the tables, each built on first use (patch sampling reads heights and block_known, wheel
    # contacts read coef: a crop used for one of the two never builds the other's)
    @cached_property
    def heights(self) -> np.ndarray:
        """Filled heights (nx, ny) float32: what :class:`~safefilter.terrain.MapTensor` holds."""
        return self._filled.astype(F32)

    @cached_property
    def block_known(self) -> np.ndarray:
        """Per cell block (flat, (nx − 1)·(ny − 1)): all four corners known."""
        k = self.known
        return (k[:-1, :-1] & k[1:, :-1] & k[:-1, 1:] & k[1:, 1:]).reshape(-1)

    @cached_property
    def coef(self) -> np.ndarray:
        """HeightField's bilinear table (flat cells, 4) float32: built in float64, then cast."""
        return bilinear_coefficients(self._filled).astype(F32)

    # -------------------------------------------------------------- patch sampling (MapTensor)
    def sample(self, X: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bilinear heights (float32) and validity at world points ``X``, ``Y`` (float32, one shape)."""
        vals, valid, _, _ = self._sample(X, Y, slopes=False)
        return vals, valid

    def sample_slopes(self, X: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`sample` and ∂height/∂X, ∂height/∂Y [m/m] as torch's ``grid_sample`` backward gives
        them (zero where a coordinate is clamped to, or lies on, the map's border)."""
        vals, valid, d_dx, d_dy = self._sample(X, Y, slopes=True)
        assert d_dx is not None and d_dy is not None
        return vals, valid, d_dx, d_dy

    def _sample(
        self, X: np.ndarray, Y: np.ndarray, *, slopes: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
        nx, ny = self.shape
        i = (X - F32(self.origin[0])) / F32(self.resolution)
        j = (Y - F32(self.origin[1])) / F32(self.resolution)
        # grid_sample(align_corners=True, padding_mode="border") of the normalized coordinates
        gx = F32(2.0) * j / F32(ny - 1) - F32(1.0)
        gy = F32(2.0) * i / F32(nx - 1) - F32(1.0)
        x = np.clip((gx + F32(1.0)) * F32((ny - 1) / 2.0), F32(0.0), F32(ny - 1))
        y = np.clip((gy + F32(1.0)) * F32((nx - 1) / 2.0), F32(0.0), F32(nx - 1))
        xw, yn = np.floor(x), np.floor(y)
        w = x - xw
        e = F32(1.0) - w
        n = y - yn
        s = F32(1.0) - n
        jw, in_ = xw.astype(np.intp), yn.astype(np.intp)
        je, is_ = np.minimum(jw + 1, ny - 1), np.minimum(in_ + 1, nx - 1)
        H = self.heights
        # corners beyond the last cell have zero weight (grid_sample masks them)
        east = (jw + 1 <= ny - 1).astype(F32)
        south = (in_ + 1 <= nx - 1).astype(F32)
        vals = (
            (s * e) * H[in_, jw]
            + (s * w * east) * H[in_, je]
            + (n * e * south) * H[is_, jw]
            + (n * w * east * south) * H[is_, je]
        )
        inside = (i >= 0) & (i <= nx - 1) & (j >= 0) & (j <= ny - 1)
        d_di = d_dj = None
        if slopes:
            ux = (gx + F32(1.0)) * F32((ny - 1) / 2.0)
            uy = (gy + F32(1.0)) * F32((nx - 1) / 2.0)
            nw, ne = H[in_, jw], H[in_, je] * east
            sw, se = H[is_, jw] * south, H[is_, je] * east * south
            inv = F32(1.0 / self.resolution)
            d_dj = ((ne - nw) * s + (se - sw) * n) * ((ux > 0) & (ux < ny - 1)) * inv
            d_di = ((sw - nw) * e + (se - ne) * w) * ((uy > 0) & (uy < nx - 1)) * inv
        if self.all_known:
            return vals, inside, d_di, d_dj
        ic, jc = np.clip(i, F32(0.0), F32(nx - 1)), np.clip(j, F32(0.0), F32(ny - 1))
        i0 = np.minimum(np.floor(ic), F32(nx - 2))
        j0 = np.minimum(np.floor(jc), F32(ny - 2))
        fi, fj = ic - i0, jc - j0
        a, b = i0.astype(np.intp), j0.astype(np.intp)
        valid = inside & self.block_known[a * (ny - 1) + b]
        redo = inside & ~valid  # a corner is unknown: known only if its weight is zero
        if redo.any():
            a, b, u, v = a[redo], b[redo], fi[redo], fj[redo]
            K = self.known
            valid[redo] = (
                (K[a, b] | (u == 1) | (v == 1))
                & (K[a + 1, b] | (u == 0) | (v == 1))
                & (K[a, b + 1] | (u == 1) | (v == 0))
                & (K[a + 1, b + 1] | (u == 0) | (v == 0))
            )
        return vals, valid, d_di, d_dj

    # -------------------------------------------------------------- wheel contacts (HeightField)
    def height_xy(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Bilinear height (float32) of the filled map at world points (x, y), clamped to the border."""
        return self.height_xy_slopes(x, y)[0]

    def height_xy_slopes(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`height_xy` and its ∂/∂x, ∂/∂y [m/m] (torch's clamp passes the gradient at the border)."""
        nx, ny = self.shape
        scale = F32(1.0 / self.resolution)
        ri, rj = (x - F32(self.origin[0])) * scale, (y - F32(self.origin[1])) * scale
        i = np.clip(ri, F32(0.0), F32(nx - 1))
        j = np.clip(rj, F32(0.0), F32(ny - 1))
        i0 = np.minimum(np.floor(i), F32(nx - 2))
        j0 = np.minimum(np.floor(j), F32(ny - 2))
        a, b = i0.astype(np.intp), j0.astype(np.intp)
        if "coef" not in self.__dict__ and a.size <= FEW_POINTS:  # a few wheels: their cells' rows alone
            c = bilinear_coefficients(self._filled, a, b).astype(F32)
        else:
            c = self.coef[a * (ny - 1) + b]
        fi, fj = i - i0, j - j0
        z = c[..., 0] + fi * c[..., 1] + fj * (c[..., 2] + fi * c[..., 3])
        dzx = (c[..., 1] + fj * c[..., 3]) * ((ri >= 0) & (ri <= nx - 1)) * scale
        dzy = (c[..., 2] + fi * c[..., 3]) * ((rj >= 0) & (rj <= ny - 1)) * scale
        return z, dzx, dzy


def _sample_points(poses: np.ndarray, spec: PatchSpec) -> tuple[np.ndarray, ...]:
    """World points X, Y (B, rows, cols) of the patch samples at poses (B, 3), float32, with what their
    tangents need: cos and sin of the yaws (B, 1, 1) and the offsets along (1, rows, 1) and across (1, 1, cols)."""
    p = np.asarray(poses, dtype=F32)
    s = spec.along().astype(F32)[None, :, None]
    lat = spec.across().astype(F32)[None, None, :]
    x, y, yaw = p[:, 0, None, None], p[:, 1, None, None], p[:, 2, None, None]
    c, sn = np.cos(yaw), np.sin(yaw)
    return x + c * s - sn * lat, y + sn * s + c * lat, c, sn, s, lat


def patches_at(grid: MapGrid, poses: np.ndarray, spec: PatchSpec, z_ref: np.ndarray) -> np.ndarray:
    """Patches (B, rows, cols) float32 at poses (B, 3) = (x, y, yaw), heights minus ``z_ref`` (B,) [m],
    NaN where a sample is not valid (off the map or interpolating an unknown cell)."""
    X, Y = _sample_points(poses, spec)[:2]
    vals, valid = grid.sample(X, Y)
    rel = vals - np.asarray(z_ref, dtype=F32)[:, None, None]
    return np.where(valid, rel, F32(np.nan))


def patches_dot(
    grid: MapGrid, poses: np.ndarray, spec: PatchSpec, z_ref: np.ndarray, poses_dot: np.ndarray, z_ref_dot: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`patches_at` and the patches' tangents (B, K, rows, cols) for pose tangents ``poses_dot``
    (B, K, 3) of (x, y, yaw) and ``z_ref_dot`` (B, K); 0 at invalid samples (their NaN is a constant)."""
    X, Y, c, sn, s, lat = _sample_points(poses, spec)
    vals, valid, d_dx, d_dy = grid.sample_slopes(X, Y)
    rel = np.where(valid, vals - np.asarray(z_ref, dtype=F32)[:, None, None], F32(np.nan))
    t = np.asarray(poses_dot, dtype=F32)[:, :, :, None, None]  # (B, K, 3, 1, 1)
    dX = t[:, :, 0] + (-sn * s - c * lat)[:, None] * t[:, :, 2]
    dY = t[:, :, 1] + (c * s - sn * lat)[:, None] * t[:, :, 2]
    dot = d_dx[:, None] * dX + d_dy[:, None] * dY - np.asarray(z_ref_dot, dtype=F32)[:, :, None, None]
    return rel, np.where(valid[:, None], dot, F32(0.0))


# ---------------------------------------------------------------------- the input guard
# guard.py's statistics with the same float32 arithmetic (shares: int counts divided in float32), written
# for batch 1 (the barrier's case): every 8-neighbour max/min as 3-wide maxima of rows, the plateau once
# for both of its checks, counts without an axis for one patch, the lower median by partition.


def _count_rows(a: np.ndarray) -> np.ndarray:
    """(B,) int64: True cells per patch of a (B, ...) bool array."""
    if a.shape[0] == 1:
        return np.array([np.count_nonzero(a)], dtype=np.int64)
    return np.count_nonzero(a.reshape(a.shape[0], -1), axis=1).astype(np.int64)


def _impulse_share(P: np.ndarray, tol: float, known: np.ndarray, n_known: np.ndarray) -> np.ndarray:
    B, R, C = P.shape
    hi = np.full((B, R + 2, C + 2), -np.inf, dtype=P.dtype)
    lo = np.full((B, R + 2, C + 2), np.inf, dtype=P.dtype)
    np.copyto(hi[:, 1:-1, 1:-1], P, where=known)
    np.copyto(lo[:, 1:-1, 1:-1], P, where=known)
    # the 8 neighbours: the rows above and below (3 wide) and the left and right cells
    h3 = np.maximum(np.maximum(hi[:, :, :-2], hi[:, :, 1:-1]), hi[:, :, 2:])
    l3 = np.minimum(np.minimum(lo[:, :, :-2], lo[:, :, 1:-1]), lo[:, :, 2:])
    nb_max = np.maximum(np.maximum(h3[:, :-2], h3[:, 2:]), np.maximum(hi[:, 1:-1, :-2], hi[:, 1:-1, 2:]))
    nb_min = np.minimum(np.minimum(l3[:, :-2], l3[:, 2:]), np.minimum(lo[:, 1:-1, :-2], lo[:, 1:-1, 2:]))
    spike = ((P - nb_max > F32(tol)) | (nb_min - P > F32(tol))) & known
    return _count_rows(spike).astype(F32) / np.maximum(n_known, 1).astype(F32)


def _top_plateau(
    P: np.ndarray, known: np.ndarray, n_known: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """guard.py's ``_top_plateau``: plateau mask (B, R, C), top (B,), use (B,), plateau share (B,)."""
    B = P.shape[0]
    top = np.where(known, P, -np.inf).reshape(B, -1).max(1)
    med = np.full(B, np.nan, dtype=P.dtype)  # torch's nanmedian: the lower of the two middle values
    for i in range(B):
        k = int(n_known[i])
        if k:
            med[i] = np.partition(P[i][known[i]], (k - 1) // 2)[(k - 1) // 2]
    plateau = (P >= (top - F32(1e-4))[:, None, None]) & known
    at_top = _count_rows(plateau).astype(F32) / np.maximum(n_known, 1).astype(F32)
    use = np.isfinite(top) & (top - med > F32(0.01))
    return plateau, top, use, at_top


_EDGES = (  # (this cell, its 4-neighbour): below, above, right, left (as in guard.py)
    ((slice(None), slice(None, -1), slice(None)), (slice(None), slice(1, None), slice(None))),
    ((slice(None), slice(1, None), slice(None)), (slice(None), slice(None, -1), slice(None))),
    ((slice(None), slice(None), slice(None, -1)), (slice(None), slice(None), slice(1, None))),
    ((slice(None), slice(None), slice(1, None)), (slice(None), slice(None), slice(None, -1))),
)


def _clipped_share(
    P: np.ndarray, edge_tol: float, known: np.ndarray, plateau: np.ndarray, top: np.ndarray, at_top: np.ndarray
) -> np.ndarray:
    B = P.shape[0]
    edges = np.zeros(B, dtype=np.int64)
    steep = np.zeros(B, dtype=np.int64)
    off = ~plateau & known  # known cells off the plateau
    low = top[:, None, None] - P > F32(edge_tol)  # more than edge_tol below the top
    for a, b in _EDGES:
        pair = plateau[a] & off[b]
        edges += _count_rows(pair)
        steep += _count_rows(pair & low[b])
    return at_top * (steep.astype(F32) / np.maximum(edges, 1).astype(F32))


@lru_cache(maxsize=8)
def _footprint_design(spec: PatchSpec) -> tuple[slice, slice, np.ndarray]:
    """Rows and columns of the cells under the robot and their design matrix (cells, 3) of (1, s, l) [m]
    (read-only; guard.py's ``_footprint``)."""
    s, lat = spec.along(), spec.across()
    rows = np.flatnonzero(np.abs(s) <= 0.5 * V4W.wheelbase)
    cols = np.flatnonzero(np.abs(lat) <= 0.5 * V4W.track)
    rs, cs = slice(int(rows[0]), int(rows[-1]) + 1), slice(int(cols[0]), int(cols[-1]) + 1)
    S, L = np.meshgrid(s[rs], lat[cs], indexing="ij")
    X = np.stack([np.ones(S.size), S.ravel(), L.ravel()], axis=1).astype(F32)
    X.flags.writeable = False
    return rs, cs, X


def _footprint(P: np.ndarray, attitude: np.ndarray, spec: PatchSpec) -> tuple[np.ndarray, np.ndarray]:
    rs, cs, X = _footprint_design(spec)
    B = P.shape[0]
    Z = P[:, rs, cs].reshape(B, -1)
    w = (~np.isnan(Z)).astype(F32)
    z = np.nan_to_num(Z)
    wX = w[:, :, None] * X
    XtX = np.swapaxes(wX, 1, 2) @ X + F32(1e-9) * np.eye(3, dtype=F32)
    coef = np.linalg.solve(XtX, np.swapaxes(wX, 1, 2) @ z[:, :, None])[..., 0]
    n = w.sum(1)
    enough = n >= F32(0.5 * X.shape[0])
    height = np.where(enough, (w * z).sum(1) / np.maximum(n, F32(1.0)), F32(np.nan))
    pitch_map = np.arctan(-coef[:, 1])
    roll_map = np.arctan(coef[:, 2] * np.cos(pitch_map))
    att = np.asarray(attitude, dtype=F32).reshape(B, 2)
    tilt = np.maximum(np.abs(att[:, 1] - pitch_map), np.abs(att[:, 0] - roll_map))
    return np.where(enough, tilt, F32(0.0)), height


def guard_flags(
    limits: dict[str, Any], patches: np.ndarray, attitude: np.ndarray | None, spec: PatchSpec, *, at_pose: bool
) -> np.ndarray:
    """(B,) bool: the float32 patches break a limit of a guard (the fields of a
    :class:`~safefilter.barriers.tcbf.guard.PatchGuard`, read from its JSON). ``at_pose=False``
    (predicted poses) checks impulse, plateau and clipped only (clipped where ``max_clipped`` is
    given and not None; ``clip_edge_tol`` defaults to 3 mm); at the pose, ``attitude`` (B, 2)
    (roll, pitch) [rad] is the measured attitude."""
    P = np.asarray(patches, dtype=F32)
    with np.errstate(invalid="ignore"):
        known = P == P
        n_known = _count_rows(known)
        flags = _impulse_share(P, limits["impulse_tol"], known, n_known) > F32(limits["max_impulse"])
        plateau, top, use, at_top = _top_plateau(P, known, n_known)
        flags |= np.where(use, at_top, F32(0.0)) > F32(limits["max_plateau"])
        if limits.get("max_clipped") is not None:
            clipped = _clipped_share(P, limits.get("clip_edge_tol", 0.003), known, plateau, top, at_top)
            flags |= np.where(use, clipped, F32(0.0)) > F32(limits["max_clipped"])
    if at_pose:
        assert attitude is not None
        tilt, h = _footprint(P, attitude, spec)
        with np.errstate(invalid="ignore"):
            far = ~np.isnan(h) & (np.abs(h - F32(limits["height_center"])) > F32(limits["max_height"]))
        flags = flags | (tilt > F32(limits["max_tilt"])) | far
    return flags
