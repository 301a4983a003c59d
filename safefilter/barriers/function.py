"""A barrier from two plain callables, so a user plugs one in with a few lines."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

from safefilter.barriers.base import Barrier, row_names_of
from safefilter.barriers.linearization import Linearization
from safefilter.errors import BarrierError, ConfigError

__all__ = ["FunctionBarrier"]


class FunctionBarrier(Barrier):
    """A barrier given by ``h_now(obs)`` and ``h_next(obs, u)`` callables.

    Parameters
    ----------
    h_now : callable ``(obs) -> float | Tensor``
        Barrier value at the current state (a float, a 0-d tensor, or a (B,)
        tensor for an observation of B robots).
    h_next : callable ``(obs, u: Tensor (..., n)) -> Tensor (...)``
        Barrier value after applying ``u``; differentiable in ``u`` by torch
        autograd unless ``grad`` is given.
    gamma : float
        γ ∈ (0, 1] of the condition ``h_next ≥ (1 − γ) h_now``.
    name : str
        Unique name inside one filter.
    grad : callable ``(obs, u0: ndarray (n,)) -> ndarray (n,)``, optional
        The gradient ``∂h_next/∂u`` at ``u0``. When given, :meth:`linearize`
        calls it instead of autograd (the value still comes from ``h_next``
        under ``torch.no_grad``); batches call it row by row.
    dtype : torch.dtype
        Dtype of the command tensor passed to ``h_next`` (float64 default).
    rows : int or sequence of str, optional
        Make this a **vector barrier** of m rows (m obstacles, m limits): ``h_now``
        returns (m,), ``h_next(obs, u (..., n))`` returns (..., m) and must
        broadcast over leading axes; ``grad`` (if given) returns (m, n). Each row
        gets its own QP row, keyed ``"name[row]"`` in results (an int m names
        the rows ``"0" … "m-1"``).
    relaxable : bool
        False makes it a hard barrier (never relaxed by the slack policy).

    Examples
    --------
    >>> wall = FunctionBarrier(
    ...     h_now=lambda x: 1.0 - x[0],                      # stay left of x = 1 [m]
    ...     h_next=lambda x, u: 1.0 - (x[0] + 0.1 * u[..., 0]),  # x' = x + dt·v
    ...     gamma=0.5, name="wall")
    """

    def __init__(
        self,
        h_now: Callable[[Any], float | torch.Tensor],
        h_next: Callable[[Any, torch.Tensor], torch.Tensor],
        *,
        gamma: float,
        name: str,
        grad: Callable[[Any, np.ndarray], np.ndarray] | None = None,
        dtype: torch.dtype = torch.float64,
        rows: int | Sequence[str] | None = None,
        relaxable: bool = True,
    ) -> None:
        super().__init__(name=name, gamma=gamma, dtype=dtype)
        self.row_names = row_names_of(rows, name)
        if not isinstance(relaxable, bool):
            raise ConfigError(f"barrier {name!r}: relaxable must be True or False, got {relaxable!r}")
        self.relaxable = relaxable
        for label, fn in (("h_now", h_now), ("h_next", h_next)):
            if not callable(fn):
                raise ConfigError(f"barrier {name!r}: {label} must be callable, got {type(fn).__name__}")
        if grad is not None and not callable(grad):
            raise ConfigError(f"barrier {name!r}: grad must be callable or None, got {type(grad).__name__}")
        self._h_now = h_now
        self._h_next = h_next
        self._grad = grad
        self.own_gradient = grad is not None

    def h_now(self, obs: Any) -> float | torch.Tensor:
        with torch.no_grad():  # h_now is a value, never differentiated
            return self._h_now(obs)

    def h_now_tensor(self, obs: Any) -> torch.Tensor:
        """``h_now`` with its graph kept (the filter itself never differentiates it: :meth:`h_now`)."""
        with torch.enable_grad():
            value = self._h_now(obs)
        if isinstance(value, torch.Tensor):
            return value.to(torch.float64)
        return torch.as_tensor(np.asarray(value, dtype=np.float64))

    def h_next(self, obs: Any, u: torch.Tensor) -> torch.Tensor:
        return self._h_next(obs, u)

    def linearize(self, obs: Any, u0: np.ndarray) -> Linearization:
        if self._grad is None:
            return super().linearize(obs, u0)
        value = self.evaluate_next(obs, u0)
        shape = self._out_shape(())
        if np.shape(value) != shape:
            raise BarrierError(f"barrier {self.name!r}: h_next returned shape {np.shape(value)}, expected {shape}")
        grad = np.asarray(self._grad(obs, np.array(u0, dtype=np.float64)), dtype=np.float64)
        return Linearization(float(value) if shape == () else np.asarray(value, dtype=np.float64), grad)

    def linearize_batch(self, obs: Any, U0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self._grad is None:
            return super().linearize_batch(obs, U0)
        values = np.asarray(self.evaluate_next(obs, U0), dtype=np.float64)
        grads = np.stack([np.asarray(self._grad(obs, row), dtype=np.float64) for row in np.array(U0, dtype=np.float64)])
        return values, grads
