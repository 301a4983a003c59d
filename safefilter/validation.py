"""Argument checks shared by every layer (the lowest room: it imports only the errors)."""

from __future__ import annotations

import math
from typing import Any

from safefilter.errors import ConfigError, SafeFilterError

__all__ = ["check_positive"]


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
