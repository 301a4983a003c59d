"""Checked calls: the only way the filter and the planners talk to a barrier.

Every function here calls one barrier method, turns any exception into a
:class:`~safefilter.errors.BarrierError` chained from the original (naming the
barrier and the method), and checks that every output is finite and of the
expected shape: a float for one command, a float64 array (B,) or (B, n) for a
batch. A :class:`~safefilter.errors.BarrierError` raised by the barrier itself
passes through unchanged.

Vector barriers (``barrier.row_names`` set: m rows from one object) are called
with ``rows=m``: every value gains a trailing axis of m (``h_now`` (m,), values
(m,) or (B, m), gradients (m, n) or (B, m, n)). ``rows=None`` (the default) is
the scalar contract above.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
import torch

from safefilter.barriers.linearization import LazyLinearization
from safefilter.errors import BarrierError


class Barrier(Protocol):
    """What the checked calls use of a barrier (:class:`safefilter.barriers.Barrier` has it all)."""

    name: str

    def h_now(self, obs: Any) -> Any: ...

    def evaluate_next(self, obs: Any, u: np.ndarray) -> Any: ...

    def linearize(self, obs: Any, u0: np.ndarray) -> Any: ...

    def linearize_batch(self, obs: Any, U0: np.ndarray) -> Any: ...

    def begin_linearize(self, obs: Any, u0: np.ndarray) -> Any: ...

    def begin_linearize_with_now(self, obs: Any, u0: np.ndarray) -> Any: ...

    def begin_linearize_batch(self, obs: Any, U0: np.ndarray) -> Any: ...


__all__ = [
    "checked_h_now",
    "checked_h_now_batch",
    "checked_linearize",
    "checked_linearize_batch",
    "checked_begin_linearize",
    "checked_begin_linearize_with_now",
    "checked_begin_linearize_batch",
    "checked_gradient",
    "checked_next",
    "checked_next_batch",
    "checked_affine_rows",
    "check_tensor_shape",
]


# ----------------------------------------------------------------------------------
def check_tensor_shape(barrier: Barrier, what: str, h: Any, shape: tuple[int, ...]) -> None:
    if not isinstance(h, torch.Tensor):
        raise BarrierError(f"barrier {barrier.name!r}: {what} must return a torch tensor, got {type(h).__name__}")
    if h.shape != shape:  # torch.Size compares with a tuple
        raise BarrierError(f"barrier {barrier.name!r}: {what} returned shape {tuple(h.shape)}, expected {shape}")


def _call(barrier: Barrier, what: str, fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)``; any exception but a BarrierError becomes a BarrierError naming ``what``."""
    try:
        return fn(*args)
    except BarrierError:
        raise
    except Exception as exc:
        raise _raised(barrier, what, exc) from exc


def _raised(barrier: Barrier, what: str, exc: Exception) -> BarrierError:
    """The BarrierError for an exception ``exc`` the barrier raised in ``what``."""
    return BarrierError(f"barrier {barrier.name!r} raised in {what}: {type(exc).__name__}: {exc}")


def _scalar(barrier: Barrier, what: str, v: Any) -> float:
    """A finite Python float from a float / 0-d array / 0-d tensor, else BarrierError."""
    if type(v) is float:
        x = v
    else:
        shape = getattr(v, "shape", ())
        if tuple(shape) != ():
            raise BarrierError(f"barrier {barrier.name!r}: {what} returned shape {tuple(shape)}, expected a scalar")
        try:
            x = float(v)
        except (TypeError, ValueError) as exc:
            raise BarrierError(f"barrier {barrier.name!r}: {what} returned {type(v).__name__}, not a number") from exc
    if not math.isfinite(x):
        raise BarrierError(f"barrier {barrier.name!r}: {what} returned a non-finite value ({x})")
    return x


def _vector(barrier: Barrier, what: str, v: Any, shape: tuple[int, ...], *, broadcast: bool = False) -> np.ndarray:
    """A finite float64 array of ``shape`` (a scalar is broadcast if ``broadcast``)."""
    if isinstance(v, torch.Tensor):
        v = v.detach().to(torch.float64).numpy()
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise BarrierError(f"barrier {barrier.name!r}: {what} returned {type(v).__name__}, not numbers") from exc
    if broadcast and a.shape == ():
        a = np.full(shape, float(a))
    if a.shape != shape:
        raise BarrierError(f"barrier {barrier.name!r}: {what} returned shape {a.shape}, expected {shape}")
    if not np.isfinite(a).all():
        raise BarrierError(f"barrier {barrier.name!r}: {what} returned non-finite values")
    return a


def _value(barrier: Barrier, what: str, v: Any, rows: int | None) -> Any:
    """A finite float (``rows`` None) or a finite (rows,) array."""
    if rows is None:
        if type(v) is float and v - v == 0.0:  # a finite float, the common case (inf - inf, nan - nan are nan)
            return v
        return _scalar(barrier, what, v)
    return _vector(barrier, what, v, (rows,))


def checked_h_now(barrier: Barrier, obs: Any, rows: int | None = None) -> Any:
    """``barrier.h_now(obs)`` as a finite float (or a finite (rows,) array for a vector barrier)."""
    v = _call(barrier, "h_now", barrier.h_now, obs)
    return _value(barrier, "h_now", v, rows)


def checked_h_now_batch(barrier: Barrier, obs: Any, batch: int, rows: int | None = None) -> np.ndarray:
    """``barrier.h_now(obs)`` as a finite (B,) array (a scalar is shared by every row);
    (B, rows) for a vector barrier (a (rows,) value is shared by every row)."""
    v = _call(barrier, "h_now", barrier.h_now, obs)
    if rows is None:
        return _vector(barrier, "h_now", v, (batch,), broadcast=True)
    if isinstance(v, torch.Tensor):
        v = v.detach().to(torch.float64).numpy()
    if np.shape(v) == (rows,):
        v = np.broadcast_to(np.asarray(v, dtype=np.float64), (batch, rows))
    return _vector(barrier, "h_now", v, (batch, rows))


def checked_linearize(barrier: Barrier, obs: Any, u0: np.ndarray, rows: int | None = None) -> tuple[Any, np.ndarray]:
    """``barrier.linearize(obs, u0)`` as (finite float, finite float64 (n,) gradient);
    ((rows,), (rows, n)) for a vector barrier."""
    lin = _call(barrier, "linearize", barrier.linearize, obs, u0)
    value, grad = lin.value, lin.grad
    value = _value(barrier, "linearize (value)", value, rows)
    gshape = u0.shape if rows is None else (rows, u0.shape[0])
    if type(grad) is not np.ndarray or grad.dtype != np.float64 or grad.shape != gshape:
        grad = _vector(barrier, "linearize (gradient)", grad, gshape)
    elif rows is not None:
        if not np.isfinite(grad).all():
            raise BarrierError(f"barrier {barrier.name!r}: linearize (gradient) returned non-finite values")
    elif not all(map(math.isfinite, grad.tolist())):
        raise BarrierError(f"barrier {barrier.name!r}: linearize (gradient) returned non-finite values")
    return value, grad


def checked_begin_linearize(barrier: Barrier, obs: Any, u0: np.ndarray, rows: int | None = None) -> LazyLinearization:
    """``barrier.begin_linearize(obs, u0)`` with a finite float value (a (rows,) array for a
    vector barrier; the gradient: :func:`checked_gradient`)."""
    lazy = _call(barrier, "h_next (begin_linearize)", barrier.begin_linearize, obs, u0)
    if type(lazy) is not LazyLinearization:
        _check_lazy(barrier, lazy)
    lazy.value = _value(barrier, "h_next", lazy.value, rows)
    return lazy


def checked_begin_linearize_with_now(
    barrier: Barrier, obs: Any, u0: np.ndarray, rows: int | None = None
) -> tuple[Any, LazyLinearization]:
    """``barrier.begin_linearize_with_now(obs, u0)`` as (finite h_now, lazy linearization with a finite value).

    The default :meth:`~safefilter.barriers.Barrier.begin_linearize_with_now` makes two
    checked calls itself (h_now, then the lazy linearization), so its errors name those.
    """
    now, lazy = _call(barrier, "begin_linearize_with_now", barrier.begin_linearize_with_now, obs, u0)
    if type(lazy) is not LazyLinearization:
        _check_lazy(barrier, lazy)
    lazy.value = _value(barrier, "h_next", lazy.value, rows)
    return _value(barrier, "h_now", now, rows), lazy


def _batch_shape(U0: np.ndarray, rows: int | None) -> tuple[int, ...]:
    return (U0.shape[0],) if rows is None else (U0.shape[0], rows)


def checked_begin_linearize_batch(
    barrier: Barrier, obs: Any, U0: np.ndarray, rows: int | None = None
) -> LazyLinearization:
    """``barrier.begin_linearize_batch(obs, U0)`` with finite (B,) values ((B, rows) for a vector barrier)."""
    lazy = _call(barrier, "begin_linearize_batch", barrier.begin_linearize_batch, obs, U0)
    _check_lazy(barrier, lazy)
    lazy.value = _vector(barrier, "h_next (batch values)", lazy.value, _batch_shape(U0, rows))
    return lazy


def checked_gradient(barrier: Barrier, lazy: LazyLinearization, shape: tuple[int, ...]) -> np.ndarray:
    """The gradient of a lazy linearization as a finite float64 array of ``shape``."""
    grad = _call(barrier, "the gradient of h_next", lazy.gradient)
    if type(grad) is not np.ndarray or grad.dtype != np.float64 or grad.shape != shape:
        return _vector(barrier, "gradient", grad, shape)
    if len(shape) == 1:
        if not all(map(math.isfinite, grad.tolist())):
            raise BarrierError(f"barrier {barrier.name!r}: gradient returned non-finite values")
    elif not np.isfinite(grad).all():
        raise BarrierError(f"barrier {barrier.name!r}: gradient returned non-finite values")
    return grad


def _check_lazy(barrier: Barrier, lazy: Any) -> None:
    if not isinstance(lazy, LazyLinearization):
        raise BarrierError(
            f"barrier {barrier.name!r}: begin_linearize must return a LazyLinearization, got {type(lazy).__name__}"
        )


def checked_linearize_batch(
    barrier: Barrier, obs: Any, U0: np.ndarray, rows: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """``barrier.linearize_batch(obs, U0)`` as finite (B,) values and (B, n) gradients
    ((B, rows) and (B, rows, n) for a vector barrier)."""
    values, grads = _call(barrier, "linearize_batch", barrier.linearize_batch, obs, U0)
    shape = _batch_shape(U0, rows)
    values = _vector(barrier, "linearize_batch (values)", values, shape)
    grads = _vector(barrier, "linearize_batch (gradients)", grads, shape + (U0.shape[1],))
    return values, grads


def checked_next(barrier: Barrier, obs: Any, u: np.ndarray, rows: int | None = None) -> Any:
    """``barrier.evaluate_next(obs, u)`` for one command (n,) as a finite float ((rows,) for a vector barrier)."""
    return _value(barrier, "evaluate_next", _call(barrier, "evaluate_next", barrier.evaluate_next, obs, u), rows)


def checked_next_batch(barrier: Barrier, obs: Any, U: np.ndarray, rows: int | None = None) -> np.ndarray:
    """``barrier.evaluate_next(obs, U)`` for commands (B, n) as a finite (B,) array ((B, rows) for a vector barrier)."""
    v = _call(barrier, "evaluate_next", barrier.evaluate_next, obs, U)
    return _vector(barrier, "evaluate_next", v, _batch_shape(U, rows))


def checked_affine_rows(barrier: Any, obs: Any, rows: int, n: int) -> tuple[list, list, list]:
    """``barrier.affine_rows(obs)`` as plain lists: h_now (rows,), A (rows × n), c (rows,), all finite.

    Lists, not arrays: the exact-row path of the filter works on a few numbers and
    avoids numpy's per-call overhead.
    """
    h, A, c = _call(barrier, "affine_rows", barrier.affine_rows, obs)
    f64 = np.float64
    fast = (
        type(h) is np.ndarray
        and type(A) is np.ndarray
        and type(c) is np.ndarray
        and h.dtype == f64
        and A.dtype == f64
        and c.dtype == f64
    )
    if not (fast and h.shape == (rows,) and A.shape == (rows, n) and c.shape == (rows,)):
        h = _vector(barrier, "affine_rows (h_now)", h, (rows,))
        A = _vector(barrier, "affine_rows (A)", A, (rows, n))
        c = _vector(barrier, "affine_rows (c)", c, (rows,))
    hl, Al, cl = h.tolist(), A.tolist(), c.tolist()
    total = sum(hl) + sum(cl) + sum(map(sum, Al))
    if total - total != 0.0:  # NaN or inf somewhere
        raise BarrierError(f"barrier {barrier.name!r}: affine_rows returned non-finite values")
    return hl, Al, cl
