"""Per-row observations for :meth:`SafetyFilter.filter_batch` (``obs_per_row=True``).

B robots in B different worlds (the sub-environments of a vector env): row ``i`` of the
commands is filtered against ``obs[i]``. The batch engine is unchanged; every barrier is
wrapped in a :class:`PerRowBarrier` that answers the engine's batch calls with B checked
single-command calls, so the values and gradients are the ones :meth:`SafetyFilter.filter`
sees for each row alone.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from safefilter.barriers.base import Barrier
from safefilter.barriers.checked import (
    checked_begin_linearize,
    checked_gradient,
    checked_h_now,
    checked_linearize,
    checked_next,
)
from safefilter.barriers.linearization import LazyLinearization
from safefilter.errors import InputError

__all__ = ["row_observations", "PerRowBarrier"]


def row_observations(obs: Any, B: int) -> tuple:
    """``obs`` as a tuple of B per-row observations (``filter_batch(obs_per_row=True)``): a list, a
    tuple or an array whose first axis is the row."""
    if isinstance(obs, np.ndarray) and obs.ndim >= 1:
        obs = list(obs)
    if isinstance(obs, (str, bytes)) or not isinstance(obs, Sequence):
        raise InputError(
            f"obs_per_row=True needs a sequence (list, tuple, array) of {B} observations, got {type(obs).__name__}"
        )
    if len(obs) != B:
        raise InputError(f"obs_per_row=True needs one observation per command: {B} commands, {len(obs)} observations")
    return tuple(obs)


class PerRowBarrier:
    """One barrier seen by the batch engine through per-row observations (``obs_per_row=True``).

    The engine calls the batch methods (``h_now``, ``begin_linearize_batch``, ``linearize_batch``,
    ``evaluate_next``) with the tuple of B observations and commands (B, n); each is answered by
    B checked single-command calls of the barrier, row ``i`` with ``obs[i]``, so values and
    gradients are the ones :meth:`SafetyFilter.filter` sees for that row alone. Errors name the
    barrier itself (the checked calls inside), and ``own_gradient`` is the barrier's.
    """

    __slots__ = ("barrier", "name", "rows", "own_gradient", "_tail")

    def __init__(self, barrier: Barrier, rows: int | None) -> None:
        self.barrier = barrier
        self.name = barrier.name
        self.rows = rows
        self.own_gradient = bool(getattr(barrier, "own_gradient", False))
        self._tail = () if rows is None else (rows,)

    def _stack(self, values: list, tail: tuple[int, ...]) -> np.ndarray:
        return np.array(values, dtype=np.float64).reshape((len(values),) + tail)

    def h_now(self, obs: tuple) -> np.ndarray:
        return self._stack([checked_h_now(self.barrier, o, self.rows) for o in obs], self._tail)

    def evaluate_next(self, obs: tuple, U: np.ndarray) -> np.ndarray:
        return self._stack([checked_next(self.barrier, o, u, self.rows) for o, u in zip(obs, U)], self._tail)

    def linearize_batch(self, obs: tuple, U0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pairs = [checked_linearize(self.barrier, o, u, self.rows) for o, u in zip(obs, U0)]
        tail = self._tail + (U0.shape[1],)
        return self._stack([v for v, _ in pairs], self._tail), self._stack([g for _, g in pairs], tail)

    def begin_linearize_batch(self, obs: tuple, U0: np.ndarray) -> LazyLinearization:
        lazies = [checked_begin_linearize(self.barrier, o, u, self.rows) for o, u in zip(obs, U0)]
        tail = self._tail + (U0.shape[1],)

        def grad() -> np.ndarray:
            return self._stack([checked_gradient(self.barrier, lz, tail) for lz in lazies], tail)

        return LazyLinearization(self._stack([lz.value for lz in lazies], self._tail), grad_fn=grad)
