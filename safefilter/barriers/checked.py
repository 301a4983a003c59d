"""Checked calls: the only way the filter and the planners talk to a barrier.

Every function here calls one barrier method, turns any exception into a
:class:`~safefilter.errors.BarrierError` chained from the original (naming the
barrier and the method), and checks that every output is finite and of the
expected shape: a float for one command, a float64 array (B,) or (B, n) for a
batch. A :class:`~safefilter.errors.BarrierError` raised by the barrier itself
passes through unchanged.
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
    "check_tensor_shape",
]


# ----------------------------------------------------------------------------------
def check_tensor_shape(barrier: Barrier, what: str, h: Any, shape: tuple[int, ...]) -> None:
    if not isinstance(h, torch.Tensor):
        raise BarrierError(f"barrier {barrier.name!r}: {what} must return a torch tensor, got {type(h).__name__}")
    if tuple(h.shape) != shape:
        raise BarrierError(f"barrier {barrier.name!r}: {what} returned shape {tuple(h.shape)}, expected {shape}")


def _call(barrier: Barrier, what: str, fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)``; any exception but a BarrierError becomes a BarrierError naming ``what``."""
    try:
        return fn(*args)
    except BarrierError:
        raise
    except Exception as exc:
        raise BarrierError(f"barrier {barrier.name!r} raised in {what}: {type(exc).__name__}: {exc}") from exc


def _value_and_grad(barrier: Barrier, obs: Any, u0: np.ndarray) -> tuple[Any, Any]:
    lin = barrier.linearize(obs, u0)
    return lin.value, lin.grad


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


def checked_h_now(barrier: Barrier, obs: Any) -> float:
    """``barrier.h_now(obs)`` as a finite float."""
    v = _call(barrier, "h_now", barrier.h_now, obs)
    return _scalar(barrier, "h_now", v)


def checked_h_now_batch(barrier: Barrier, obs: Any, batch: int) -> np.ndarray:
    """``barrier.h_now(obs)`` as a finite (B,) array (a scalar is shared by every row)."""
    v = _call(barrier, "h_now", barrier.h_now, obs)
    return _vector(barrier, "h_now", v, (batch,), broadcast=True)


def checked_linearize(barrier: Barrier, obs: Any, u0: np.ndarray) -> tuple[float, np.ndarray]:
    """``barrier.linearize(obs, u0)`` as (finite float, finite float64 (n,) gradient)."""
    value, grad = _call(barrier, "linearize", _value_and_grad, barrier, obs, u0)
    value = _scalar(barrier, "linearize (value)", value)
    if type(grad) is not np.ndarray or grad.dtype != np.float64 or grad.shape != u0.shape:
        grad = _vector(barrier, "linearize (gradient)", grad, u0.shape)
    elif not all(map(math.isfinite, grad.tolist())):
        raise BarrierError(f"barrier {barrier.name!r}: linearize (gradient) returned non-finite values")
    return value, grad


def checked_begin_linearize(barrier: Barrier, obs: Any, u0: np.ndarray) -> LazyLinearization:
    """``barrier.begin_linearize(obs, u0)`` with a finite float value (the gradient: :func:`checked_gradient`)."""
    lazy = _call(barrier, "h_next (begin_linearize)", barrier.begin_linearize, obs, u0)
    _check_lazy(barrier, lazy)
    lazy.value = _scalar(barrier, "h_next", lazy.value)
    return lazy


def checked_begin_linearize_with_now(barrier: Barrier, obs: Any, u0: np.ndarray) -> tuple[float, LazyLinearization]:
    """``barrier.begin_linearize_with_now(obs, u0)`` as (finite h_now, lazy linearization with a finite value).

    The default :meth:`~safefilter.barriers.Barrier.begin_linearize_with_now` makes two
    checked calls itself (h_now, then the lazy linearization), so its errors name those.
    """
    now, lazy = _call(barrier, "begin_linearize_with_now", barrier.begin_linearize_with_now, obs, u0)
    _check_lazy(barrier, lazy)
    lazy.value = _scalar(barrier, "h_next", lazy.value)
    return _scalar(barrier, "h_now", now), lazy


def checked_begin_linearize_batch(barrier: Barrier, obs: Any, U0: np.ndarray) -> LazyLinearization:
    """``barrier.begin_linearize_batch(obs, U0)`` with finite (B,) values."""
    lazy = _call(barrier, "begin_linearize_batch", barrier.begin_linearize_batch, obs, U0)
    _check_lazy(barrier, lazy)
    lazy.value = _vector(barrier, "h_next (batch values)", lazy.value, (U0.shape[0],))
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


def checked_linearize_batch(barrier: Barrier, obs: Any, U0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``barrier.linearize_batch(obs, U0)`` as finite (B,) values and (B, n) gradients."""
    values, grads = _call(barrier, "linearize_batch", barrier.linearize_batch, obs, U0)
    values = _vector(barrier, "linearize_batch (values)", values, (U0.shape[0],))
    grads = _vector(barrier, "linearize_batch (gradients)", grads, U0.shape)
    return values, grads


def checked_next(barrier: Barrier, obs: Any, u: np.ndarray) -> float:
    """``barrier.evaluate_next(obs, u)`` for one command (n,) as a finite float."""
    v = _call(barrier, "evaluate_next", barrier.evaluate_next, obs, u)
    return _scalar(barrier, "evaluate_next", v)


def checked_next_batch(barrier: Barrier, obs: Any, U: np.ndarray) -> np.ndarray:
    """``barrier.evaluate_next(obs, U)`` for commands (B, n) as a finite (B,) array."""
    v = _call(barrier, "evaluate_next", barrier.evaluate_next, obs, U)
    return _vector(barrier, "evaluate_next", v, (U.shape[0],))
