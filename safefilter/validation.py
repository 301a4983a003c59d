"""Argument checks shared by every layer (the lowest room: it imports only the errors)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from safefilter.errors import ConfigError, SafeFilterError

__all__ = ["check_positive", "check_int"]


def check_positive(
    value: Any,
    name: str,
    *,
    upper: float = math.inf,
    error: type[SafeFilterError] = ConfigError,
    allow_bool: bool = True,
) -> float:
    """``value`` as a finite float in ``(0, upper)``, else ``error``.

    Parameters
    ----------
    value : Any
        The number to check (int, float, numpy scalar, or anything ``float()`` takes).
    name : str
        How the message names the argument, e.g. ``"tol"`` or ``"barrier 'rp': max_roll"``.
    upper : float
        Exclusive upper bound (default: none).
    error : type
        The library exception raised (default :class:`~safefilter.errors.ConfigError`).
    allow_bool : bool
        Whether ``True`` counts as the number 1 (``False`` rejects booleans).

    Returns
    -------
    float

    Examples
    --------
    >>> check_positive(0.5, "tol")
    0.5
    >>> check_positive(-1, "tol")
    Traceback (most recent call last):
    ...
    safefilter.errors.ConfigError: tol must be a positive finite number, got -1
    """
    if value is None or (not allow_bool and isinstance(value, bool)):
        raise error(f"{name} must be a positive number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise error(f"{name} must be a positive number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise error(f"{name} must be a positive finite number, got {value!r}")
    if not v < upper:
        raise error(f"{name} must lie in (0, {upper:g}), got {value!r}")
    return v


def check_int(value: Any, name: str, minimum: int, *, error: type[SafeFilterError] = ConfigError) -> int:
    """``value`` as an int ≥ ``minimum`` (a Python or numpy integer, not a bool), else ``error``.

    Examples
    --------
    >>> check_int(3, "horizon", 1)
    3
    >>> check_int(0, "horizon", 1)
    Traceback (most recent call last):
    ...
    safefilter.errors.ConfigError: horizon must be an integer >= 1, got 0
    """
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise error(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)
