"""Checks of a :class:`~safefilter.filter.SafetyFilter`'s arguments: barriers, box, metric, backup, commands."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from safefilter.barriers.base import Barrier
from safefilter.errors import ConfigError, InputError
from safefilter.qp.validate import clip_to_box

__all__ = [
    "check_barriers",
    "check_box",
    "check_weights",
    "check_backup",
    "as_real_array",
    "prepare_command",
    "prepare_commands",
]


def check_barriers(barriers: Any) -> tuple[Barrier, ...]:
    if isinstance(barriers, Barrier):
        barriers = (barriers,)
    try:
        bs = tuple(barriers)
    except TypeError:
        raise ConfigError(f"barriers must be a Barrier or a sequence of them, got {type(barriers).__name__}") from None
    seen: set[str] = set()
    for b in bs:
        if not isinstance(b, Barrier):
            raise ConfigError(
                f"every barrier must be a safefilter.barriers.Barrier (e.g. FunctionBarrier), got {type(b).__name__}"
            )
        if b.name in seen:
            raise ConfigError(f"two barriers are named {b.name!r}; names must be unique")
        seen.add(b.name)
    return bs


def check_box(u_min: Any, u_max: Any) -> tuple[np.ndarray, np.ndarray]:
    try:
        lb = np.array(u_min, dtype=np.float64).reshape(-1)
        ub = np.array(u_max, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"u_min and u_max must be numeric arrays: {exc}") from None
    if lb.shape != ub.shape or lb.shape[0] == 0:
        raise ConfigError(f"u_min and u_max must have the same non-empty shape (n,), got {lb.shape} and {ub.shape}")
    if np.isnan(lb).any() or np.isnan(ub).any():
        raise ConfigError("u_min and u_max must not contain NaN")
    if (lb > ub).any():
        bad = np.flatnonzero(lb > ub).tolist()
        raise ConfigError(f"u_min > u_max at component(s) {bad}: {lb[bad].tolist()} > {ub[bad].tolist()}")
    if (lb == np.inf).any() or (ub == -np.inf).any():
        raise ConfigError("u_min must not be +inf and u_max must not be -inf")
    return lb, ub


def check_weights(weights: Any, n: int) -> tuple[np.ndarray, str]:
    if weights is None:
        return np.eye(n), "identity"
    try:
        w = np.array(weights, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"weights must be numeric, got {weights!r}") from None
    if not np.isfinite(w).all():
        raise ConfigError("weights must be finite")
    if w.shape == (n,):
        if (w <= 0).any():
            raise ConfigError(f"weights must be positive, got {w.tolist()}")
        return np.diag(w), "diagonal"
    if w.shape == (n, n):
        if not np.allclose(w, w.T, rtol=1e-10, atol=1e-12):
            raise ConfigError("a weight matrix must be symmetric")
        try:
            np.linalg.cholesky(w)
        except np.linalg.LinAlgError:
            raise ConfigError("a weight matrix must be positive definite") from None
        return 0.5 * (w + w.T), "matrix"
    raise ConfigError(f"weights must have shape ({n},) or ({n}, {n}), got {w.shape}")


def check_backup(backup: Any, lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
    n = lb.shape[0]
    if backup is None:
        return np.clip(np.zeros(n), lb, ub)
    try:
        u = np.array(backup, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ConfigError(f"backup must be numeric, got {backup!r}") from None
    if u.shape != (n,) or not np.isfinite(u).all():
        raise ConfigError(f"backup must be {n} finite numbers, got {backup!r}")
    if (u < lb).any() or (u > ub).any():
        raise ConfigError(f"backup {u.tolist()} lies outside the box [{lb.tolist()}, {ub.tolist()}]")
    return u


def as_real_array(value: Any, what: str) -> np.ndarray:
    """``value`` as a float64 array, or :class:`InputError` (ragged lists, strings,
    complex, bool, objects, tensors that need grad ...)."""
    try:
        a = np.asarray(value)
    except (TypeError, ValueError, RuntimeError) as exc:
        raise InputError(f"{what} must be an array of real numbers: {type(exc).__name__}: {exc}") from None
    if a.dtype.kind not in "iuf":
        raise InputError(f"{what} must be real numbers, got dtype {a.dtype}")
    return a.astype(np.float64)


def prepare_command(u_nom: Any, lb: list, ub: list) -> tuple[np.ndarray, np.ndarray, bool]:
    """Check one command (n,) and clip it into the box ``lb``, ``ub`` (plain lists: the fast path).

    Returns (u_nom as float64, ū clipped, whether clipping changed it); :class:`InputError`
    for a non-numeric, non-finite or wrongly shaped command.
    """
    if type(u_nom) is np.ndarray and u_nom.dtype == np.float64:
        a = u_nom
    else:
        a = as_real_array(u_nom, "u_nom")
    if a.shape != (len(lb),):
        raise InputError(f"u_nom must have shape ({len(lb)},), got {a.shape}")
    vals = a.tolist()
    if not all(map(math.isfinite, vals)):
        raise InputError(f"u_nom must be finite, got {vals}")
    ubar = [lo if v < lo else hi if v > hi else v for v, lo, hi in zip(vals, lb, ub)]
    return a, np.array(ubar), ubar != vals


def prepare_commands(u_nom: Any, lb: np.ndarray, ub: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Check B commands (B, n) and clip them into the box: (u_nom, ū, clipped per row)."""
    if type(u_nom) is np.ndarray and u_nom.dtype == np.float64:
        a = u_nom  # read only, as in prepare_command
    else:
        a = as_real_array(u_nom, "u_nom")
    if a.ndim != 2 or a.shape[1] != lb.shape[0]:
        raise InputError(f"u_nom must have shape (B, {lb.shape[0]}), got {a.shape}")
    if not np.isfinite(a).all():
        rows = np.flatnonzero(~np.isfinite(a).all(axis=1))
        raise InputError(f"u_nom must be finite; rows {rows[:10].tolist()} are not")
    ubar = clip_to_box(a, lb, ub)
    changed = ubar != a
    clipped = changed[:, 0].copy()
    for j in range(1, changed.shape[1]):  # any() along a short axis is slower than n - 1 ORs
        clipped |= changed[:, j]
    return a, ubar, clipped
