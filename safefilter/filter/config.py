"""Construction checks of a :class:`~safefilter.filter.SafetyFilter`: barriers, box, metric, backup."""

from __future__ import annotations

from typing import Any

import numpy as np

from safefilter.barriers.base import Barrier
from safefilter.errors import ConfigError

__all__ = ["check_barriers", "check_box", "check_weights", "check_backup"]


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
