"""First-order models of ``h_next`` around a command: eager and lazy.

A :class:`Linearization` is a value and a gradient. A :class:`LazyLinearization`
holds the value now and computes the gradient on first demand, so a command that
passes the filter without a QP never pays for a backward pass.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from safefilter.errors import ConfigError

__all__ = ["Linearization", "LazyLinearization"]


@dataclass(slots=True)
class Linearization:
    """First-order model of ``h_next`` around a command ``u0``.

    Attributes
    ----------
    value : float or ndarray (m,)
        ``h_next(obs, u0)`` (an array of m rows for a vector barrier).
    grad : ndarray, shape (n,) or (m, n), float64
        ``∂h_next/∂u`` at ``u0`` [h per unit of each command component].
    """

    value: Any
    grad: np.ndarray


class LazyLinearization:
    """``h_next`` at ``u0`` now, its gradient when first asked for.

    Parameters
    ----------
    value : float or ndarray (B,)
        ``h_next(obs, u0)`` (a float for one command, a float64 array for a batch).
    grad : ndarray, optional
        The gradient, when it is already known (eager barriers).
    grad_fn : callable ``() -> ndarray``, optional
        Computes the gradient (called at most once; the result is kept).
    """

    __slots__ = ("value", "_grad", "_grad_fn")

    def __init__(
        self, value: Any, grad: np.ndarray | None = None, grad_fn: Callable[[], np.ndarray] | None = None
    ) -> None:
        if grad is None and grad_fn is None:
            raise ConfigError("a LazyLinearization needs grad or grad_fn")
        self.value = value
        self._grad = grad
        self._grad_fn = grad_fn

    @property
    def computed(self) -> bool:
        """Whether the gradient has been computed (or was given)."""
        return self._grad is not None

    def gradient(self) -> np.ndarray:
        """``∂h_next/∂u`` at ``u0``: shape (n,) for one command, (B, n) for a batch."""
        if self._grad is None:
            assert self._grad_fn is not None  # __init__ needs one of the two
            self._grad = self._grad_fn()
            self._grad_fn = None  # drop the graph
        return self._grad
