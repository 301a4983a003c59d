"""The cut row of a linearized barrier condition — written once, for every path of the filter.

Around a linearization point ``u0`` the condition ``h_next(u) ≥ (1 − γ) h_now``
becomes the row::

    ∇h_next(u0) · u  ≥  (1 − γ) h_now − h_next(u0) + ∇h_next(u0) · u0
"""

from __future__ import annotations

import numpy as np

__all__ = ["FLOAT_PATH", "cut_rows", "tight_barriers"]

FLOAT_PATH = True
"""Module switch of the plain-float path of :func:`cut_rows` and :func:`tight_barriers` for one
barrier at one point (tests compare both ways: the same numbers, bit for bit)."""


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

    One barrier at one point (m = k = 1, the common projection) is computed in plain floats,
    with the operations of the array formula in its order (``∇h·u0`` summed left to right, as
    the matrix product sums one row), so ``b`` is the same number.

    Examples
    --------
    >>> A, b = cut_rows(np.array([[0.5]]), np.array([[[-1.0, 0.0]]]), np.array([[0.0]]), np.array([[1.0, 0.0]]))
    >>> A.tolist(), b.tolist()          # −v ≥ −1.5, i.e. v ≤ 1.5
    ([[[-1.0, 0.0]]], [[-1.5]])
    """
    A = grads.transpose(1, 0, 2)
    if FLOAT_PATH and A.shape[0] == 1 and A.shape[1] == 1 and points.ndim == 2:
        au = 0.0  # numpy's per-call overhead would be most of the time for such sizes
        for aj, uj in zip(A[0, 0].tolist(), points[0].tolist()):
            au += aj * uj
        return A, np.array([[(float(thresholds[0, 0]) - float(values[0, 0])) + au]])
    U = points[:, None] if points.ndim == 1 else points[:, :, None]
    b = (thresholds - values).T + (A @ U)[..., 0]
    return A, b


def tight_barriers(A: np.ndarray, b: np.ndarray, X: np.ndarray, m: int, tol: float) -> np.ndarray:
    """Which of m barriers have a tight cut at the points X.

    ``A`` (k, r, n) and ``b`` (k, r) hold r = m·L cuts in blocks of m (cut i belongs
    to barrier ``i % m``); a barrier is active when any of its cuts satisfies
    ``a·x − b ≤ tol·(1 + |b|)``. Returns a bool array (k, m).

    One point and one cut (one barrier, linearized once: the common projection) is checked
    in plain floats, numpy's per-call overhead being most of the time for such small arrays;
    ``a·x`` is summed left to right as the matrix product sums it for one row, so the flag is
    the same.
    """
    if FLOAT_PATH and X.shape[0] == 1 and A.shape[1] == 1:
        ax = 0.0
        for aj, xj in zip(A[0, 0].tolist(), X[0].tolist()):
            ax += aj * xj
        bk = float(b[0, 0])
        return np.array([[ax - bk <= tol * (1.0 + abs(bk))]])
    res = (A @ X[:, :, None])[..., 0] - b
    tight = res <= tol * (1.0 + np.abs(b))
    if tight.shape[1] == m:  # one linearization: one cut per barrier
        return tight
    return tight.reshape(X.shape[0], -1, m).any(axis=1)
