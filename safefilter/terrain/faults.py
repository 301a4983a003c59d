"""Sensor faults of an elevation patch: what a glitching depth sensor or a bad map does to the input.

Each fault maps one robot-centred patch of relative heights (rows × cols [m], NaN =
unknown; the layout of :class:`~safefilter.terrain.patches.PatchSpec`) to a faulted
copy, drawing its parameters from a NumPy generator, at one of three severities
(1 mild … 3 strong). They are registered by name in :data:`SENSOR_FAULTS`:

============  ==================================================================
``speckle``   uniform noise of ±(0.08, 0.15, 0.25) m on every known cell (a depth
              sensor's cell-level spikes)
``spikes``    (1, 2, 5) % of the known cells jump by ±0.1–0.3 m
``stuck``     a block of 8–20 × 8–20 cells reads one constant (the first cell's
              value plus (0.05, 0.1, 0.2) m): frozen pixels
``saturated`` heights clipped to the patch's median ± (0.08, 0.05, 0.03) m: a sensor
              whose range flattens obstacles
``holes``     (1, 2, 4) discs of radius 3–10 cells become unknown
``shift_xy``  the map is shifted by (3, 8, 15) cells along and across (new cells
              unknown): a localization jump
``shift_z``   every height moves by ±(0.03, 0.06, 0.1) m: a wrong map height
``tilt``      a plane of (3°, 7°, 12°) in a random direction is added: a tilted
              sensor mount
============  ==================================================================

Stale maps (a map that stopped updating) are not a function of one patch; the
benchmark (``benchmarks/sensor_faults.py``) pairs a sample with the patch of the
same drive some steps earlier instead.

Examples
--------
>>> import numpy as np
>>> clean = np.zeros((100, 40))
>>> noisy = apply_fault("speckle", clean, np.random.default_rng(0), severity=3)
>>> bool(np.abs(noisy).max() <= 0.25), bool(np.abs(noisy).mean() > 0.1)
(True, True)
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from safefilter.errors import ConfigError, InputError

__all__ = ["SENSOR_FAULTS", "apply_fault", "register_fault", "shift_cells"]

FaultFn = Callable[[np.ndarray, np.random.Generator, int], np.ndarray]

SENSOR_FAULTS: dict[str, FaultFn] = {}
"""Sensor faults by name: ``fn(patch (rows, cols) float64 copy, rng, severity 1–3) -> patch``."""


def register_fault(name: str) -> Callable[[FaultFn], FaultFn]:
    """Decorator registering a fault under ``name`` (:data:`SENSOR_FAULTS`)."""

    def add(fn: FaultFn) -> FaultFn:
        if name in SENSOR_FAULTS:
            raise ConfigError(f"a sensor fault named {name!r} is already registered")
        SENSOR_FAULTS[name] = fn
        return fn

    return add


def apply_fault(name: str, patch: np.ndarray, rng: np.random.Generator, *, severity: int = 2) -> np.ndarray:
    """The patch with fault ``name`` applied (a new float64 array; NaN cells stay unknown unless the
    fault says otherwise).

    Raises
    ------
    ConfigError
        Unknown fault name or a severity outside 1–3.
    InputError
        A patch that is not a 2-D numeric array.
    """
    if name not in SENSOR_FAULTS:
        raise ConfigError(f"unknown sensor fault {name!r}; choose from {sorted(SENSOR_FAULTS)}")
    if isinstance(severity, bool) or severity not in (1, 2, 3):
        raise ConfigError(f"severity must be 1, 2 or 3, got {severity!r}")
    try:
        p = np.array(patch, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"patch must be a numeric array: {exc}") from exc
    if p.ndim != 2 or min(p.shape) < 4:
        raise InputError(f"patch must be a 2-D array of at least 4 × 4 cells, got shape {p.shape}")
    return SENSOR_FAULTS[name](p, rng, severity)


def _pick(severity: int, values: tuple[float, float, float]) -> float:
    return values[severity - 1]


@register_fault("speckle")
def _speckle(p: np.ndarray, rng: np.random.Generator, severity: int) -> np.ndarray:
    a = _pick(severity, (0.08, 0.15, 0.25))
    return p + rng.uniform(-a, a, p.shape)


@register_fault("spikes")
def _spikes(p: np.ndarray, rng: np.random.Generator, severity: int) -> np.ndarray:
    share = _pick(severity, (0.01, 0.02, 0.05))
    hit = rng.random(p.shape) < share
    p[hit] += rng.choice([-1.0, 1.0], hit.sum()) * rng.uniform(0.1, 0.3, hit.sum())
    return p


@register_fault("stuck")
def _stuck(p: np.ndarray, rng: np.random.Generator, severity: int) -> np.ndarray:
    R, C = p.shape
    h, w = int(rng.integers(8, min(21, R))), int(rng.integers(8, min(21, C)))
    r0, c0 = int(rng.integers(0, R - h + 1)), int(rng.integers(0, C - w + 1))
    base = p[r0, c0] if np.isfinite(p[r0, c0]) else 0.0
    p[r0 : r0 + h, c0 : c0 + w] = base + _pick(severity, (0.05, 0.1, 0.2)) * rng.choice([-1.0, 1.0])
    return p


@register_fault("saturated")
def _saturated(p: np.ndarray, rng: np.random.Generator, severity: int) -> np.ndarray:
    a = _pick(severity, (0.08, 0.05, 0.03))
    known = ~np.isnan(p)
    if not known.any():
        return p
    m = float(np.median(p[known]))
    return np.where(known, np.clip(p, m - a, m + a), p)


@register_fault("holes")
def _holes(p: np.ndarray, rng: np.random.Generator, severity: int) -> np.ndarray:
    R, C = p.shape
    rr, cc = np.mgrid[0:R, 0:C]
    for _ in range(int(_pick(severity, (1, 2, 4)))):
        r0, c0, rad = rng.uniform(0, R), rng.uniform(0, C), rng.uniform(3, 10)
        p[(rr - r0) ** 2 + (cc - c0) ** 2 <= rad**2] = np.nan
    return p


def shift_cells(severity: int, shape: tuple[int, ...]) -> tuple[int, int]:
    """How many cells ``shift_xy`` moves a patch of ``shape`` (rows, cols) along and across.

    The pose error of the localization jump it stands for is ``hypot(rows, cols) ·
    resolution`` [m] (``benchmarks/sensor_faults.py`` hands it to the guard as
    ``TerrainObservation.pose_jump``).
    """
    k = int(_pick(severity, (3, 8, 15)))
    return k, int(k * min(1.0, shape[1] / shape[0] * 2))


@register_fault("shift_xy")
def _shift_xy(p: np.ndarray, rng: np.random.Generator, severity: int) -> np.ndarray:
    k_r, k_c = shift_cells(severity, p.shape)
    dr, dc = int(rng.choice([-k_r, k_r])), int(rng.choice([-k_c, k_c]))
    out = np.full_like(p, np.nan)
    R, C = p.shape
    src_r = slice(max(0, -dr), min(R, R - dr))
    dst_r = slice(max(0, dr), min(R, R + dr))
    src_c = slice(max(0, -dc), min(C, C - dc))
    dst_c = slice(max(0, dc), min(C, C + dc))
    out[dst_r, dst_c] = p[src_r, src_c]
    return out


@register_fault("shift_z")
def _shift_z(p: np.ndarray, rng: np.random.Generator, severity: int) -> np.ndarray:
    return p + _pick(severity, (0.03, 0.06, 0.1)) * rng.choice([-1.0, 1.0])


@register_fault("tilt")
def _tilt(p: np.ndarray, rng: np.random.Generator, severity: int, resolution: float = 0.008) -> np.ndarray:
    R, C = p.shape
    slope = math.tan(math.radians(_pick(severity, (3.0, 7.0, 12.0))))
    a = rng.uniform(0, 2 * math.pi)
    s = (np.arange(R) - (R - 1) / 2) * resolution
    lat = (np.arange(C) - (C - 1) / 2) * resolution
    return p + slope * (math.cos(a) * s[:, None] + math.sin(a) * lat[None, :])
