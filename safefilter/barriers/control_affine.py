"""Textbook control barrier functions: control-affine dynamics, exact rows, high-order CBFs.

For a state ``x`` (d,), dynamics ``ẋ = f(x) + g(x) u`` (``f`` (d,), ``g`` (d, n)),
a barrier ``h(x)`` (safe set ``h ≥ 0``) and a class-K function ``α``, the
continuous-time CBF condition is::

    L_f h(x) + L_g h(x) · u + α(h(x)) ≥ 0,     L_f h = ∇h·f,  L_g h = ∇h·g.

It is **linear in u**: one exact QP row, never re-linearized. In the filter's
terms (:mod:`safefilter.barriers.base`) a :class:`ControlAffineBarrier` is a
barrier with γ = 1 whose "next value" is the condition's left side
``c(x, u) = L_f h + L_g h·u + α(h)``: the filter asks ``c ≥ 0``, its result
reports ``h_now = h(x)`` and ``h_next`` = the result's margin = ``c(x, u) − margin``
(with the sampled-data margin below; ``c`` itself when it is 0) at the returned
command [h units per second].

High-order CBFs (relative degree r ≥ 2)
---------------------------------------
When ``u`` does not appear in ``ḣ`` (a position constraint of a double
integrator), the high-order construction (Xiao & Belta 2019) is used::

    ψ₀ = h,   ψᵢ = ψ̇ᵢ₋₁ + αᵢ(ψᵢ₋₁)   (i = 1 … r−1),
    condition:  L_f ψ_{r−1} + L_g ψ_{r−1} · u + α_r(ψ_{r−1}) ≥ 0.

``ψ̇ᵢ₋₁ = L_f ψᵢ₋₁`` because ``L_g ψᵢ₋₁ = 0`` below the relative degree (checked
at every state: a barrier whose ``L_g ψᵢ`` is not zero there raises a
:class:`~safefilter.errors.BarrierError` naming i). The Lie derivatives come
from torch autograd (``h``, ``f`` and α₁ … α_{r−1} must then be torch
functions; ``g`` and α_r may be numpy). Forward invariance of
``{ψ₀ ≥ 0, …, ψ_{r−1} ≥ 0}`` holds for initial states inside all of them.

Sampled-data margin
-------------------
The condition holds at the instant it is checked; a controller that holds ``u``
for a period ``dt`` (zero-order hold) sees the state move up to
``‖ẋ‖_max · dt`` before the next check, during which ``c(x, u)`` can fall by up
to ``L · ‖ẋ‖_max · dt`` (L: a Lipschitz constant of ``c`` in x). Asking
``c(x, u) ≥ margin`` with ``margin = L · ‖ẋ‖_max · dt``
(:func:`sampled_data_margin`) keeps ``c ≥ 0`` over the whole period, hence the
safe set invariant between samples. ``margin = 0`` (default) is the
continuous-time condition. A constant margin also acts at rest, where the
condition reduces to ``α(h) ≥ margin``: it shrinks the safe set (by
``margin / k`` for ``α(h) = k h``; by ``margin / (k₁k₂)`` for a degree-2 HOCBF
with linear αs). A callable ``margin(x)`` (float or (m,)) gives a state-dependent
bound instead, e.g. one that uses the speed at x rather than the worst case.

Backup command
--------------
The filter's default backup command is zero. For an acceleration- or
torque-commanded system (double integrator, arm) zero coasts rather than
brakes: give the filter a braking ``backup`` where that matters.

Observations
------------
``obs`` is the state: a numpy array or torch tensor of shape (d,), or (B, d) in
:meth:`~safefilter.filter.SafetyFilter.filter_batch` to pair row ``i`` of the
commands with robot ``i``. The rows ``(L_g ψ, L_f ψ + α(ψ) − margin)`` of the
last state are kept (compared by value, so a state array changed in place is
recomputed), so one filter call computes them once.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

from safefilter.barriers.base import GradientBarrier, row_names_of
from safefilter.barriers.linearization import Linearization
from safefilter.errors import BarrierError, ConfigError

__all__ = ["ControlAffineBarrier", "sampled_data_margin"]

Alpha = float | Callable[[Any], Any]

#: Above this many rows a vector h's Jacobian uses one vectorized backward pass
#: (``is_grads_batched``; its first call in a process costs ~1 s of torch set-up),
#: at or below it one backward pass per row.
_BATCHED_JACOBIAN_ROWS = 16

#: |L_g ψᵢ| above this (relative to 1 + |L_f ψᵢ|) below the relative degree is an error.
RELATIVE_DEGREE_TOL = 1e-8


def sampled_data_margin(dt: float, lipschitz: float, max_rate: float) -> float:
    """The margin ``L · ‖ẋ‖_max · dt`` that keeps a CBF condition valid over a hold period.

    Parameters
    ----------
    dt : float
        Control period [s] (the command is held that long).
    lipschitz : float
        A Lipschitz constant L of the condition ``c(x, u)`` in x over the
        operating region [h / s per unit of state].
    max_rate : float
        A bound on ``‖ẋ‖`` over the region and the command box [state units / s].

    Returns
    -------
    float
        The margin [h / s].

    Examples
    --------
    >>> sampled_data_margin(0.05, 2.0, 1.5)
    0.15000000000000002
    """
    for label, v in (("dt", dt), ("lipschitz", lipschitz), ("max_rate", max_rate)):
        if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
            raise ConfigError(f"sampled_data_margin: {label} must be a finite number ≥ 0, got {v!r}")
    return float(lipschitz) * float(max_rate) * float(dt)


def _as_alpha(a: Alpha, label: str, name: str) -> Callable[[Any], Any]:
    if callable(a):
        return a
    try:
        k = float(a)
    except (TypeError, ValueError):
        raise ConfigError(f"barrier {name!r}: {label} must be a positive number or a callable, got {a!r}") from None
    if not (np.isfinite(k) and k > 0):
        raise ConfigError(f"barrier {name!r}: {label} must be a positive number, got {a!r}")
    return lambda h: k * h


def _numpy(v: Any) -> np.ndarray:
    if type(v) is np.ndarray and v.dtype == np.float64:
        return v
    if isinstance(v, torch.Tensor):
        return v.detach().to(torch.float64).numpy()
    return np.asarray(v, dtype=np.float64)


def _shaped(v: Any, shape: tuple[int, ...]) -> np.ndarray:
    """``v`` as a float64 array of ``shape`` (reshaped only when needed)."""
    a = _numpy(v)
    return a if a.shape == shape else a.reshape(shape)


class ControlAffineBarrier(GradientBarrier):
    """A CBF ``h(x)`` on control-affine dynamics ``ẋ = f(x) + g(x) u``: one exact row per call.

    Parameters
    ----------
    h : callable ``(x) -> scalar or (m,)``
        The barrier (safe where ≥ 0).
    f : callable ``(x) -> (d,)``
        Drift [state units / s].
    g : callable ``(x) -> (d, n)``
        Input matrix [state units / s per command unit].

        Callables that autograd differentiates get ``x`` as a float64 torch
        tensor and must be torch code: ``h`` when no ``grad_h`` is given, and
        ``f`` when ``relative_degree ≥ 2``. Every other call (``g`` always,
        ``f`` at relative degree 1, ``h`` and ``grad_h`` with ``grad_h``,
        ``margin``) gets the float64 numpy array. Outputs may be numpy or torch.
    alpha : float, callable, or sequence of them
        Class-K function(s). A number k means ``α(h) = k·h``. For
        ``relative_degree = r`` a sequence gives α₁ … α_r (one value is used
        for every level). α_r receives float64 numpy arrays; α₁ … α_{r−1}
        receive torch tensors (they are differentiated).
    relative_degree : int
        r ≥ 1: 1 is the plain CBF, ≥ 2 the high-order construction.
    name : str
        Unique name inside one filter.
    grad_h : callable ``(x) -> (d,) or (m, d)``, optional
        ∇h(x), so no torch runs on the filter's path (relative degree 1 only).
    rows : int or sequence of str, optional
        For ``h`` returning m values (m obstacles, m limits): a vector barrier,
        one row each, keyed ``"name[row]"`` in results.
    margin : float or callable ``(x) -> float or (m,)``
        Sampled-data margin asked of the condition (``c ≥ margin``, see the
        module notes and :func:`sampled_data_margin`) [h / s]; default 0. A
        callable is evaluated at each state (numpy x); its values must be ≥ 0.
    relaxable : bool
        False: a hard barrier, never relaxed by the slack policy.

    Examples
    --------
    A single integrator ``ẋ = u`` kept left of the wall x₀ = 1 with α(h) = 2h:

    >>> import numpy as np
    >>> from safefilter import SafetyFilter
    >>> wall = ControlAffineBarrier(
    ...     h=lambda x: 1.0 - x[0], f=lambda x: np.zeros(2), g=lambda x: np.eye(2),
    ...     grad_h=lambda x: np.array([-1.0, 0.0]), alpha=2.0, name="wall")
    >>> res = SafetyFilter([wall], [-1, -1], [1, 1]).filter([1.0, 0.0], np.array([0.8, 0.0]))
    >>> res.status.value, res.u.round(6).tolist()      # u₀ ≤ α(h) = 2 · 0.2
    ('projected', [0.4, 0.0])
    """

    def __init__(
        self,
        h: Callable[[Any], Any],
        f: Callable[[Any], Any],
        g: Callable[[Any], Any],
        *,
        alpha: Alpha | Sequence[Alpha] = 1.0,
        relative_degree: int = 1,
        name: str,
        grad_h: Callable[[Any], Any] | None = None,
        rows: int | Sequence[str] | None = None,
        margin: float | Callable[[Any], Any] = 0.0,
        relaxable: bool = True,
    ) -> None:
        super().__init__(name=name, gamma=1.0)
        for label, fn in (("h", h), ("f", f), ("g", g)):
            if not callable(fn):
                raise ConfigError(f"barrier {name!r}: {label} must be callable, got {type(fn).__name__}")
        if grad_h is not None and not callable(grad_h):
            raise ConfigError(f"barrier {name!r}: grad_h must be callable or None, got {type(grad_h).__name__}")
        if (
            isinstance(relative_degree, bool)
            or not isinstance(relative_degree, (int, np.integer))
            or relative_degree < 1
        ):
            raise ConfigError(f"barrier {name!r}: relative_degree must be an integer ≥ 1, got {relative_degree!r}")
        r = int(relative_degree)
        if grad_h is not None and r > 1:
            raise ConfigError(
                f"barrier {name!r}: grad_h is for relative_degree 1; a high-order CBF takes its Lie derivatives "
                "by autograd (write h and f in torch)"
            )
        if isinstance(alpha, (list, tuple)):
            if len(alpha) != r:
                raise ConfigError(f"barrier {name!r}: {len(alpha)} alphas for relative_degree {r}")
            alphas = tuple(_as_alpha(a, f"alpha[{i}]", name) for i, a in enumerate(alpha))
        else:
            alphas = (_as_alpha(alpha, "alpha", name),) * r  # type: ignore[arg-type]
        mg: float | Callable[[Any], Any]
        if callable(margin):
            mg = margin
        else:
            try:
                mg = float(margin)
            except (TypeError, ValueError):
                raise ConfigError(
                    f"barrier {name!r}: margin must be a number ≥ 0 or a callable, got {margin!r}"
                ) from None
            if not (np.isfinite(mg) and mg >= 0):
                raise ConfigError(f"barrier {name!r}: margin must be a finite number ≥ 0, got {margin!r}")
        if not isinstance(relaxable, bool):
            raise ConfigError(f"barrier {name!r}: relaxable must be True or False, got {relaxable!r}")
        self._h, self._f, self._g, self._grad_h = h, f, g, grad_h
        self.alphas = alphas
        self.relative_degree = r
        self.margin = mg
        self.relaxable = relaxable
        self.row_names = row_names_of(rows, name)
        self._key: bytes | None = None
        self._cached: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    exact_rows = True

    def __repr__(self) -> str:
        return f"ControlAffineBarrier(name={self.name!r}, relative_degree={self.relative_degree}, rows={self.size})"

    # -- the rows -------------------------------------------------------------------------
    def _state(self, obs: Any) -> np.ndarray:
        if type(obs) is np.ndarray and obs.dtype == np.float64 and obs.ndim == 1 and obs.shape[0]:
            return obs  # one state, as the filter hands it (the common case)
        x = _numpy(obs)
        if x.ndim not in (1, 2) or x.shape[-1] == 0:
            raise BarrierError(f"barrier {self.name!r}: the state must have shape (d,) or (B, d), got {x.shape}")
        return x

    def rows_at(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(h, A, c)`` at one state x (d,): h (m,), the row ``A`` = L_g ψ (m, n) and
        ``c = L_f ψ + α_r(ψ) − margin`` (m,), so the condition is ``A u + c ≥ 0``."""
        key = x.tobytes()
        if key == self._key and self._cached is not None:
            return self._cached
        m, d = self.size, x.shape[0]
        if self._grad_h is not None:
            hv = _shaped(self._h(x), (m,))
            J = _shaped(self._grad_h(x), (m, d))
            psi = hv
            fx, gx = _shaped(self._f(x), (d,)), _numpy(self._g(x))
        else:
            hv, psi, J, fx, gx = self._autograd_rows(x)
        if gx.ndim != 2 or gx.shape[0] != d:
            raise BarrierError(f"barrier {self.name!r}: g(x) must have shape (d, n) = ({d}, n), got {gx.shape}")
        A = J @ gx
        c = J @ fx + _shaped(self.alphas[-1](psi), (m,))
        if callable(self.margin):
            mx = _numpy(self.margin(x))
            if not (np.all(mx >= 0) and np.all(np.isfinite(mx))):
                raise BarrierError(f"barrier {self.name!r}: margin(x) must be finite and ≥ 0, got {mx.tolist()}")
            c = c - mx
        elif self.margin:
            c = c - self.margin
        # (finiteness is checked by the filter's checked calls)
        self._key, self._cached = key, (hv, A, c)
        return hv, A, c

    def _autograd_rows(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """h (m,), ψ_{r−1} (m,), ∇ψ_{r−1} (m, d), f (d,) and g (d, n) by autograd (h, and f when
        r ≥ 2, get the state as a float64 tensor; g, and f when r = 1, the numpy array)."""
        m, r = self.size, self.relative_degree
        xt = torch.from_numpy(np.array(x, dtype=np.float64)).requires_grad_(True)
        with torch.enable_grad():
            h0 = self._h(xt)
            if not isinstance(h0, torch.Tensor):
                raise BarrierError(
                    f"barrier {self.name!r}: h returned {type(h0).__name__}, not a torch tensor; write h in torch "
                    "for autograd or give grad_h="
                )
            psi = h0 if h0.shape == (m,) else h0.reshape(m)
            fx = self._f(xt) if r > 1 else self._f(x)  # f is differentiated only below the relative degree
            if r > 1 and not isinstance(fx, torch.Tensor):
                raise BarrierError(
                    f"barrier {self.name!r}: f returned {type(fx).__name__}; a high-order CBF needs f in torch"
                )
            gx = _numpy(self._g(x))
            for i in range(1, r):
                J = self._jacobian(psi, xt, create_graph=True)
                self._check_degree(J, fx, gx, x, i - 1)
                psi = J @ fx.reshape(-1) + self.alphas[i - 1](psi)
            J = self._jacobian(psi, xt, create_graph=False)
        return _numpy(h0).reshape(m), _numpy(psi), _numpy(J), _numpy(fx).reshape(x.shape[0]), gx

    def _jacobian(self, psi: torch.Tensor, xt: torch.Tensor, *, create_graph: bool) -> torch.Tensor:
        """∂ψ/∂x (m, d): one backward pass per row, or for more than ``_BATCHED_JACOBIAN_ROWS`` rows
        one vectorized backward pass (``is_grads_batched``) where the graph's operations allow it."""
        m = psi.shape[0]
        if not psi.requires_grad:
            return torch.zeros(m, xt.shape[0], dtype=torch.float64)
        if m > _BATCHED_JACOBIAN_ROWS:
            try:
                (gb,) = torch.autograd.grad(
                    psi,
                    xt,
                    grad_outputs=torch.eye(m, dtype=psi.dtype),
                    retain_graph=True,
                    create_graph=create_graph,
                    allow_unused=True,
                    is_grads_batched=True,
                )
                return torch.zeros(m, xt.shape[0], dtype=torch.float64) if gb is None else gb
            except RuntimeError:  # an operation without a batching rule: row by row
                pass
        if m == 1:  # one row: its gradient without the indexing op (same numbers)
            (g1,) = torch.autograd.grad(
                psi, xt, grad_outputs=torch.ones_like(psi), create_graph=create_graph, allow_unused=True
            )
            return torch.zeros(1, xt.shape[0], dtype=torch.float64) if g1 is None else g1[None]
        rows = []
        for j in range(m):
            keep = create_graph or j < m - 1
            (gj,) = torch.autograd.grad(psi[j], xt, retain_graph=keep, create_graph=create_graph, allow_unused=True)
            rows.append(torch.zeros_like(xt) if gj is None else gj)
        return torch.stack(rows)

    def _check_degree(self, J: torch.Tensor, fx: Any, gx: np.ndarray, x: np.ndarray, i: int) -> None:
        """L_g ψᵢ must vanish below the relative degree."""
        Jn = _numpy(J)
        lg = Jn @ gx
        scale = 1.0 + np.abs(Jn @ _numpy(fx).reshape(-1))[:, None]
        if (np.abs(lg) > RELATIVE_DEGREE_TOL * scale).any():
            raise BarrierError(
                f"barrier {self.name!r}: L_g ψ_{i} = {lg.round(9).tolist()} ≠ 0 at x = {x.tolist()}: the command "
                f"enters at a lower order than relative_degree {self.relative_degree}"
            )

    # -- the barrier contract --------------------------------------------------------------
    def affine_rows(self, obs: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(h, A, c)`` at the state ``obs`` (d,): the condition is ``A u + c ≥ 0`` (see :meth:`rows_at`)."""
        x = self._state(obs)
        if x.ndim != 1:
            raise BarrierError(f"barrier {self.name!r}: affine rows take one state (d,), got {x.shape}")
        return self.rows_at(x)

    def h_now(self, obs: Any) -> float | np.ndarray:
        """``h(x)``: a float (scalar barrier) or (m,); (B,) / (B, m) for B states."""
        x = self._state(obs)
        if x.ndim == 1:
            hv = self.rows_at(x)[0]
        else:
            hv = np.stack([self.rows_at(xi)[0] for xi in x])
        return self._shape_out(hv, x.ndim == 2)

    def _shape_out(self, v: np.ndarray, batch: bool) -> Any:
        if self.row_names is not None:
            return v
        return v[..., 0] if batch else float(v[0])

    def evaluate_next(self, obs: Any, u: np.ndarray) -> float | np.ndarray:
        """The condition value ``c(x, u) = L_f ψ + L_g ψ·u + α(ψ) − margin`` for u (n,) or (B, n)."""
        x = self._state(obs)
        U = np.asarray(u, dtype=np.float64)
        if x.ndim == 1:
            _, A, c = self.rows_at(x)
            out = U @ A.T + c  # (m,) or (B, m)
        else:
            if U.ndim != 2 or U.shape[0] != x.shape[0]:
                raise BarrierError(f"barrier {self.name!r}: {x.shape[0]} states need commands (B, n), got {U.shape}")
            out = np.stack([U[i] @ A.T + c for i, (_, A, c) in enumerate(map(self.rows_at, x))])
        return self._shape_out(out, U.ndim == 2)

    def linearize(self, obs: Any, u0: np.ndarray) -> Linearization:
        """The exact row: value ``c(x, u0)`` and gradient ``L_g ψ`` ((n,) or (m, n))."""
        x = self._state(obs)
        if x.ndim != 1:
            raise BarrierError(f"barrier {self.name!r}: one command needs one state (d,), got {x.shape}")
        _, A, c = self.rows_at(x)
        value = A @ np.asarray(u0, dtype=np.float64) + c
        if self.row_names is None:
            return Linearization(float(value[0]), A[0].copy())
        return Linearization(value, A.copy())

    def linearize_batch(self, obs: Any, U0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Values (B,) / (B, m) and gradients (B, n) / (B, m, n)."""
        x = self._state(obs)
        U = np.asarray(U0, dtype=np.float64)
        B = U.shape[0]
        if x.ndim == 1:
            _, A, c = self.rows_at(x)
            V = U @ A.T + c
            G = np.broadcast_to(A, (B,) + A.shape).copy()
        else:
            if x.shape[0] != B:
                raise BarrierError(f"barrier {self.name!r}: {x.shape[0]} states for {B} commands")
            rows = [self.rows_at(xi) for xi in x]
            V = np.stack([U[i] @ A.T + c for i, (_, A, c) in enumerate(rows)])
            G = np.stack([A for _, A, _ in rows])
        if self.row_names is None:
            return V[:, 0], G[:, 0]
        return V, G

    def h_next(self, obs: Any, u: torch.Tensor) -> torch.Tensor:
        """Torch reference of the condition value (for checks and plots)."""
        x = self._state(obs)
        if x.ndim != 1:
            raise BarrierError(f"barrier {self.name!r}: h_next takes one state (d,), got {x.shape}")
        _, A, c = self.rows_at(x)
        out = u.to(torch.float64) @ torch.from_numpy(A).T + torch.from_numpy(c)
        return out if self.row_names is not None else out[..., 0]
