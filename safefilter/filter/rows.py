"""The cut row of a linearized barrier condition — written once, for every path of the filter.

Around a linearization point ``u0`` the condition ``h_next(u) ≥ (1 − γ) h_now``
becomes the row::

    ∇h_next(u0) · u  ≥  (1 − γ) h_now − h_next(u0) + ∇h_next(u0) · u0
"""

from __future__ import annotations

import numpy as np

__all__ = ["cut_rows", "tight_barriers"]


def cut_rows(
    values: np.ndarray, grads: np.ndarray, thresholds: np.ndarray, points: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The rows ``A u ≥ b`` of m barriers linearized at k points.

    Parameters
    ----------
    values : ndarray, shape (m, k)
        ``h_next(u0)`` per barrier and point.
    grads : ndarray, shape (m, k, n)
        ``∇h_next(u0)``.
    thresholds : ndarray, shape (m, k)
        ``(1 − γ) h_now``.
    points : ndarray, shape (k, n) or (n,)
        The linearization points ``u0`` (one shared point when 1-D).

    Returns
    -------
    A : ndarray, shape (k, m, n)
    b : ndarray, shape (k, m)

    Examples
    --------
    >>> A, b = cut_rows(np.array([[0.5]]), np.array([[[-1.0, 0.0]]]), np.array([[0.0]]), np.array([[1.0, 0.0]]))
    >>> A.tolist(), b.tolist()          # −v ≥ −1.5, i.e. v ≤ 1.5
    ([[[-1.0, 0.0]]], [[-1.5]])
    """
    A = grads.transpose(1, 0, 2)
    U = points[:, None] if points.ndim == 1 else points[:, :, None]
    b = (thresholds - values).T + (A @ U)[..., 0]
    return A, b


def tight_barriers(A: np.ndarray, b: np.ndarray, X: np.ndarray, m: int, tol: float) -> np.ndarray:
    """Which of m barriers have a tight cut at the points X.

    ``A`` (k, r, n) and ``b`` (k, r) hold r = m·L cuts in blocks of m (cut i belongs
    to barrier ``i % m``); a barrier is active when any of its cuts satisfies
    ``a·x − b ≤ tol·(1 + |b|)``. Returns a bool array (k, m).
    """
    res = (A @ X[:, :, None])[..., 0] - b
    tight = res <= tol * (1.0 + np.abs(b))
    return tight.reshape(X.shape[0], -1, m).any(axis=1)
