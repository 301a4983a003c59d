"""The public checker for plug-in barriers: do the pieces of a barrier agree with each other?"""

from __future__ import annotations

from typing import Any

import numpy as np

from safefilter.barriers.base import Barrier, check_gamma
from safefilter.barriers.checked import (
    checked_begin_linearize_with_now,
    checked_gradient,
    checked_h_now,
    checked_linearize,
    checked_linearize_batch,
    checked_next,
    checked_next_batch,
)
from safefilter.errors import BarrierError

__all__ = ["check_barrier"]


# ----------------------------------------------------------------------------------
def check_barrier(
    barrier: Barrier,
    obs: Any,
    u: np.ndarray,
    *,
    eps: float = 1e-6,
    rtol: float = 1e-4,
    atol: float = 1e-6,
    batch_size: int = 4,
    seed: int = 0,
) -> None:
    """Exercise a barrier and check its pieces agree with each other.

    Checks that ``h_now`` is a finite scalar (an (m,) array for a vector barrier); ``evaluate_next`` and
    ``linearize`` give finite values of the right shape; the lazy linearization
    (``begin_linearize_with_now``, what the filter calls) agrees with ``h_now``
    and ``linearize``; the linearization's
    value equals ``evaluate_next`` and its gradient equals central finite
    differences of ``evaluate_next`` (step ``eps``); and the batch methods
    equal row-by-row single calls on ``batch_size`` commands near ``u``.
    Use it on barriers that supply their own gradient.

    Parameters
    ----------
    barrier : Barrier
    obs : Any
        An observation the barrier accepts (a single robot).
    u : ndarray, shape (n,)
        A command around which to check.
    eps : float
        Finite-difference step [command units].
    rtol, atol : float
        Tolerances of every comparison.
    batch_size : int
        Rows of the batch check.
    seed : int
        Seed of the random commands of the batch check.

    Raises
    ------
    BarrierError
        Naming the first check that fails.
    ConfigError
        If ``gamma`` is out of range.
    """
    check_gamma(barrier.gamma, barrier.name)
    u = np.asarray(u, dtype=np.float64).reshape(-1)
    n = u.shape[0]
    rows = None if getattr(barrier, "row_names", None) is None else len(barrier.row_names)  # type: ignore[arg-type]
    gshape = u.shape if rows is None else (rows, n)

    def close(a: Any, b: Any) -> bool:
        return bool(np.allclose(a, b, rtol=rtol, atol=atol))

    h_now = checked_h_now(barrier, obs, rows)
    value = checked_next(barrier, obs, u, rows)
    lin_value, grad = checked_linearize(barrier, obs, u, rows)
    if not close(lin_value, value):
        raise BarrierError(f"barrier {barrier.name!r}: linearize value {lin_value} != evaluate_next {value}")
    now, lazy = checked_begin_linearize_with_now(barrier, obs, u, rows)
    lazy_grad = checked_gradient(barrier, lazy, gshape)
    if not (close(lazy.value, value) and close(now, h_now) and close(lazy_grad, grad)):
        raise BarrierError(
            f"barrier {barrier.name!r}: begin_linearize_with_now (h_now {now}, value {lazy.value}, gradient "
            f"{lazy_grad}) differs from h_now / linearize (value {lin_value}, gradient {grad})"
        )
    fd = np.empty(gshape[::-1])  # (n,) or (n, rows)
    for k in range(n):
        du = np.zeros(n)
        du[k] = eps
        fd[k] = (np.asarray(checked_next(barrier, obs, u + du, rows)) - checked_next(barrier, obs, u - du, rows)) / (
            2 * eps
        )
    fd = fd.T
    if not close(grad, fd):
        raise BarrierError(f"barrier {barrier.name!r}: gradient {grad} differs from finite differences {fd}")
    rng = np.random.default_rng(seed)
    U = u + 0.1 * rng.standard_normal((batch_size, n))
    values, grads = checked_linearize_batch(barrier, obs, U, rows)
    next_b = checked_next_batch(barrier, obs, U, rows)
    for i in range(batch_size):
        v_i, g_i = checked_linearize(barrier, obs, U[i], rows)
        if not (close(values[i], v_i) and close(next_b[i], v_i) and close(grads[i], g_i)):
            raise BarrierError(
                f"barrier {barrier.name!r}: batch row {i} (value {values[i]}, evaluate {next_b[i]}, "
                f"gradient {grads[i]}) differs from the single call (value {v_i}, gradient {g_i})"
            )
