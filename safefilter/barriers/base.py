"""The barrier contract: autograd barriers and barriers with their own gradient.

A barrier ``h`` says how safe the robot is: ``h ≥ 0`` safe, ``h < 0`` unsafe.
For an observation ``obs`` (whatever the barrier needs: a state vector, an
elevation patch, a dict ...) it gives

* ``h_now(obs)``: the value at the current state, and
* ``h_next(obs, u)``: the value at the state the command ``u`` leads to.

Two kinds, chosen explicitly by the base class (never inferred from which
methods a subclass overrides):

* :class:`Barrier` — **autograd**: implement ``h_now`` and ``h_next(obs, u)``
  on a torch tensor ``u`` of shape ``(..., n)`` returning shape ``(...)``; the
  value, gradient, batch and lazy methods all come from torch autograd.
* :class:`GradientBarrier` — **own gradient** (numpy, no torch on the hot
  path): implement ``h_now``, ``evaluate_next(obs, u)`` (value for ``u`` of
  shape (n,) or (B, n)) and ``linearize(obs, u0)`` (value and gradient);
  ``linearize_batch`` defaults to row-by-row calls. ``h_next`` may stay a
  torch reference implementation.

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

(built in one place, :mod:`safefilter.filter.rows`).

Lazy linearization (what the filter calls)
------------------------------------------
The filter first needs only the *value* ``h_next(u0)``: when the nominal
command already satisfies every condition it is returned without a QP, and
the gradient is never used. :meth:`Barrier.begin_linearize` therefore returns
a :class:`~safefilter.barriers.linearization.LazyLinearization`: the value now,
the gradient on demand. The autograd kind runs the forward pass with the graph
kept and the backward pass only when the gradient is asked for; the
own-gradient kind is called eagerly. :meth:`Barrier.begin_linearize_with_now`
gives ``h_now`` and the lazy linearization together; override it when the two
evaluations can share a pass (one batched network call on a GPU).

Vector barriers
---------------
One barrier object may stand for m rows (m obstacles, m joint limits): give it
``row_names`` (m names; :func:`row_names_of` builds them from an int). Then
``h_now`` returns (m,), ``h_next(obs, u)`` returns (..., m) for u (..., n), and
every value and gradient gains a row axis: values (m,) or (B, m), gradients
(m, n) or (B, m, n). The filter gives each row its own QP row, named
``"name[row]"`` in the result's ``h_now``, ``h_next``, ``margin`` and ``active``.
The autograd path evaluates ``h_next`` once on the command repeated m times
(a (m, n) batch; row j of the output's diagonal is ``h_j``), so one backward
pass gives the whole (m, n) Jacobian; ``h_next`` must therefore broadcast over
leading batch axes and keep its rows independent.

The filter never calls these methods directly: it goes through
:mod:`safefilter.barriers.checked`. :func:`~safefilter.barriers.checker.check_barrier`
is the public checker for plug-ins.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np
import torch

from safefilter.barriers.checked import (
    check_tensor_shape,
    checked_begin_linearize,
    checked_h_now,
)
from safefilter.barriers.linearization import LazyLinearization, Linearization
from safefilter.errors import BarrierError, ConfigError

__all__ = ["Barrier", "GradientBarrier", "Linearization", "LazyLinearization", "check_gamma", "row_names_of"]


def row_names_of(rows: Any, name: str = "barrier") -> tuple[str, ...] | None:
    """The row names of a vector barrier from ``rows``.

    Parameters
    ----------
    rows : None, int or sequence of str
        None: a scalar barrier (returns None). An int m ≥ 1: rows ``"0" … "m-1"``.
        A sequence of unique, non-empty strings: those names.

    Raises
    ------
    ConfigError
        On anything else (m < 1, duplicate or empty names).
    """
    if rows is None:
        return None
    if isinstance(rows, (int, np.integer)) and not isinstance(rows, bool):
        if rows < 1:
            raise ConfigError(f"barrier {name!r}: rows must be ≥ 1, got {rows}")
        return tuple(str(i) for i in range(int(rows)))
    if isinstance(rows, str):
        raise ConfigError(f"barrier {name!r}: rows must be an int or a sequence of names, got the string {rows!r}")
    try:
        names = tuple(rows)
    except TypeError:
        raise ConfigError(f"barrier {name!r}: rows must be None, an int or a sequence of names, got {rows!r}") from None
    if not names or not all(isinstance(r, str) and r for r in names):
        raise ConfigError(f"barrier {name!r}: row names must be non-empty strings, got {names!r}")
    if len(set(names)) != len(names):
        raise ConfigError(f"barrier {name!r}: row names must be unique, got {names!r}")
    return names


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

    Subclasses implement :meth:`h_now` and :meth:`h_next` (torch); every other
    method (values, gradients, batches, lazy linearizations) comes from torch
    autograd on :meth:`h_next`. A barrier with its own (numpy) gradient derives
    from :class:`GradientBarrier` instead.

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
        rows, and the filter verifies the hard barrier's true condition at
        whatever a policy returns, braking to the backup command when it fails.
    own_gradient : bool
        False: values and gradients by autograd on :meth:`h_next`. True
        (:class:`GradientBarrier`, or a :class:`~safefilter.barriers.FunctionBarrier`
        given ``grad=``): :meth:`linearize` / :meth:`linearize_batch` /
        :meth:`evaluate_next` are the barrier's own and are called eagerly.
    row_names : tuple of str or None
        None for a scalar barrier; the m row names of a vector barrier (see the
        module notes).
    exact_rows : bool
        True when ``h_next`` is affine in u and the barrier gives its rows with
        :meth:`affine_rows` (e.g. :class:`~safefilter.barriers.ControlAffineBarrier`):
        a filter whose barriers are all exact solves one QP per projected command
        and verifies it on the same rows, without the cutting-plane loop.
    """

    name: str
    gamma: float
    dtype: torch.dtype = torch.float64
    relaxable: bool = True
    own_gradient: bool = False
    row_names: tuple[str, ...] | None = None
    exact_rows: bool = False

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

    @property
    def size(self) -> int:
        """Number of rows: 1 for a scalar barrier, m for a vector barrier."""
        return 1 if self.row_names is None else len(self.row_names)

    @property
    def row_keys(self) -> tuple[str, ...]:
        """The keys of this barrier's rows in a filter result: ``(name,)`` or ``("name[row]", ...)``."""
        if self.row_names is None:
            return (self.name,)
        return tuple(f"{self.name}[{r}]" for r in self.row_names)

    def affine_rows(self, obs: Any) -> tuple[Any, Any, Any]:
        """``(h_now, A, c)`` with ``h_next(obs, u) = A u + c`` exactly (barriers with ``exact_rows``).

        Shapes: h_now (m,), A (m, n), c (m,), with m = :attr:`size` (1 for a scalar barrier).
        """
        raise BarrierError(f"barrier {self.name!r} ({type(self).__name__}) has no affine rows")

    def _out_shape(self, lead: tuple[int, ...]) -> tuple[int, ...]:
        return lead if self.row_names is None else lead + (len(self.row_names),)

    # -- what a barrier must provide -------------------------------------------------
    @abstractmethod
    def h_now(self, obs: Any) -> float | np.ndarray | torch.Tensor:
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

    def h_now_tensor(self, obs: Any) -> torch.Tensor:
        """:meth:`h_now` as a float64 tensor that keeps whatever autograd graph it has.

        What :class:`~safefilter.filter.layer.SafetyLayer` differentiates the threshold
        ``(1 − γ) h_now`` through. The default wraps :meth:`h_now`'s value (a tensor keeps
        its graph; a float or array is a constant); a barrier whose ``h_now`` detaches on
        purpose overrides it.
        """
        with torch.enable_grad():
            value = self.h_now(obs)
        if isinstance(value, torch.Tensor):
            return value.to(torch.float64)
        return torch.as_tensor(np.asarray(value, dtype=np.float64))

    # -- autograd defaults -----------------------------------------------------------
    def _command_tensor(self, u: np.ndarray) -> torch.Tensor:
        """A fresh tensor of ``u`` in the barrier's dtype (the cast is done in numpy: cheaper)."""
        np_dtype = _NUMPY_DTYPE.get(self.dtype)
        if np_dtype is None:  # no numpy twin (e.g. bfloat16): cast in torch
            return torch.from_numpy(np.array(u, dtype=np.float64)).to(self.dtype)
        return torch.from_numpy(np.array(u, dtype=np_dtype))

    def linearize(self, obs: Any, u0: np.ndarray) -> Linearization:
        """Value and gradient of :meth:`h_next` at ``u0`` (shape (n,)) by autograd."""
        if self.row_names is not None:
            lazy = self._autograd_begin_linearize(obs, u0)
            return Linearization(lazy.value, lazy.gradient())
        u = self._command_tensor(u0).requires_grad_(True)
        if torch.is_grad_enabled():
            h = self.h_next(obs, u)
        else:
            with torch.enable_grad():
                h = self.h_next(obs, u)
        check_tensor_shape(self, "h_next", h, ())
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
        if self.row_names is not None:
            lazy = self._autograd_begin_linearize_batch(obs, U0)
            return lazy.value, lazy.gradient()
        U = self._command_tensor(U0).requires_grad_(True)
        with torch.enable_grad():
            h = self.h_next(obs, U)
            check_tensor_shape(self, "h_next", h, (U.shape[0],))
            if h.requires_grad:
                (g,) = torch.autograd.grad(h.sum(), U, allow_unused=True)
            else:
                g = None
        G = np.zeros(U.shape) if g is None else g.numpy().astype(np.float64)
        return h.detach().numpy().astype(np.float64), G

    # -- lazy linearization (what the filter calls) ----------------------------------
    def begin_linearize(self, obs: Any, u0: np.ndarray) -> LazyLinearization:
        """Value of :meth:`h_next` at ``u0`` (n,) now, its gradient on demand.

        Autograd barriers keep the graph of one forward pass and run the
        backward pass only when the gradient is asked for; own-gradient
        barriers (``own_gradient``) are linearized eagerly.
        """
        if self.own_gradient:
            lin = self.linearize(obs, u0)
            return LazyLinearization(lin.value, grad=lin.grad)
        return self._autograd_begin_linearize(obs, u0)

    def _autograd_begin_linearize(self, obs: Any, u0: np.ndarray) -> LazyLinearization:
        """The autograd implementation of :meth:`begin_linearize`."""
        if self.row_names is not None:
            return self._vector_begin_linearize(obs, np.asarray(u0)[None, :], single=True)
        u = self._command_tensor(u0).requires_grad_(True)
        if torch.is_grad_enabled():  # (entering enable_grad costs more than this check)
            h = self.h_next(obs, u)
        else:
            with torch.enable_grad():
                h = self.h_next(obs, u)
        check_tensor_shape(self, "h_next", h, ())
        value = h.item()
        if not h.requires_grad:
            return LazyLinearization(value, grad=np.zeros(u.shape[0]))

        def grad() -> np.ndarray:
            (g,) = torch.autograd.grad(h, u, allow_unused=True)
            return np.zeros(u.shape[0]) if g is None else g.numpy().astype(np.float64)

        return LazyLinearization(value, grad_fn=grad)

    def begin_linearize_with_now(
        self, obs: Any, u0: np.ndarray
    ) -> tuple[float | np.ndarray | torch.Tensor, LazyLinearization]:
        """``(h_now(obs), begin_linearize(obs, u0))``.

        Override when the two can share work (e.g. one batched network pass on
        a GPU). On one CPU thread a batch of 2 through a convolutional network
        costs about as much as two batches of 1, so the default does not batch;
        it makes the two checked calls itself, so an error names the piece that failed.
        """
        rows = None if self.row_names is None else len(self.row_names)
        return checked_h_now(self, obs, rows), checked_begin_linearize(self, obs, u0, rows)

    def begin_linearize_batch(self, obs: Any, U0: np.ndarray) -> LazyLinearization:
        """Values (B,) of :meth:`h_next` at the rows of ``U0`` (B, n) now, gradients (B, n) on demand.

        Same conditions as :meth:`linearize_batch`; own-gradient barriers are called eagerly.
        """
        if self.own_gradient:
            values, grads = self.linearize_batch(obs, U0)
            return LazyLinearization(values, grad=grads)
        return self._autograd_begin_linearize_batch(obs, U0)

    def _vector_begin_linearize(self, obs: Any, U0: np.ndarray, *, single: bool) -> LazyLinearization:
        """Vector barrier, commands U0 (B, n): ``h_next`` once on U0 repeated m times.

        The output (m, B, m) has ``h_j(U0[b])`` at [j, b, j]; the gradient of the sum of
        that diagonal with respect to the (m, B, n) input has ``∇h_j(U0[b])`` at [j, b].
        Values (B, m), gradients (B, m, n); with ``single`` the leading B = 1 is dropped.
        """
        m = len(self.row_names or ())
        B, n = U0.shape
        U = self._command_tensor(np.broadcast_to(U0, (m, B, n))).requires_grad_(True)
        with torch.enable_grad():
            h = self.h_next(obs, U)
            check_tensor_shape(self, "h_next", h, (m, B, m))
            diag = torch.diagonal(h, dim1=0, dim2=2)  # (B, m)
        values = diag.detach().numpy().astype(np.float64)
        value = values[0] if single else values
        if not h.requires_grad:
            return LazyLinearization(value, grad=np.zeros((m, n) if single else (B, m, n)))

        def grad() -> np.ndarray:
            (g,) = torch.autograd.grad(diag.sum(), U, allow_unused=True)
            G = np.zeros((B, m, n)) if g is None else g.numpy().astype(np.float64).transpose(1, 0, 2)
            return G[0] if single else G

        return LazyLinearization(value, grad_fn=grad)

    def _autograd_begin_linearize_batch(self, obs: Any, U0: np.ndarray) -> LazyLinearization:
        """The autograd implementation of :meth:`begin_linearize_batch`."""
        if self.row_names is not None:
            return self._vector_begin_linearize(obs, np.asarray(U0), single=False)
        U = self._command_tensor(U0).requires_grad_(True)
        with torch.enable_grad():
            h = self.h_next(obs, U)
        check_tensor_shape(self, "h_next", h, (U.shape[0],))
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


class GradientBarrier(Barrier):
    """A barrier with its own gradient: numpy only, no torch on the filter's path.

    Implement :meth:`h_now`, :meth:`evaluate_next` and :meth:`linearize` (and,
    for speed on batches, :meth:`linearize_batch`). :meth:`h_next` is optional:
    a torch reference implementation for checks and plots. Verify a new
    barrier with :func:`~safefilter.barriers.checker.check_barrier`, which
    compares the gradient with finite differences.

    Examples
    --------
    >>> import numpy as np
    >>> from safefilter.barriers import GradientBarrier, Linearization
    >>> class SpeedLimit(GradientBarrier):        # h_next = 1 − v, after one step
    ...     def h_now(self, obs):
    ...         return 1.0
    ...     def evaluate_next(self, obs, u):
    ...         return 1.0 - np.asarray(u)[..., 0]
    ...     def linearize(self, obs, u0):
    ...         return Linearization(1.0 - float(u0[0]), np.array([-1.0, 0.0]))
    >>> from safefilter import SafetyFilter
    >>> SafetyFilter([SpeedLimit(name="v", gamma=1.0)], [-2, -1], [2, 1]).filter([1.5, 0.0], None).u.tolist()
    [1.0, 0.0]
    """

    own_gradient = True

    def h_next(self, obs: Any, u: torch.Tensor) -> torch.Tensor:
        """Torch reference of ``h_next`` (optional for own-gradient barriers)."""
        raise BarrierError(f"barrier {self.name!r} ({type(self).__name__}) has no torch h_next")

    @abstractmethod
    def evaluate_next(self, obs: Any, u: np.ndarray) -> float | np.ndarray:
        """``h_next`` for ``u`` of shape (n,) (a float) or (B, n) (an array (B,))."""

    @abstractmethod
    def linearize(self, obs: Any, u0: np.ndarray) -> Linearization:
        """Value and gradient ``∂h_next/∂u`` (n,) at ``u0`` (n,)."""

    def linearize_batch(self, obs: Any, U0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Values (B,) and gradients (B, n) at the rows of ``U0``; default: :meth:`linearize` row by row.

        Only valid when ``obs`` describes one robot shared by every row; a barrier
        whose observations describe B robots overrides this.
        """
        lins = [self.linearize(obs, row) for row in np.asarray(U0, dtype=np.float64)]
        B, n = np.shape(U0)
        return (
            np.array([np.asarray(lin.value, dtype=np.float64) for lin in lins]).reshape(self._out_shape((B,))),
            np.array([np.asarray(lin.grad, dtype=np.float64) for lin in lins]).reshape(self._out_shape((B,)) + (n,)),
        )
