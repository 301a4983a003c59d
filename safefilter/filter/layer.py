"""``SafetyLayer``: the safety filter as a differentiable ``torch.nn.Module``.

For people who train policies *through* the filter (BarrierNet-style): the layer
returns exactly the commands :meth:`SafetyFilter.filter_batch` returns, and its
backward pass differentiates the QP that defines them.

Forward
-------
``layer(u_nom, obs)`` calls ``filter_batch(u_nom, obs)`` (numpy, every status,
policy, verification and tolerance as usual) and returns its commands as a
tensor of ``u_nom``'s dtype. The value is the filter's, bit for bit.

Backward
--------
For each command that the filter **passed** or **projected**, the layer
linearizes every barrier at the returned command ``u*``::

    aᵢ = ∇ᵤ h_next,ᵢ(u*),   bᵢ = (1 − γᵢ) h_now,ᵢ − h_next,ᵢ(u*) + aᵢ · u*

solves the QP ``min ½‖u − u_nom‖²_W  s.t.  A u ≥ b,  u_min ≤ u ≤ u_max`` with the
closed-form solver (:func:`~safefilter.qp.backends.batch.solve_batch`) to find its
active set ``S`` (barrier rows and box sides), and differentiates the KKT system of
``S``::

    u = u_nom + W⁻¹ N_Sᵀ λ,     (N_S W⁻¹ N_Sᵀ) λ = r_S − N_S u_nom

in torch, so gradients reach ``u_nom`` and everything the rows ``(a, b)`` depend
on: a barrier's parameters and the observation tensors it reads. ``aᵢ`` keeps its
graph (``create_graph=True``), so a barrier whose gradient depends on a parameter
passes that dependence on. The forward value stays the filter's: the KKT
expression enters as ``u* + (u_S − u_S.detach())``.

What the gradient is, exactly
-----------------------------
* **Barriers affine in u** (control-affine rows, linear ``h_next``): the rows at
  ``u*`` are the rows of the filter's own QP, so the gradient is the exact
  derivative of the filter's answer wherever the active set does not change
  (checked by :func:`torch.autograd.gradcheck` in the tests).
* **Barriers nonlinear in u**: it is the derivative of the QP linearized at the
  answer — the curvature of ``h_next`` in u (a ``λ ∇²h`` term) is left out, as in
  every one-linearization differentiable safety layer.
* **On the boundary between active sets** the map is not differentiable. A
  constraint counts as active only when its multiplier exceeds ``dual_tol``:
  a weakly active constraint (tight, zero multiplier) is treated as inactive, so
  the gradient is the one-sided derivative of the side on which that constraint
  is slack. For ``u_nom`` exactly on a barrier's boundary, that is the identity
  (the feasible side).
* **Other statuses** (the infeasibility policies' answers: backup, slack, hold;
  barrier errors) are handed on as constants: zero gradient. The statuses of
  the last call are in :attr:`SafetyLayer.last_result`.
* **Own-gradient barriers** (:class:`~safefilter.barriers.GradientBarrier`,
  :class:`~safefilter.barriers.ControlAffineBarrier`, a ``FunctionBarrier``
  with ``grad=``) give numpy rows: constants for the layer, so gradients reach
  only ``u_nom`` through them.

The closed-form solver limits the layer to n ≤ 3 command components (it is
meant for (v, ω) and similar commands).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from safefilter.barriers.checked import checked_h_now_batch
from safefilter.errors import ConfigError, InputError
from safefilter.filter.results import BatchFilterResult, FilterStatus
from safefilter.filter.safety_filter import SafetyFilter
from safefilter.qp.backends.batch import solve_batch
from safefilter.qp.backends.closed_form import MAX_VARIABLES

__all__ = ["SafetyLayer"]

_DIFFERENTIATED = (FilterStatus.PASSED, FilterStatus.PROJECTED)


def _per_row(hn: torch.Tensor, B: int, r: int) -> torch.Tensor:
    """A barrier's ``h_now`` (a scalar, (r,), (B,) or (B, r)) as (B, r)."""
    hn = hn.to(torch.float64)
    if hn.numel() == 1 or tuple(hn.shape) == (r,):
        return hn.reshape(1, -1).expand(B, r)
    if hn.numel() == B * r:
        return hn.reshape(B, r)
    raise InputError(f"h_now has shape {tuple(hn.shape)}; expected a scalar, ({r},), ({B},) or ({B}, {r})")


class SafetyLayer(torch.nn.Module):
    """A :class:`SafetyFilter` as a differentiable layer (see the module notes).

    Parameters
    ----------
    safety_filter : SafetyFilter
        The filter whose answers the layer returns (its barriers, box, weights,
        γ, tolerances and infeasibility policy).
    dual_tol : float
        A constraint of the QP at the answer is differentiated as active when its
        multiplier exceeds this (default 1e-9); smaller multipliers count as zero
        (the one-sided choice of the module notes).

    Attributes
    ----------
    last_result : BatchFilterResult or None
        The filter's result of the last forward call (statuses, margins, timings).

    Examples
    --------
    >>> import torch
    >>> from safefilter import FunctionBarrier, SafetyFilter
    >>> wall = FunctionBarrier(h_now=lambda x: 1.0 - x, h_next=lambda x, u: 1.0 - (x + 0.1 * u[..., 0]),
    ...                        gamma=1.0, name="wall")
    >>> layer = SafetyLayer(SafetyFilter([wall], u_min=[-2.0, -1.0], u_max=[2.0, 1.0]))
    >>> u = torch.tensor([[1.5, 0.3]], dtype=torch.float64, requires_grad=True)
    >>> out = layer(u, 0.9)                 # at x = 0.9 [m] the wall allows v ≤ 1 [m/s]
    >>> out.detach().round(decimals=9).tolist()
    [[1.0, 0.3]]
    >>> out.sum().backward()
    >>> u.grad.tolist()                     # v is pinned by the wall, ω passes through
    [[0.0, 1.0]]
    """

    def __init__(self, safety_filter: SafetyFilter, *, dual_tol: float = 1e-9) -> None:
        super().__init__()
        if not isinstance(safety_filter, SafetyFilter):
            raise ConfigError(f"SafetyLayer wraps a SafetyFilter, got {type(safety_filter).__name__}")
        if safety_filter.n > MAX_VARIABLES:
            raise ConfigError(
                f"SafetyLayer differentiates the closed-form QP, which takes n ≤ {MAX_VARIABLES} "
                f"command components; this filter has n = {safety_filter.n}"
            )
        if not (isinstance(dual_tol, float | int) and dual_tol >= 0 and np.isfinite(dual_tol)):
            raise ConfigError(f"dual_tol must be a finite number ≥ 0, got {dual_tol!r}")
        self.safety_filter = safety_filter
        self.dual_tol = float(dual_tol)
        self.last_result: BatchFilterResult | None = None
        self._W = safety_filter.weights
        self._Winv = torch.from_numpy(np.linalg.inv(self._W))
        self._lb = safety_filter.u_min
        self._ub = safety_filter.u_max

    def extra_repr(self) -> str:
        names = ", ".join(b.name for b in self.safety_filter.barriers)
        return f"barriers=[{names}], n={self.safety_filter.n}"

    # ------------------------------------------------------------------ forward
    def forward(self, u_nom: torch.Tensor, obs: Any) -> torch.Tensor:
        """Filtered commands, differentiable (see the module notes).

        Parameters
        ----------
        u_nom : Tensor, shape (B, n) or (n,)
            Nominal commands (e.g. (v [m/s], ω [rad/s])).
        obs : Any
            What the barriers read, as for :meth:`SafetyFilter.filter_batch`: shared by
            every row, or describing B robots (row i pairs with robot i). Tensors in it
            that require grad receive gradients through autograd barriers.

        Returns
        -------
        Tensor, shape like ``u_nom``
            The filter's commands, in ``u_nom``'s dtype.

        Raises
        ------
        InputError
            On a ``u_nom`` that is not a floating tensor of shape (B, n) or (n,), or
            not finite (the filter's own check).
        """
        if not isinstance(u_nom, torch.Tensor) or not u_nom.dtype.is_floating_point:
            raise InputError(f"u_nom must be a floating torch tensor, got {type(u_nom).__name__}")
        n = self.safety_filter.n
        single = u_nom.ndim == 1
        U = u_nom.reshape(1, -1) if single else u_nom
        if U.ndim != 2 or U.shape[1] != n:
            raise InputError(f"u_nom must have shape (B, {n}) or ({n},), got {tuple(u_nom.shape)}")
        U64 = U.to(torch.float64)
        U_nom_np = U64.detach().cpu().numpy()
        result = self.safety_filter.filter_batch(U_nom_np, obs)
        self.last_result = result
        U_star = torch.from_numpy(result.u.copy())
        mask = np.array([s in _DIFFERENTIATED for s in result.status], dtype=bool)
        if mask.any() and torch.is_grad_enabled():
            U_kkt, rows = self._kkt_commands(U64, U_nom_np, result.u, obs, mask)
            delta = torch.zeros_like(U_star).index_put((torch.from_numpy(rows),), U_kkt - U_kkt.detach())
            U_star = U_star + delta
        out = U_star.to(dtype=u_nom.dtype, device=u_nom.device)
        return out[0] if single else out

    # ------------------------------------------------------------------ backward path
    def _rows_at(self, obs: Any, U_star: np.ndarray) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """Every barrier's rows ``a`` (B, r, n) and ``b`` (B, r) linearized at ``U_star``, with graphs."""
        B = U_star.shape[0]
        A_parts: list[torch.Tensor] = []
        b_parts: list[torch.Tensor] = []
        for bar in self.safety_filter.barriers:
            r = bar.size if bar.row_names is not None else None
            factor = 1.0 - bar.gamma
            if bar.own_gradient:
                V, G = bar.linearize_batch(obs, U_star)
                V = np.asarray(V, dtype=np.float64).reshape(B, -1)
                G = np.asarray(G, dtype=np.float64).reshape(B, V.shape[1], -1)
                Hn = checked_h_now_batch(bar, obs, B, r).reshape(B, -1)
                a = torch.from_numpy(G)
                b = torch.from_numpy(factor * Hn - V + np.einsum("brn,bn->br", G, U_star))
            else:
                Ut = torch.from_numpy(U_star.copy()).to(bar.dtype).requires_grad_(True)
                with torch.enable_grad():
                    h = bar.h_next(obs, Ut)
                    h = h.to(torch.float64).reshape(B, -1)
                    cols = []
                    for j in range(h.shape[1]):
                        if h.requires_grad:
                            (g,) = torch.autograd.grad(h[:, j].sum(), Ut, create_graph=True, allow_unused=True)
                        else:
                            g = None
                        cols.append(torch.zeros(B, U_star.shape[1], dtype=torch.float64) if g is None else g)
                    a = torch.stack(cols, dim=1).to(torch.float64)
                    hn = _per_row(bar.h_now_tensor(obs), B, h.shape[1])
                    const_u = torch.from_numpy(U_star)
                    b = factor * hn - h + (a * const_u[:, None, :]).sum(-1)
            A_parts.append(a)
            b_parts.append(b)
        return A_parts, b_parts

    def _kkt_commands(
        self, U64: torch.Tensor, U_nom_np: np.ndarray, U_star: np.ndarray, obs: Any, mask: np.ndarray
    ) -> tuple[torch.Tensor, np.ndarray]:
        """The KKT expression of the active set at ``U_star`` for the rows in ``mask``: (k, n) and the row indices."""
        B, n = U_star.shape
        A_parts, b_parts = self._rows_at(obs, U_star)
        rows = np.flatnonzero(mask)
        k = rows.size
        idx_t = torch.from_numpy(rows)
        A = torch.cat(A_parts, dim=1)[idx_t] if A_parts else torch.zeros(k, 0, n, dtype=torch.float64)
        b = torch.cat(b_parts, dim=1)[idx_t] if b_parts else torch.zeros(k, 0, dtype=torch.float64)
        M = A.shape[1]
        W = self._W
        A_np = A.detach().numpy()
        b_np = b.detach().numpy()
        # the answer satisfies the true condition within the filter's tol: loosen the rows by as
        # much, so that the QP at the answer is never infeasible by rounding
        b_np = b_np - self.safety_filter.tol * (1.0 + np.abs(b_np))
        sol = solve_batch(W, -(U_nom_np[rows] @ W), A_np, b_np, self._lb, self._ub)
        ok = sol.ok
        if not ok.all():  # no QP at the answer (a degenerate row): those commands stay constants
            keep = np.flatnonzero(ok)
            rows, A, b, ok = rows[keep], A[torch.from_numpy(keep)], b[torch.from_numpy(keep)], ok[keep]
            sol_rows, sol_box = sol.duals_rows[keep], sol.duals_box[keep]
            k = rows.size
            idx_t = torch.from_numpy(rows)
        else:
            sol_rows, sol_box = sol.duals_rows, sol.duals_box
        active_rows = sol_rows > self.dual_tol
        upper = sol_box > self.dual_tol
        lower = sol_box < -self.dual_tol
        # the constraint list of each problem: M barrier rows, n lower sides, n upper sides, one zero pad
        eye = torch.eye(n, dtype=torch.float64)
        N_all = torch.cat(
            [A, eye.expand(k, n, n), -eye.expand(k, n, n), torch.zeros(k, 1, n, dtype=torch.float64)], dim=1
        )
        lb = torch.from_numpy(np.where(np.isfinite(self._lb), self._lb, 0.0))
        ub = torch.from_numpy(np.where(np.isfinite(self._ub), self._ub, 0.0))
        r_all = torch.cat([b, lb.expand(k, n), -ub.expand(k, n), torch.zeros(k, 1, dtype=torch.float64)], dim=1)
        chosen = np.concatenate([active_rows, lower, upper], axis=1)  # (k, M + 2n)
        pad = M + 2 * n
        sel = np.full((k, n), pad, dtype=np.int64)
        slot = np.zeros((k, n), dtype=bool)
        for i in range(k):
            idx = np.flatnonzero(chosen[i])[:n]  # the closed-form active set is independent: ≤ n
            sel[i, : idx.size] = idx
            slot[i, : idx.size] = True
        sel_t = torch.from_numpy(sel)
        N = N_all.gather(1, sel_t[:, :, None].expand(k, n, n))  # (k, n, n), zero rows in empty slots
        r = r_all.gather(1, sel_t)  # (k, n)
        Winv = self._Winv
        u0 = U64[idx_t]
        NWi = N @ Winv  # (k, n, n)
        G = NWi @ N.transpose(1, 2) + torch.diag_embed(torch.from_numpy((~slot).astype(np.float64)))
        rhs = r - (N @ u0[:, :, None])[..., 0]
        lam_t = torch.linalg.solve(G, rhs[:, :, None])[..., 0]
        U_kkt = u0 + (NWi.transpose(1, 2) @ lam_t[:, :, None])[..., 0]
        return U_kkt, rows
