"""The barrier protocol, its linearization, and the checks every barrier call goes through.

A barrier ``h`` says how safe the robot is: ``h ≥ 0`` safe, ``h < 0`` unsafe.
For an observation ``obs`` (whatever the barrier needs: a state vector, an
elevation patch, a dict ...) it gives

* ``h_now(obs)``: the value at the current state, and
* ``h_next(obs, u)``: the value at the state the command ``u`` leads to, for a
  torch tensor ``u`` of shape ``(..., n)``, returning shape ``(...)``.

Discrete-time condition
-----------------------
The safety filter asks every barrier for

    h_next(u) ≥ (1 − γ) · h_now,        γ ∈ (0, 1].

If ``h_now ≥ 0`` this gives ``h_next ≥ 0``, so the safe set ``{h ≥ 0}`` is
forward invariant; if the robot is already unsafe (``h_now < 0``) it asks for
``h`` to recover at least geometrically. ``γ = 1`` only asks ``h_next ≥ 0``;
a small γ lets ``h`` decay slowly towards the boundary. The T-CBF paper writes
the condition as ``h_{t+1} + α(h_t) ≥ 0`` with ``0 ≤ α < 1``; taken literally,
that allows ``h_{t+1} = −α h_t < 0`` from a safe state, i.e. it leaves the safe
set, so this library uses the standard form above (which is the paper's with
``α(h) = −(1 − γ) h``).

Linearization
-------------
Around a command ``u0`` the condition becomes one linear row of the QP::

    ∇h_next(u0) · u  ≥  (1 − γ) h_now − h_next(u0) + ∇h_next(u0) · u0

:meth:`Barrier.linearize` returns ``h_next(u0)`` and ``∇h_next(u0)``, by torch
autograd unless a subclass supplies its own gradient (then it overrides
:meth:`Barrier.linearize`, :meth:`Barrier.evaluate_next` and, for batches,
:meth:`Barrier.linearize_batch` / :meth:`Barrier.evaluate_next` on ``(B, n)``,
and never touches torch — the fast path).

Lazy linearization (what the filter calls)
------------------------------------------
The filter first needs only the *value* ``h_next(u0)``: when the nominal
command already satisfies every condition it is returned without a QP, and
the gradient is never used. :meth:`Barrier.begin_linearize` therefore returns
a :class:`LazyLinearization`: the value now, the gradient on demand. The
autograd default runs the forward pass with the graph kept and the backward
pass only when :meth:`LazyLinearization.gradient` is called, so a command that
passes costs one forward instead of forward + backward, and one that needs a
QP costs exactly what :meth:`Barrier.linearize` costs. A barrier that overrides
:meth:`Barrier.linearize` (its own gradient) is called eagerly.
:meth:`Barrier.begin_linearize_with_now` gives ``h_now`` and the lazy
linearization together; its default calls the two methods one after the other,
and a barrier whose two evaluations can share a pass (one batched network call
on a GPU, a shared patch extraction) overrides it.

Checks
------
The filter never calls a barrier directly: it goes through the ``checked_*``
functions below, which turn any exception into a :class:`BarrierError` chained
from the original and check that every output is finite and of the right shape.
:func:`check_barrier` is a public checker for plug-ins (value/gradient
consistency against finite differences, batch against single calls).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from safefilter.errors import BarrierError, ConfigError

__all__ = [
    "Barrier",
    "Linearization",
    "LazyLinearization",
    "check_gamma",
    "check_barrier",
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
]


@dataclass(slots=True)
class Linearization:
    """First-order model of ``h_next`` around a command ``u0``.

    Attributes
    ----------
    value : float
        ``h_next(obs, u0)``.
    grad : ndarray, shape (n,), float64
        ``∂h_next/∂u`` at ``u0`` [h per unit of each command component].
    """

    value: float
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

    def __init__(self, value: Any, grad: np.ndarray | None = None, grad_fn: Any = None) -> None:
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
            self._grad = self._grad_fn()
            self._grad_fn = None  # drop the graph
        return self._grad


def check_gamma(gamma: Any, name: str = "barrier") -> float:
    """Return ``gamma`` as a float after checking it lies in (0, 1].

    Raises
    ------
    ConfigError
        If ``gamma`` is not a real number in (0, 1].
    """
    try:
        g = float(gamma)
    except (TypeError, ValueError):
        raise ConfigError(f"barrier {name!r}: gamma must be a number in (0, 1], got {gamma!r}") from None
    if not (0.0 < g <= 1.0):  # also rejects NaN
        raise ConfigError(f"barrier {name!r}: gamma must lie in (0, 1], got {gamma!r}")
    return g


class Barrier(ABC):
    """A control barrier function over commands (``h ≥ 0`` is safe).

    Subclasses implement :meth:`h_now` and :meth:`h_next`; the default
    :meth:`linearize`, :meth:`linearize_batch` and :meth:`evaluate_next` use
    torch autograd on :meth:`h_next`. A barrier with its own (numpy) gradient
    overrides those three instead and may leave :meth:`h_next` as a torch
    reference implementation.

    Parameters
    ----------
    name : str
        Unique name inside one filter (results are keyed by it).
    gamma : float
        Decay rate γ ∈ (0, 1] of the condition ``h_next ≥ (1 − γ) h_now``.
    dtype : torch.dtype
        Dtype of the command tensor handed to :meth:`h_next` by the autograd
        path (float64 by default; a float32 network may ask for float32).
        Values and gradients are always returned as float64.

    Attributes
    ----------
    relaxable : bool
        Whether the ``"slack"`` infeasibility policy may relax this barrier's
        row (default True). A hard constraint — a geofence, a keep-out zone —
        sets it False: the minimum-violation QP then relaxes only the other
        rows, and brakes to the backup command when that is not enough.
    """

    name: str
    gamma: float
    dtype: torch.dtype = torch.float64
    relaxable: bool = True

    def __init__(self, *, name: str, gamma: float, dtype: torch.dtype = torch.float64) -> None:
        if not isinstance(name, str) or not name:
            raise ConfigError(f"a barrier needs a non-empty string name, got {name!r}")
        if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
            raise ConfigError(f"barrier {name!r}: dtype must be a floating torch dtype, got {dtype!r}")
        self.name = name
        self.gamma = check_gamma(gamma, name)
        self.dtype = dtype

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, gamma={self.gamma})"

    # -- what a barrier must provide -------------------------------------------------
    @abstractmethod
    def h_now(self, obs: Any) -> float | torch.Tensor:
        """Barrier value at the current state.

        Returns a float or a 0-d tensor; for an observation that describes B
        robots at once, a (B,) tensor or array.
        """

    @abstractmethod
    def h_next(self, obs: Any, u: torch.Tensor) -> torch.Tensor:
        """Barrier value at the state the command leads to.

        Parameters
        ----------
        obs : Any
            The observation.
        u : Tensor, shape (..., n)
            Commands.

        Returns
        -------
        Tensor, shape (...)
            Differentiable in ``u``.
        """

    # -- autograd defaults -----------------------------------------------------------
    def _command_tensor(self, u: np.ndarray) -> torch.Tensor:
        """A fresh tensor of ``u`` in the barrier's dtype (the cast is done in numpy: cheaper)."""
        np_dtype = _NUMPY_DTYPE.get(self.dtype)
        if np_dtype is None:  # no numpy twin (e.g. bfloat16): cast in torch
            return torch.from_numpy(np.array(u, dtype=np.float64)).to(self.dtype)
        return torch.from_numpy(np.array(u, dtype=np_dtype))

    def linearize(self, obs: Any, u0: np.ndarray) -> Linearization:
        """Value and gradient of :meth:`h_next` at ``u0`` (shape (n,)) by autograd."""
        u = self._command_tensor(u0).requires_grad_(True)
        if torch.is_grad_enabled():
            h = self.h_next(obs, u)
        else:
            with torch.enable_grad():
                h = self.h_next(obs, u)
        _check_tensor_shape(self, "h_next", h, ())
        g = torch.autograd.grad(h, u, allow_unused=True)[0] if h.requires_grad else None
        grad = np.zeros(u.shape[0]) if g is None else g.numpy().astype(np.float64)
        return Linearization(h.item(), grad)

    def linearize_batch(self, obs: Any, U0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Values (B,) and gradients (B, n) of :meth:`h_next` at the rows of ``U0`` (B, n).

        One autograd pass: the gradient of ``sum_i h_next(U0)_i`` with respect to
        ``U0`` has ``∇h_next(U0[i])`` in row ``i`` as long as row ``i`` of the output
        depends only on row ``i`` of the input (true for batched models without
        cross-sample coupling, e.g. no batch norm in training mode).
        """
        U = self._command_tensor(U0).requires_grad_(True)
        with torch.enable_grad():
            h = self.h_next(obs, U)
            _check_tensor_shape(self, "h_next", h, (U.shape[0],))
            if h.requires_grad:
                (g,) = torch.autograd.grad(h.sum(), U, allow_unused=True)
            else:
                g = None
        G = np.zeros(U.shape) if g is None else g.numpy().astype(np.float64)
        return h.detach().numpy().astype(np.float64), G

    # -- lazy linearization (what the filter calls) ----------------------------------
    def _overrides(self, method: str) -> bool:
        """Whether this barrier's class overrides the base method ``method``."""
        return getattr(type(self), method) is not getattr(Barrier, method)

    def begin_linearize(self, obs: Any, u0: np.ndarray) -> LazyLinearization:
        """Value of :meth:`h_next` at ``u0`` (n,) now, its gradient on demand.

        The default keeps the autograd graph of one forward pass and runs the
        backward pass only when the gradient is asked for; a barrier that
        overrides :meth:`linearize` is called eagerly instead.
        """
        if self._overrides("linearize"):
            lin = self.linearize(obs, u0)
            return LazyLinearization(lin.value, grad=lin.grad)
        return self._autograd_begin_linearize(obs, u0)

    def _autograd_begin_linearize(self, obs: Any, u0: np.ndarray) -> LazyLinearization:
        """The autograd implementation of :meth:`begin_linearize`."""
        u = self._command_tensor(u0).requires_grad_(True)
        with torch.enable_grad():
            h = self.h_next(obs, u)
        _check_tensor_shape(self, "h_next", h, ())
        value = h.item()
        if not h.requires_grad:
            return LazyLinearization(value, grad=np.zeros(u.shape[0]))

        def grad() -> np.ndarray:
            (g,) = torch.autograd.grad(h, u, allow_unused=True)
            return np.zeros(u.shape[0]) if g is None else g.numpy().astype(np.float64)

        return LazyLinearization(value, grad_fn=grad)

    def begin_linearize_with_now(self, obs: Any, u0: np.ndarray) -> tuple[float | torch.Tensor, LazyLinearization]:
        """``(h_now(obs), begin_linearize(obs, u0))``.

        Override when the two can share work (e.g. one batched network pass on
        a GPU). On one CPU thread a batch of 2 through a convolutional network
        costs about as much as two batches of 1, so the default does not batch.
        """
        return self.h_now(obs), self.begin_linearize(obs, u0)

    def begin_linearize_batch(self, obs: Any, U0: np.ndarray) -> LazyLinearization:
        """Values (B,) of :meth:`h_next` at the rows of ``U0`` (B, n) now, gradients (B, n) on demand.

        Same conditions as :meth:`linearize_batch`; a barrier that overrides
        :meth:`linearize_batch` is called eagerly.
        """
        if self._overrides("linearize_batch"):
            values, grads = self.linearize_batch(obs, U0)
            return LazyLinearization(values, grad=grads)
        return self._autograd_begin_linearize_batch(obs, U0)

    def _autograd_begin_linearize_batch(self, obs: Any, U0: np.ndarray) -> LazyLinearization:
        """The autograd implementation of :meth:`begin_linearize_batch`."""
        U = self._command_tensor(U0).requires_grad_(True)
        with torch.enable_grad():
            h = self.h_next(obs, U)
        _check_tensor_shape(self, "h_next", h, (U.shape[0],))
        values = h.detach().numpy().astype(np.float64)
        if not h.requires_grad:
            return LazyLinearization(values, grad=np.zeros(U.shape))

        def grad() -> np.ndarray:
            (g,) = torch.autograd.grad(h.sum(), U, allow_unused=True)
            return np.zeros(U.shape) if g is None else g.numpy().astype(np.float64)

        return LazyLinearization(values, grad_fn=grad)

    def evaluate_next(self, obs: Any, u: np.ndarray) -> float | np.ndarray:
        """:meth:`h_next` without gradient, for ``u`` of shape (n,) or (B, n).

        Returns a float (one command) or a float64 array of shape (B,).
        """
        u_t = self._command_tensor(u)
        with torch.no_grad():
            h = self.h_next(obs, u_t)
        if not isinstance(h, torch.Tensor):
            return np.asarray(h, dtype=np.float64)
        if u_t.ndim == 1 and h.ndim == 0:
            return h.item()
        return h.numpy().astype(np.float64)


_NUMPY_DTYPE = {torch.float64: np.float64, torch.float32: np.float32, torch.float16: np.float16}


# ----------------------------------------------------------------------------------
# Checked calls: the only way the filter talks to a barrier.
# ----------------------------------------------------------------------------------
def _check_tensor_shape(barrier: Barrier, what: str, h: Any, shape: tuple[int, ...]) -> None:
    if not isinstance(h, torch.Tensor):
        raise BarrierError(
            f"barrier {barrier.name!r}: {what} must return a torch tensor, got {type(h).__name__}"
        )
    if tuple(h.shape) != shape:
        raise BarrierError(
            f"barrier {barrier.name!r}: {what} returned shape {tuple(h.shape)}, expected {shape}"
        )


def _wrap(barrier: Barrier, what: str, exc: Exception) -> BarrierError:
    return BarrierError(f"barrier {barrier.name!r} raised in {what}: {type(exc).__name__}: {exc}")


def _scalar(barrier: Barrier, what: str, v: Any) -> float:
    """A finite Python float from a float / 0-d array / 0-d tensor, else BarrierError."""
    if type(v) is float:
        x = v
    else:
        shape = getattr(v, "shape", ())
        if tuple(shape) != ():
            raise BarrierError(
                f"barrier {barrier.name!r}: {what} returned shape {tuple(shape)}, expected a scalar"
            )
        try:
            x = float(v)
        except (TypeError, ValueError) as exc:
            raise BarrierError(
                f"barrier {barrier.name!r}: {what} returned {type(v).__name__}, not a number"
            ) from exc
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
        raise BarrierError(
            f"barrier {barrier.name!r}: {what} returned {type(v).__name__}, not numbers"
        ) from exc
    if broadcast and a.shape == ():
        a = np.full(shape, float(a))
    if a.shape != shape:
        raise BarrierError(f"barrier {barrier.name!r}: {what} returned shape {a.shape}, expected {shape}")
    if not np.isfinite(a).all():
        raise BarrierError(f"barrier {barrier.name!r}: {what} returned non-finite values")
    return a


def checked_h_now(barrier: Barrier, obs: Any) -> float:
    """``barrier.h_now(obs)`` as a finite float."""
    try:
        v = barrier.h_now(obs)
    except BarrierError:
        raise
    except Exception as exc:
        raise _wrap(barrier, "h_now", exc) from exc
    return _scalar(barrier, "h_now", v)


def checked_h_now_batch(barrier: Barrier, obs: Any, batch: int) -> np.ndarray:
    """``barrier.h_now(obs)`` as a finite (B,) array (a scalar is shared by every row)."""
    try:
        v = barrier.h_now(obs)
    except BarrierError:
        raise
    except Exception as exc:
        raise _wrap(barrier, "h_now", exc) from exc
    return _vector(barrier, "h_now", v, (batch,), broadcast=True)


def checked_linearize(barrier: Barrier, obs: Any, u0: np.ndarray) -> tuple[float, np.ndarray]:
    """``barrier.linearize(obs, u0)`` as (finite float, finite float64 (n,) gradient)."""
    try:
        lin = barrier.linearize(obs, u0)
        value, grad = lin.value, lin.grad
    except BarrierError:
        raise
    except Exception as exc:
        raise _wrap(barrier, "linearize", exc) from exc
    value = _scalar(barrier, "linearize (value)", value)
    if type(grad) is not np.ndarray or grad.dtype != np.float64 or grad.shape != u0.shape:
        grad = _vector(barrier, "linearize (gradient)", grad, u0.shape)
    elif not all(map(math.isfinite, grad.tolist())):
        raise BarrierError(f"barrier {barrier.name!r}: linearize (gradient) returned non-finite values")
    return value, grad


def checked_begin_linearize(barrier: Barrier, obs: Any, u0: np.ndarray) -> LazyLinearization:
    """``barrier.begin_linearize(obs, u0)`` with a finite float value (the gradient: :func:`checked_gradient`)."""
    try:
        lazy = barrier.begin_linearize(obs, u0)
    except BarrierError:
        raise
    except Exception as exc:
        raise _wrap(barrier, "h_next (begin_linearize)", exc) from exc
    _check_lazy(barrier, lazy)
    lazy.value = _scalar(barrier, "h_next", lazy.value)
    return lazy


def checked_begin_linearize_with_now(barrier: Barrier, obs: Any, u0: np.ndarray) -> tuple[float, LazyLinearization]:
    """``barrier.begin_linearize_with_now(obs, u0)`` as (finite h_now, lazy linearization with a finite value).

    Without an override, h_now and the linearization are called (and reported) separately.
    """
    if not barrier._overrides("begin_linearize_with_now"):
        return checked_h_now(barrier, obs), checked_begin_linearize(barrier, obs, u0)
    try:
        now, lazy = barrier.begin_linearize_with_now(obs, u0)
    except BarrierError:
        raise
    except Exception as exc:
        raise _wrap(barrier, "begin_linearize_with_now", exc) from exc
    _check_lazy(barrier, lazy)
    lazy.value = _scalar(barrier, "h_next", lazy.value)
    return _scalar(barrier, "h_now", now), lazy


def checked_begin_linearize_batch(barrier: Barrier, obs: Any, U0: np.ndarray) -> LazyLinearization:
    """``barrier.begin_linearize_batch(obs, U0)`` with finite (B,) values."""
    try:
        lazy = barrier.begin_linearize_batch(obs, U0)
    except BarrierError:
        raise
    except Exception as exc:
        raise _wrap(barrier, "begin_linearize_batch", exc) from exc
    _check_lazy(barrier, lazy)
    lazy.value = _vector(barrier, "h_next (batch values)", lazy.value, (U0.shape[0],))
    return lazy


def checked_gradient(barrier: Barrier, lazy: LazyLinearization, shape: tuple[int, ...]) -> np.ndarray:
    """The gradient of a lazy linearization as a finite float64 array of ``shape``."""
    try:
        grad = lazy.gradient()
    except BarrierError:
        raise
    except Exception as exc:
        raise _wrap(barrier, "the gradient of h_next", exc) from exc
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
    try:
        values, grads = barrier.linearize_batch(obs, U0)
    except BarrierError:
        raise
    except Exception as exc:
        raise _wrap(barrier, "linearize_batch", exc) from exc
    values = _vector(barrier, "linearize_batch (values)", values, (U0.shape[0],))
    grads = _vector(barrier, "linearize_batch (gradients)", grads, U0.shape)
    return values, grads


def checked_next(barrier: Barrier, obs: Any, u: np.ndarray) -> float:
    """``barrier.evaluate_next(obs, u)`` for one command (n,) as a finite float."""
    try:
        v = barrier.evaluate_next(obs, u)
    except BarrierError:
        raise
    except Exception as exc:
        raise _wrap(barrier, "evaluate_next", exc) from exc
    return _scalar(barrier, "evaluate_next", v)


def checked_next_batch(barrier: Barrier, obs: Any, U: np.ndarray) -> np.ndarray:
    """``barrier.evaluate_next(obs, U)`` for commands (B, n) as a finite (B,) array."""
    try:
        v = barrier.evaluate_next(obs, U)
    except BarrierError:
        raise
    except Exception as exc:
        raise _wrap(barrier, "evaluate_next", exc) from exc
    return _vector(barrier, "evaluate_next", v, (U.shape[0],))


# ----------------------------------------------------------------------------------
# Public checker for plug-ins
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

    Checks that ``h_now`` is a finite scalar; ``evaluate_next`` and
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
    checked_h_now(barrier, obs)
    value = checked_next(barrier, obs, u)
    lin_value, grad = checked_linearize(barrier, obs, u)
    if not math.isclose(lin_value, value, rel_tol=rtol, abs_tol=atol):
        raise BarrierError(
            f"barrier {barrier.name!r}: linearize value {lin_value} != evaluate_next {value}"
        )
    now, lazy = checked_begin_linearize_with_now(barrier, obs, u)
    lazy_grad = checked_gradient(barrier, lazy, u.shape)
    if not (
        math.isclose(lazy.value, value, rel_tol=rtol, abs_tol=atol)
        and math.isclose(now, checked_h_now(barrier, obs), rel_tol=rtol, abs_tol=atol)
        and np.allclose(lazy_grad, grad, rtol=rtol, atol=atol)
    ):
        raise BarrierError(
            f"barrier {barrier.name!r}: begin_linearize_with_now (h_now {now}, value {lazy.value}, gradient "
            f"{lazy_grad}) differs from h_now / linearize (value {lin_value}, gradient {grad})"
        )
    fd = np.empty(n)
    for k in range(n):
        du = np.zeros(n)
        du[k] = eps
        fd[k] = (checked_next(barrier, obs, u + du) - checked_next(barrier, obs, u - du)) / (2 * eps)
    if not np.allclose(grad, fd, rtol=rtol, atol=atol):
        raise BarrierError(
            f"barrier {barrier.name!r}: gradient {grad} differs from finite differences {fd}"
        )
    rng = np.random.default_rng(seed)
    U = u + 0.1 * rng.standard_normal((batch_size, n))
    values, grads = checked_linearize_batch(barrier, obs, U)
    next_b = checked_next_batch(barrier, obs, U)
    for i in range(batch_size):
        v_i, g_i = checked_linearize(barrier, obs, U[i])
        if not (
            math.isclose(values[i], v_i, rel_tol=rtol, abs_tol=atol)
            and math.isclose(next_b[i], v_i, rel_tol=rtol, abs_tol=atol)
            and np.allclose(grads[i], g_i, rtol=rtol, atol=atol)
        ):
            raise BarrierError(
                f"barrier {barrier.name!r}: batch row {i} (value {values[i]}, evaluate {next_b[i]}, "
                f"gradient {grads[i]}) differs from the single call (value {v_i}, gradient {g_i})"
            )
