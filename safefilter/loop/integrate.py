"""Integrating continuous dynamics under a held command (zero-order hold), for sampled-data loops."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from safefilter.errors import InputError

__all__ = ["rk4_hold"]


def rk4_hold(
    xdot: Callable[[np.ndarray, np.ndarray], np.ndarray], x: np.ndarray, u: np.ndarray, dt: float, substeps: int
) -> np.ndarray:
    """Integrate ``ẋ = xdot(x, u)`` with ``u`` held for ``dt`` by ``substeps`` classic RK4 steps.

    Parameters
    ----------
    xdot : callable ``(x (d,), u (n,)) -> (d,)``
        The true dynamics [state units / s].
    x : ndarray, shape (d,)
        State at the start of the hold.
    u : ndarray, shape (n,)
        The command, constant over the hold.
    dt : float
        Hold period [s] (> 0).
    substeps : int
        RK4 steps of ``dt / substeps`` each (≥ 1).

    Returns
    -------
    ndarray, shape (substeps, d)
        The state after each substep (the last row is the state at ``dt``), so a
        barrier can be checked between samples.

    Examples
    --------
    >>> rk4_hold(lambda x, u: u, np.zeros(2), np.array([1.0, -2.0]), 0.1, 2).round(12).tolist()
    [[0.05, -0.1], [0.1, -0.2]]
    """
    if not (dt > 0) or isinstance(substeps, bool) or int(substeps) != substeps or substeps < 1:
        raise InputError(f"rk4_hold needs dt > 0 and an integer substeps ≥ 1, got dt={dt!r}, substeps={substeps!r}")
    x = np.asarray(x, dtype=np.float64)
    out, s = np.empty((int(substeps), x.shape[0])), dt / substeps
    for i in range(int(substeps)):
        k1 = xdot(x, u)
        k2 = xdot(x + s / 2 * k1, u)
        k3 = xdot(x + s / 2 * k2, u)
        k4 = xdot(x + s * k3, u)
        x = x + s / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out[i] = x
    return out
