"""An input guard for the T-CBF: patches no training terrain looks like are called unsafe.

The network was trained on simulated terrain; a glitching depth sensor or a bad map
gives it inputs it has never seen, and it may call them safe (speckle on level
ground: h = +0.17 for the shipped v2 model). :class:`PatchGuard` checks four
statistics of a patch (relative heights, NaN = unknown, the layout of
:class:`~safefilter.terrain.patches.PatchSpec`) against limits calibrated on the
training patches, and a :class:`~safefilter.barriers.tcbf.TCBFBarrier` given a guard
returns ``min(h, −unsafe_value)`` for a flagged patch:

``impulse``  share of known cells higher than each of their known 8 neighbours, or lower
             than each, by more than ``impulse_tol`` [m]: cell-level spikes. Steps,
             ledges and rock flanks always have a neighbour at a similar height, so
             real terrain (sampled at 8 mm) gives almost none.
``plateau``  share of known cells within 0.1 mm of the patch's highest known cell, when
             that cell is more than 1 cm above the patch's median: clipped, saturated
             readings that flatten obstacles (a flat floor is its own median: 0).
``clipped``  the ``plateau`` share times the share of the plateau's edge that falls steeply: of the
             pairs (plateau cell, known 4-neighbour off the plateau), those where the neighbour
             lies more than ``clip_edge_tol`` [m] (3 mm, a slope of about 20° at 8 mm) below the
             top. A sensor that clips heights cuts an obstacle's flank: a flat top whose edge
             drops at once. The large flat tops of the training patches (ground a centimetre
             or so above the patch's median, blended into its surroundings) fall away by less
             than that, so this limit can sit far below ``plateau``'s (for the shipped guard
             see ``benchmarks/results/sensor_faults/results.md``). A flat-topped slab or box
             higher than everything else in the patch looks the same and is flagged too.
``tilt``     [rad] the larger of |pitch − pitch_map| and |roll − roll_map|, where
             (roll_map, pitch_map) come from the plane fitted to the known cells
             under the robot's footprint (the same plane the kinodynamic model
             stands the robot on) and (roll, pitch) is the robot's measured attitude:
             a tilted sensor mount or a wrong map. Checked at the current pose only
             (``h_now``, with the IMU's attitude); a flag there marks the whole
             observation, so every ``h_next`` is unsafe too. At predicted poses the
             attitude comes from the same map and cannot disagree with it.
``height``   [m] |mean height of the footprint cells − its usual value|: the map is
             higher or lower than the robot stands (also at the current pose only).

Two more checks need no patch, only what the observation says about itself (both optional):

``max_map_age``   [s] an observation whose map is older than that
                  (:attr:`TerrainObservation.map_age`) is flagged whole. A stale map looks
                  like real terrain, so its age is the only way to tell.
``max_pose_jump`` [m] an observation whose pose jumped by more than that at this step
                  (:attr:`TerrainObservation.pose_jump`: a relocalization beyond what
                  odometry predicted) is flagged whole. A map placed by a jumping pose
                  lies shifted under the robot, and a shifted patch looks like real
                  terrain somewhere else: the jump is the only way to tell.

:meth:`PatchGuard.rejects` applies both to one observation.

A guard without ``max_clipped`` (``None``, e.g. a guard file written before the check existed)
does not check ``clipped``.

Limits are quantiles of the statistics over training patches (:meth:`PatchGuard.fit`),
so about 1 − quantile of clean training patches are flagged per statistic; report the
false-alarm rate on held-out clean patches beside any result (the benchmark
``benchmarks/sensor_faults.py`` does). A stale map (one that stopped updating) looks
like real terrain and is not detected from its content: ``max_map_age`` catches it when the
observation carries the map's age.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from safefilter.errors import ConfigError, FileFormatError
from safefilter.robot import V4W
from safefilter.terrain.patches import PatchSpec

__all__ = [
    "PatchGuard",
    "patch_statistics",
    "impulse_share",
    "plateau_share",
    "clipped_share",
    "footprint_statistics",
    "GUARD_STATISTICS",
]

GUARD_STATISTICS = ("impulse", "plateau", "clipped", "tilt", "height")
"""The statistics a guard checks, in the order of :func:`patch_statistics`."""

_FORMAT = "safefilter.tcbf_guard"


def _footprint(spec: PatchSpec, dtype: torch.dtype) -> tuple[slice, slice, torch.Tensor]:
    """Rows and columns of the cells under the robot (wheelbase × track) and their design matrix
    (cells, 3) of (1, s, l) [m]."""
    s, lat = spec.along(), spec.across()
    rows = np.flatnonzero(np.abs(s) <= 0.5 * V4W.wheelbase)
    cols = np.flatnonzero(np.abs(lat) <= 0.5 * V4W.track)
    rs, cs = slice(int(rows[0]), int(rows[-1]) + 1), slice(int(cols[0]), int(cols[-1]) + 1)
    S, L = np.meshgrid(s[rs], lat[cs], indexing="ij")
    X = np.stack([np.ones(S.size), S.ravel(), L.ravel()], axis=1)
    return rs, cs, torch.as_tensor(X, dtype=dtype)


def impulse_share(patches: torch.Tensor, impulse_tol: float = 0.03) -> torch.Tensor:
    """(B,) share of known cells above each of their known 8 neighbours, or below each, by more than
    ``impulse_tol`` [m] (module docstring)."""
    P = patches
    known = ~torch.isnan(P)
    lo = F.pad(torch.where(known, P, torch.full_like(P, math.inf))[:, None], (1, 1, 1, 1), value=math.inf)[:, 0]
    hi = F.pad(torch.where(known, P, torch.full_like(P, -math.inf))[:, None], (1, 1, 1, 1), value=-math.inf)[:, 0]
    R, C = P.shape[1:]
    nb_max = nb_min = None
    for dr in (0, 1, 2):
        for dc in (0, 1, 2):
            if (dr, dc) == (1, 1):
                continue
            a, b = hi[:, dr : dr + R, dc : dc + C], lo[:, dr : dr + R, dc : dc + C]
            nb_max = a if nb_max is None else torch.maximum(nb_max, a)
            nb_min = b if nb_min is None else torch.minimum(nb_min, b)
    assert nb_max is not None and nb_min is not None
    spike = ((P - nb_max > impulse_tol) | (nb_min - P > impulse_tol)) & known
    return spike.flatten(1).sum(1) / known.flatten(1).sum(1).clamp(min=1)


def _top_plateau(P: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The known cells within 0.1 mm of the highest known one (B, rows, cols), the highest known
    height (B,), whether it lies more than 1 cm above the median of the known cells (B,), and the
    share of the known cells on the plateau (B,)."""
    known = ~torch.isnan(P)
    top = torch.where(known, P, torch.full_like(P, -math.inf)).flatten(1).amax(1)
    med = torch.nanmedian(P.flatten(1), dim=1).values
    plateau = (P >= (top - 1e-4)[:, None, None]) & known
    at_top = plateau.flatten(1).sum(1) / known.flatten(1).sum(1).clamp(min=1)
    return plateau, top, torch.isfinite(top) & (top - med > 0.01), at_top


def plateau_share(patches: torch.Tensor) -> torch.Tensor:
    """(B,) share of known cells within 0.1 mm of the highest known one, when it lies more than 1 cm
    above the median of the known cells (else 0; module docstring)."""
    _, _, use, at_top = _top_plateau(patches)
    return torch.where(use, at_top, torch.zeros_like(at_top))


_EDGES = (  # (this cell, its 4-neighbour): below, above, right, left
    ((slice(None), slice(None, -1), slice(None)), (slice(None), slice(1, None), slice(None))),
    ((slice(None), slice(1, None), slice(None)), (slice(None), slice(None, -1), slice(None))),
    ((slice(None), slice(None), slice(None, -1)), (slice(None), slice(None), slice(1, None))),
    ((slice(None), slice(None), slice(1, None)), (slice(None), slice(None), slice(None, -1))),
)


def clipped_share(patches: torch.Tensor, edge_tol: float = 0.003) -> torch.Tensor:
    """(B,) :func:`plateau_share` times the share of the plateau's edge pairs (plateau cell, known
    4-neighbour off it) whose neighbour lies more than ``edge_tol`` [m] below the top (module
    docstring; 0 for a plateau without an edge)."""
    P = patches
    plateau, top, use, at_top = _top_plateau(P)
    known = ~torch.isnan(P)
    edges = steep = torch.zeros(P.shape[0], dtype=torch.int64)
    for a, b in _EDGES:
        pair = plateau[a] & ~plateau[b] & known[b]
        edges = edges + pair.flatten(1).sum(1)
        steep = steep + (pair & (top[:, None, None] - P[b] > edge_tol)).flatten(1).sum(1)
    share = at_top * (steep / edges.clamp(min=1))
    return torch.where(use, share, torch.zeros_like(share))


def footprint_statistics(
    patches: torch.Tensor, attitude: torch.Tensor | np.ndarray | None, spec: PatchSpec = PatchSpec()
) -> tuple[torch.Tensor, torch.Tensor]:
    """(tilt, height), each (B,): the footprint plane vs the attitude [rad] (0 without an attitude or
    with under half the footprint known) and the footprint's mean relative height [m] (NaN then)."""
    P = patches
    B = P.shape[0]
    rs, cs, X = _footprint(spec, P.dtype)
    Z = P[:, rs, cs].reshape(B, -1)
    w = (~torch.isnan(Z)).to(P.dtype)
    z = torch.nan_to_num(Z)
    wX = w[:, :, None] * X  # (B, N, 3)
    XtX = wX.transpose(1, 2) @ X + 1e-9 * torch.eye(3, dtype=P.dtype)
    coef = torch.linalg.solve(XtX, (wX.transpose(1, 2) @ z[:, :, None]))[..., 0]
    n = w.sum(1)
    enough = n >= 0.5 * X.shape[0]
    mean_h = (w * z).sum(1) / n.clamp(min=1)
    height = torch.where(enough, mean_h, torch.full_like(mean_h, math.nan))
    if attitude is None:
        return torch.zeros(B, dtype=P.dtype), height
    pitch_map = torch.atan(-coef[:, 1])
    roll_map = torch.atan(coef[:, 2] * torch.cos(pitch_map))
    att = torch.as_tensor(attitude, dtype=P.dtype).reshape(B, 2)
    tilt = torch.maximum((att[:, 1] - pitch_map).abs(), (att[:, 0] - roll_map).abs())
    return torch.where(enough, tilt, torch.zeros_like(tilt)), height


def patch_statistics(
    patches: torch.Tensor | np.ndarray,
    attitude: torch.Tensor | np.ndarray | None = None,
    spec: PatchSpec = PatchSpec(),
    *,
    impulse_tol: float = 0.03,
    clip_edge_tol: float = 0.003,
) -> dict[str, torch.Tensor]:
    """The guard's statistics of B patches (module docstring), each a (B,) tensor.

    Parameters
    ----------
    patches : (B, rows, cols) heights relative to the robot [m], NaN = unknown
    attitude : (B, 2) measured (roll, pitch) [rad], optional
        Without it ``tilt`` is 0 (not checked).
    spec : PatchSpec
    impulse_tol : float
        [m] Height above or below every neighbour that makes a cell an impulse.
    clip_edge_tol : float
        [m] Drop from the top to a neighbour that makes a plateau's edge steep (``clipped``).
    """
    P = torch.as_tensor(patches)
    if not P.dtype.is_floating_point:
        P = P.to(torch.float64)
    P = P.detach()
    tilt, height = footprint_statistics(P, attitude, spec)
    return {
        "impulse": impulse_share(P, impulse_tol),
        "plateau": plateau_share(P),
        "clipped": clipped_share(P, clip_edge_tol),
        "tilt": tilt,
        "height": height,
    }


@dataclass(frozen=True)
class PatchGuard:
    """Limits on a patch's statistics (module docstring); a flagged patch is unsafe.

    Attributes
    ----------
    max_impulse, max_plateau : float
        Largest shares of impulse cells and top-plateau cells of a clean patch.
    max_tilt : float
        [rad] Largest footprint-plane vs attitude disagreement.
    height_center, max_height : float
        [m] The usual mean footprint height relative to the robot and the largest
        distance from it.
    impulse_tol : float
        [m] See :func:`patch_statistics`.
    max_clipped : float or None
        Largest ``clipped`` statistic of a clean patch; None: not checked (guard files written
        before the check existed load so).
    clip_edge_tol : float
        [m] See :func:`patch_statistics` (default 3 mm).
    max_map_age : float or None
        [s] Largest map age accepted (:attr:`TerrainObservation.map_age`); None: not checked.
    max_pose_jump : float or None
        [m] Largest pose jump accepted (:attr:`TerrainObservation.pose_jump`); None: not checked.
    unsafe_value : float
        A flagged patch's h is at most ``−unsafe_value`` (default 1, below the shipped
        networks' outputs: a flagged patch is never judged safer than its clean self).
    provenance : dict
        How the limits were made (data, quantile, command).
    """

    max_impulse: float
    max_plateau: float
    max_tilt: float
    height_center: float
    max_height: float
    impulse_tol: float = 0.03
    unsafe_value: float = 1.0
    max_map_age: float | None = None
    max_pose_jump: float | None = None
    max_clipped: float | None = None
    clip_edge_tol: float = 0.003
    provenance: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        for name in (
            "max_impulse",
            "max_plateau",
            "max_tilt",
            "max_height",
            "impulse_tol",
            "clip_edge_tol",
            "unsafe_value",
        ):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"PatchGuard.{name} must be a finite number ≥ 0, got {v!r}")
        for name, unit in (
            ("max_map_age", "a number of seconds"),
            ("max_pose_jump", "a distance [m]"),
            ("max_clipped", "a share"),
        ):
            v = getattr(self, name)
            if v is not None and not (
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0
            ):
                raise ConfigError(f"PatchGuard.{name} must be None or {unit} ≥ 0, got {v!r}")
        if not math.isfinite(self.height_center):
            raise ConfigError(f"PatchGuard.height_center must be finite, got {self.height_center!r}")

    # ------------------------------------------------------------------ use
    def stale(self, map_age: float) -> bool:
        """Whether a map of ``map_age`` [s] is older than :attr:`max_map_age` allows."""
        return self.max_map_age is not None and float(map_age) > self.max_map_age

    def jumped(self, pose_jump: float) -> bool:
        """Whether a pose jump of ``pose_jump`` [m] is larger than :attr:`max_pose_jump` allows."""
        return self.max_pose_jump is not None and float(pose_jump) > self.max_pose_jump

    def rejects(self, obs: Any) -> bool:
        """Whether the observation's own record flags it whole: its map is too old or its pose
        jumped too far (``obs.map_age``, ``obs.pose_jump``; an observation without them passes)."""
        return self.stale(getattr(obs, "map_age", 0.0)) or self.jumped(getattr(obs, "pose_jump", 0.0))

    def violations(
        self, patches: Any, attitude: Any = None, spec: PatchSpec = PatchSpec(), *, at_pose: bool = True
    ) -> dict[str, torch.Tensor]:
        """Per statistic, a (B,) bool tensor: the patch breaks that limit. ``at_pose=False``
        (predicted poses) checks only ``impulse``, ``plateau`` and ``clipped`` (the last only with
        :attr:`max_clipped` set)."""
        P = torch.as_tensor(patches).detach()
        out = {
            "impulse": impulse_share(P, self.impulse_tol) > self.max_impulse,
            "plateau": plateau_share(P) > self.max_plateau,
        }
        if self.max_clipped is not None:
            out["clipped"] = clipped_share(P, self.clip_edge_tol) > self.max_clipped
        if at_pose:
            tilt, h = footprint_statistics(P, attitude, spec)
            out["tilt"] = tilt > self.max_tilt
            out["height"] = ~torch.isnan(h) & ((h - self.height_center).abs() > self.max_height)
        return out

    def flags(self, patches: Any, attitude: Any = None, spec: PatchSpec = PatchSpec(), *, at_pose: bool = True):
        """(B,) bool tensor: the patch breaks any limit (see :meth:`violations`)."""
        v = self.violations(patches, attitude, spec, at_pose=at_pose)
        out = torch.zeros_like(next(iter(v.values())))
        for flag in v.values():
            out = out | flag
        return out

    # ------------------------------------------------------------------ calibration
    @classmethod
    def fit(
        cls,
        patches: Any,
        attitude: Any,
        spec: PatchSpec = PatchSpec(),
        *,
        quantile: float = 0.999,
        impulse_tol: float = 0.03,
        clip_edge_tol: float = 0.003,
        unsafe_value: float = 1.0,
        max_map_age: float | None = None,
        max_pose_jump: float | None = None,
        floors: dict[str, float] | None = None,
        provenance: dict | None = None,
    ) -> PatchGuard:
        """Limits at the ``quantile`` of each statistic over clean training patches (B, rows, cols)
        with their measured attitudes (B, 2); ``floors`` (per limit name) keeps a limit from
        falling below a physical minimum (default: impulse 0.002, plateau 0.01, clipped 0.01, tilt 2°,
        height 2 cm)."""
        if not 0.5 < quantile < 1:
            raise ConfigError(f"quantile must lie in (0.5, 1), got {quantile!r}")
        base = {
            "max_impulse": 0.002,
            "max_plateau": 0.01,
            "max_clipped": 0.01,
            "max_tilt": math.radians(2.0),
            "max_height": 0.02,
        }
        base.update(floors or {})
        st = patch_statistics(patches, attitude, spec, impulse_tol=impulse_tol, clip_edge_tol=clip_edge_tol)
        q = {k: float(torch.quantile(v[~torch.isnan(v)].to(torch.float64), quantile)) for k, v in st.items()}
        h = st["height"][~torch.isnan(st["height"])].to(torch.float64)
        center = float(h.median())
        spread = float(torch.quantile((h - center).abs(), quantile))
        return cls(
            max_impulse=max(q["impulse"], base["max_impulse"]),
            max_plateau=max(q["plateau"], base["max_plateau"]),
            max_tilt=max(q["tilt"], base["max_tilt"]),
            height_center=center,
            max_height=max(spread, base["max_height"]),
            impulse_tol=float(impulse_tol),
            unsafe_value=float(unsafe_value),
            max_map_age=None if max_map_age is None else float(max_map_age),
            max_pose_jump=None if max_pose_jump is None else float(max_pose_jump),
            max_clipped=max(q["clipped"], base["max_clipped"]),
            clip_edge_tol=float(clip_edge_tol),
            provenance={
                "quantile": quantile,
                "n_patches": int(st["impulse"].shape[0]),
                "statistic_quantiles": {k: q[k] for k in ("impulse", "plateau", "clipped", "tilt")},
                "floors": base,
                **(provenance or {}),
            },
        )

    # ------------------------------------------------------------------ files
    def to_dict(self) -> dict[str, Any]:
        return {"format": _FORMAT, "version": 1, **asdict(self)}

    def save(self, path: str | os.PathLike) -> Path:
        """Write the guard as JSON (``.guard.json`` beside a model is found by ``TCBFBarrier.from_file``)."""
        p = Path(path)
        p.write_text(json.dumps(self.to_dict(), indent=2) + "\n")
        return p

    @classmethod
    def load(cls, path: str | os.PathLike) -> PatchGuard:
        """Read a guard written by :meth:`save` (plain JSON: loading never runs code)."""
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, ValueError) as exc:
            raise FileFormatError(f"cannot read a T-CBF guard from {path}: {exc}") from exc
        if not isinstance(data, dict) or data.get("format") != _FORMAT:
            raise FileFormatError(f"{path} is not a T-CBF guard file (format {_FORMAT!r})")
        fields = {k: data[k] for k in cls.__dataclass_fields__ if k in data}
        try:
            return cls(**fields)
        except (TypeError, ConfigError) as exc:
            raise FileFormatError(f"{path}: invalid guard: {exc}") from exc
