"""The cutting-plane engine: one loop for :meth:`SafetyFilter.filter` and :meth:`SafetyFilter.filter_batch`.

For k commands that did not pass at ``ū`` (every array here has a leading k, or
an m × k layout for per-barrier values), the engine repeats:

1. **budget** — once ``time_budget`` is exceeded, the rest goes to the policy;
2. **solve** the QP of each command's cuts (every linearization of the call
   stays as a cut: see :mod:`safefilter.filter.safety_filter`);
3. **restart at the backup** — a command whose QP is INFEASIBLE is linearized
   once at the backup command and, if the backup satisfies the true
   condition, its cuts start again from there (counts as a linearization);
4. **verify** the true (nonlinear) condition at each answer (values already
   known at a linearization point are not evaluated again): PROJECTED when it
   holds within ``tol``. Autograd barriers are checked with their graph kept
   (a lazy linearization, :meth:`Evaluator.verify`);
5. **re-linearize** at the answers that failed, at most ``max_relinearizations``
   times, and go back to 1. At a failed answer the kept graph gives the
   gradient with one backward pass: no point is evaluated twice.

Commands that leave the loop without a verified answer are handed back with a
reason, their last rows and all their cuts, for the infeasibility policy.

The engine talks to the barriers through an :class:`Evaluator` (one command, or
a batch whose rows pair with the observation's robots) and to the solver
through :class:`~safefilter.filter.solving.FilterSolver`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from time import perf_counter
from typing import Any, Protocol

import numpy as np

from safefilter.barriers.checked import (
    checked_begin_linearize,
    checked_begin_linearize_batch,
    checked_gradient,
    checked_linearize,
    checked_linearize_batch,
    checked_next,
    checked_next_batch,
)
from safefilter.filter.rows import cut_rows, tight_barriers
from safefilter.filter.solving import FilterSolver
from safefilter.qp.problem import QPStatus

__all__ = ["Evaluator", "SingleEvaluator", "BatchEvaluator", "EngineSettings", "EngineRun", "run_cuts"]

_INFEASIBLE = QPStatus.INFEASIBLE
_EMPTY = np.empty((0, 0))
_ALL = slice(None)
_count = np.count_nonzero  # of a small bool array: cheaper than its .any() / .all() reductions
_NO_ROWS = np.empty(0, dtype=np.intp)
_NO_ROWS.flags.writeable = False
_RANGE = np.arange(1024, dtype=np.intp)
_RANGE.flags.writeable = False


def _indices(k: int) -> np.ndarray:
    """``arange(k)``, read-only (the engine never writes to its index arrays); a view for small k."""
    return _RANGE[:k] if k <= _RANGE.size else np.arange(k, dtype=np.intp)


def _filled(shape: int | tuple[int, ...], value: float, dtype: Any = np.float64) -> np.ndarray:
    """``np.full`` without its Python-level overhead (this runs for every projected command)."""
    a = np.empty(shape, dtype=dtype)
    a.fill(value)
    return a


class Evaluator(Protocol):
    """How the engine evaluates the barriers: ``rows`` index the caller's commands."""

    def linearize(self, rows: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Values (m, k) and gradients (m, k, n) at the commands U (k, n) of ``rows``."""
        ...

    def evaluate(self, rows: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Values (m, k) at the commands U (k, n) of ``rows``."""
        ...

    def verify(self, rows: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Values (m, k) at the QP's answers U (k, n); may keep what a linearization at the same
        commands needs (the engine linearizes the failing answers next)."""
        ...


class SingleEvaluator:
    """One command, one observation: the barriers' single-command checked calls.

    ``sizes`` holds None per scalar barrier and the row count m per vector barrier;
    values and gradients come out as one row per scalar barrier and m per vector one.

    :meth:`verify` evaluates autograd barriers with their graph kept (a lazy
    linearization): when the answer fails and the engine linearizes at that same
    command, the kept graph gives the gradient with one backward pass and the point
    is not evaluated a second time. Own-gradient barriers are evaluated without
    gradient there (their linearization is eager, so keeping it would cost more).

    With an autograd barrier among them, every value column it computed (and the one the
    filter gives it with :meth:`remember`, h_next at ū) is kept for the call: :meth:`verify` and :meth:`evaluate` at a command
    already evaluated return it without calling the barriers (the slack policy's answer is
    often ū itself, the QP's answer after a restart sometimes too).
    """

    __slots__ = ("barriers", "obs", "sizes", "vector", "seconds", "_kept_u", "_kept", "_memo")

    reuse_verify = True
    """Class switch of the kept verify graph (tests compare both ways)."""

    reuse_values = True
    """Class switch of the per-call value memo (tests compare both ways)."""

    def __init__(self, barriers: Sequence[Any], obs: Any, sizes: Sequence[int | None] | None = None) -> None:
        self.barriers = barriers
        self.obs = obs
        self.sizes = sizes if type(sizes) is tuple else tuple(sizes) if sizes is not None else (None,) * len(barriers)
        self.vector = self.sizes.count(None) != len(self.sizes)
        self.seconds = 0.0
        self._kept_u: np.ndarray | None = None
        self._kept: list = []
        # own-gradient barriers are re-evaluated in microseconds: a memo would cost more than it saves
        autograd = any(not getattr(b, "own_gradient", False) for b in barriers)
        self._memo: dict[bytes, np.ndarray] | None = {} if self.reuse_values and autograd else None

    def remember(self, u: np.ndarray, column: np.ndarray) -> None:
        """Keep the values (m, 1) of every barrier at the command u (n,), evaluated by the caller."""
        if self._memo is not None:
            self._memo[np.asarray(u, dtype=np.float64).tobytes()] = column.copy()

    def _known(self, u: np.ndarray) -> np.ndarray | None:
        """A copy of the kept values (m, 1) at u (callers may write to it), or None."""
        known = self._memo.get(u.tobytes()) if self._memo is not None else None
        return None if known is None else known.copy()

    def _column(self, vals: list) -> np.ndarray:
        """Per-barrier values (floats, or (r,) arrays of vector barriers) as one (m, 1) column."""
        if self.vector:
            return (np.concatenate([np.reshape(v, -1) for v in vals]) if vals else np.empty(0))[:, None]
        return np.array([[v] for v in vals])

    def linearize(self, rows: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = perf_counter()
        u = U[0]
        kept = self._kept if self._kept_u is not None and np.array_equal(self._kept_u, u) else None
        lins = []
        for i, (bar, r) in enumerate(zip(self.barriers, self.sizes)):
            lz = kept[i] if kept is not None else None
            if lz is not None:
                shape = u.shape if r is None else (r, u.shape[0])
                lins.append((lz.value, checked_gradient(bar, lz, shape)))
            else:
                lins.append(checked_linearize(bar, self.obs, u, r))
        self._kept_u, self._kept = None, []  # the graphs are spent
        self.seconds += perf_counter() - t
        if self.vector:
            n = U.shape[1]
            V = np.concatenate([np.reshape(v, -1) for v, _ in lins]) if lins else np.empty(0)
            G = np.concatenate([np.reshape(g, (-1, n)) for _, g in lins]) if lins else np.empty((0, n))
            V, G = V[:, None], G[:, None, :]
        else:
            V, G = np.array([[v] for v, _ in lins]), np.array([[g] for _, g in lins])
        self.remember(u, V)
        return V, G

    def verify(self, rows: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Values (m, 1) at U (1, n), keeping the autograd barriers' graphs for a linearization there."""
        if not self.reuse_verify:
            return self.evaluate(rows, U)
        u = U[0]
        known = self._known(u)
        if known is not None:
            return known
        t = perf_counter()
        obs = self.obs
        vals: list = []
        kept: list[Any] = []
        for bar, r in zip(self.barriers, self.sizes):
            if getattr(bar, "own_gradient", False):
                vals.append(checked_next(bar, obs, u, r))
                kept.append(None)
            else:
                lz = checked_begin_linearize(bar, obs, u, r)
                vals.append(lz.value)
                kept.append(lz)
        self._kept_u, self._kept = u.copy(), kept
        out = self._column(vals)
        self.remember(u, out)
        self.seconds += perf_counter() - t
        return out

    def evaluate(self, rows: np.ndarray, U: np.ndarray) -> np.ndarray:
        known = self._known(U[0])
        if known is not None:
            return known
        t = perf_counter()
        vals = [checked_next(bar, self.obs, U[0], r) for bar, r in zip(self.barriers, self.sizes)]
        out = self._column(vals)
        self.remember(U[0], out)
        self.seconds += perf_counter() - t
        return out


class BatchEvaluator:
    """B commands sharing one observation: each barrier is called once on the whole (B, n)
    batch (rows not asked for sit at ``base``, commands inside the box) and the rows asked
    for are taken out. Row i of the batch pairs with robot i of a B-robot observation.

    The engine's command j is batch row ``index[j]``. :meth:`verify` keeps the autograd
    barriers' graphs of its batch, as :class:`SingleEvaluator` does.
    """

    __slots__ = ("barriers", "obs", "base", "index", "sizes", "seconds", "_kept_full", "_kept")

    reuse_verify = True
    """Class switch of the kept verify graph (tests compare both ways)."""

    def __init__(
        self,
        barriers: Sequence[Any],
        obs: Any,
        base: np.ndarray,
        index: np.ndarray,
        sizes: Sequence[int | None] | None = None,
    ) -> None:
        self.barriers = barriers
        self.obs = obs
        self.base = base
        self.index = index
        self.sizes = tuple(sizes) if sizes is not None else (None,) * len(barriers)
        self.seconds = 0.0
        self._kept_full: np.ndarray | None = None
        self._kept: list = []

    def _full(self, rows: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray | slice]:
        """The batch with the commands U at the rows asked for, and where they sit in it (a slice
        when they are every row in order: then no row is scattered or gathered)."""
        at = self.index[rows]
        B = self.base.shape[0]
        if at.size == B and (B < 2 or _count(at[1:] > at[:-1]) == B - 1):  # every row, in order
            return U.copy(), _ALL
        full = self.base.copy()
        full[at] = U
        return full, at

    def _rows_of(self, parts: list, B: int, n: int | None) -> np.ndarray:
        """Per-barrier (B,)/(B, r) values or (B, n)/(B, r, n) gradients as (m, B[, n])."""
        tail = () if n is None else (n,)
        m = sum(1 if r is None else r for r in self.sizes)
        out = np.empty((m, B) + tail)
        i = 0
        for a, r in zip(parts, self.sizes):
            if r is None:
                out[i] = a
                i += 1
            else:
                out[i : i + r] = np.moveaxis(np.reshape(a, (B, r) + tail), 1, 0)
                i += r
        return out

    def linearize(self, rows: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = perf_counter()
        full, at = self._full(rows, U)
        B, n = full.shape
        kept = self._kept if self._kept_full is not None and np.array_equal(self._kept_full[at], U) else None
        vals, grads = [], []
        for i, (bar, r) in enumerate(zip(self.barriers, self.sizes)):
            lz = kept[i] if kept is not None else None
            if lz is not None:  # the verify pass at these commands kept its graph
                v, g = lz.value, checked_gradient(bar, lz, (B, n) if r is None else (B, r, n))
            else:
                v, g = checked_linearize_batch(bar, self.obs, full, r)
            vals.append(v)
            grads.append(g)
        if kept is not None:
            self._kept_full, self._kept = None, []
        V, G = self._rows_of(vals, B, None), self._rows_of(grads, B, n)
        self.seconds += perf_counter() - t
        return V[:, at], G[:, at]

    def verify(self, rows: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Values (m, k) at the answers U (k, n), keeping the autograd barriers' graphs of the batch."""
        if not self.reuse_verify:
            return self.evaluate(rows, U)
        t = perf_counter()
        full, at = self._full(rows, U)
        B = full.shape[0]
        vals: list = []
        kept: list[Any] = []
        for bar, r in zip(self.barriers, self.sizes):
            if getattr(bar, "own_gradient", False):
                vals.append(checked_next_batch(bar, self.obs, full, r))
                kept.append(None)
            else:
                lz = checked_begin_linearize_batch(bar, self.obs, full, r)
                vals.append(lz.value)
                kept.append(lz)
        self._kept_full, self._kept = full, kept
        V = self._rows_of(vals, B, None)
        self.seconds += perf_counter() - t
        return V[:, at]

    def evaluate(self, rows: np.ndarray, U: np.ndarray) -> np.ndarray:
        t = perf_counter()
        full, at = self._full(rows, U)
        B = full.shape[0]
        V = self._rows_of(
            [checked_next_batch(bar, self.obs, full, r) for bar, r in zip(self.barriers, self.sizes)], B, None
        )
        self.seconds += perf_counter() - t
        return V[:, at]


@dataclass(frozen=True, slots=True)
class EngineSettings:
    """The constant pieces of a filter's QPs and loop."""

    P: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    backup: np.ndarray
    tol: float
    max_relinearizations: int
    restart_at_backup: bool
    time_budget: float | None


@dataclass(slots=True)
class EngineRun:
    """What the loop did for k commands (the caller's row i is index i)."""

    U: np.ndarray
    """(k, n) the answers (meaningful where ``projected``)."""
    projected: np.ndarray
    """(k,) bool: verified answers."""
    h_next: np.ndarray
    """(m, k) ``h_next`` at the answers (where projected)."""
    active: np.ndarray
    """(m, k) bool: tight barrier rows at the projected answers."""
    solver_status: np.ndarray
    """(k,) object: each command's last QP status."""
    n_lin: np.ndarray
    """(k,) int: linearizations used."""
    policy_rows: list = field(default_factory=list)
    """Indices of the commands that need the policy, in order."""
    reasons: list = field(default_factory=list)
    """Why, one per policy row."""
    cuts: list = field(default_factory=list)
    """Every cut of the policy rows, in groups (A (g, r, n), b (g, r)) in the order of ``policy_rows``;
    the last m cuts of a row are its latest linearization."""
    over_budget: bool = False
    qp_s: float = 0.0


def _budget_spent(settings: EngineSettings, t_start: float) -> bool:
    return settings.time_budget is not None and perf_counter() - t_start > settings.time_budget


def run_cuts(
    ev: Evaluator,
    solver: FilterSolver,
    settings: EngineSettings,
    Q: np.ndarray,
    thr: np.ndarray,
    U0: np.ndarray,
    V0: np.ndarray,
    G0: np.ndarray,
    t_start: float,
    *,
    vectorized: bool,
) -> EngineRun:
    """Run the cutting-plane loop for k commands (see the module notes).

    Parameters
    ----------
    ev : Evaluator
    solver : FilterSolver
    settings : EngineSettings
    Q : ndarray, shape (k, n)
        Linear costs ``−W u_nom``.
    thr : ndarray, shape (m, k)
        ``(1 − γ) h_now`` per barrier and command.
    U0, V0, G0 : ndarrays (k, n), (m, k), (m, k, n)
        The first linearization: points, values, gradients.
    t_start : float
        ``perf_counter()`` at the start of the filter call (for the time budget).
    vectorized : bool
        Whether the QPs may be solved as one batch.
    """
    k = U0.shape[0]
    m = thr.shape[0]
    tol, maxr, backup, budget = settings.tol, settings.max_relinearizations, settings.backup, settings.time_budget
    P, lb, ub = settings.P, settings.lb, settings.ub
    ntol = -tol
    run = EngineRun(
        U=U0.copy(),
        projected=np.zeros(k, dtype=bool),
        h_next=_filled((m, k), np.nan),
        active=np.zeros((m, k), dtype=bool),
        solver_status=np.empty(k, dtype=object),  # None-filled
        n_lin=_filled(k, 1, np.int64),
    )
    Ap, bp = cut_rows(V0, G0, thr, U0)
    lin_pt, lin_V = U0.copy(), V0.copy()
    restarted = np.zeros(k, dtype=bool)
    pending = _indices(k)
    whole = True  # pending is every command, in order: index with views, not copies
    n_lin = run.n_lin

    def to_policy(rows: np.ndarray, A: np.ndarray, b: np.ndarray, reasons: list) -> None:
        run.policy_rows += rows.tolist()
        run.reasons += reasons
        if rows.size:
            run.cuts.append((A, b))

    def out_of_time(rows: np.ndarray, A: np.ndarray, b: np.ndarray) -> None:
        run.over_budget = True
        to_policy(
            rows,
            A,
            b,
            [f"time budget of {budget:g} s exhausted after {c} linearization(s)" for c in n_lin[rows].tolist()],
        )

    while pending.size:
        if budget is not None and _budget_spent(settings, t_start):
            out_of_time(pending, Ap, bp)
            break
        sel = _ALL if whole else pending
        t = perf_counter()
        X, st, why = solver.solve(P, Q[sel], Ap, bp, lb, ub, vectorized=vectorized)
        run.qp_s += perf_counter() - t
        run.solver_status[sel] = st
        unusable = np.isnan(X[:, 0])
        all_good = not _count(unusable)
        restart = _NO_ROWS
        if not all_good:
            Ar, br = Ap[:0], bp[:0]  # the restarted commands' cuts
            good = ~unusable
            bad_i = np.flatnonzero(~good)
            bad = pending[bad_i]
            cand = np.zeros(bad.size, dtype=bool)
            if settings.restart_at_backup:
                cand = (
                    np.array([st[i] is _INFEASIBLE for i in bad_i.tolist()], dtype=bool)
                    & ~restarted[bad]
                    & (n_lin[bad] <= maxr)
                    & (lin_pt[bad] != backup).any(axis=1)
                )
            if cand.any():
                # the cuts exclude every command in the box; for an h_next that is not concave in u
                # they may also exclude safe ones: start again from the backup command
                rr = bad[cand]
                Vb, Gb = ev.linearize(rr, np.tile(backup, (rr.size, 1)))
                n_lin[rr] += 1
                restarted[rr] = True
                safe = (Vb - thr[:, rr] >= ntol).all(axis=0)
                restart = rr[safe]
                Ar, br = cut_rows(Vb[:, safe], Gb[:, safe], thr[:, restart], backup)
                lin_pt[restart], lin_V[:, restart] = backup, Vb[:, safe]
                unsafe_i = bad_i[cand][~safe]
                to_policy(
                    rr[~safe],
                    Ap[unsafe_i],
                    bp[unsafe_i],
                    [f"{why[i]}; the backup command violates the condition as well" for i in unsafe_i.tolist()],
                )
            other_i = bad_i[~cand]
            to_policy(bad[~cand], Ap[other_i], bp[other_i], [why[i] for i in other_i.tolist()])
            Ap, bp, X = Ap[good], bp[good], X[good]
            whole = False
        rows = pending[good] if not all_good else pending
        rsel = _ALL if whole else rows
        still = _NO_ROWS
        Hx = _EMPTY
        if rows.size:
            run.U[rsel] = X
            same = X == lin_pt[rsel]
            at_lin = same.all(axis=1) if _count(same) else None  # the QP returned the linearization point
            if at_lin is not None and at_lin.any():
                Hx = lin_V[:, rsel].copy()
                if not at_lin.all():
                    Hx[:, ~at_lin] = ev.verify(rows[~at_lin], X[~at_lin])
            else:
                Hx = ev.verify(rows, X)
            run.h_next[:, rsel] = Hx
            holds = Hx - thr[:, rsel] >= ntol
            if _count(holds) == holds.size:  # every answer verified
                if whole:
                    run.projected.fill(True)
                else:
                    run.projected[rows] = True
                run.active[:, rsel] = tight_barriers(Ap, bp, X, m, tol).T
            else:
                verified = holds.all(axis=0)
                done = rows[verified]
                if done.size:
                    run.projected[done] = True
                    run.active[:, done] = tight_barriers(Ap[verified], bp[verified], X[verified], m, tol).T
                still = rows[~verified]
                Ap, bp, Hx = Ap[~verified], bp[~verified], Hx[:, ~verified]
        if still.size:
            exhausted = n_lin[still] > maxr
            if exhausted.any():
                worst = (Hx[:, exhausted] - thr[:, still[exhausted]]).min(axis=0)
                to_policy(
                    still[exhausted],
                    Ap[exhausted],
                    bp[exhausted],
                    [
                        f"the true condition is still violated (worst margin {w:.3g}) after {c} linearization(s)"
                        for w, c in zip(worst.tolist(), n_lin[still[exhausted]].tolist())
                    ],
                )
                still, Ap, bp = still[~exhausted], Ap[~exhausted], bp[~exhausted]
        if still.size == 0 and restart.size == 0:
            break
        if still.size and budget is not None and _budget_spent(settings, t_start):
            out_of_time(still, Ap, bp)
            if restart.size:
                out_of_time(restart, Ar, br)
            break
        if still.size:
            Vn, Gn = ev.linearize(still, run.U[still])
            An, bn = cut_rows(Vn, Gn, thr[:, still], run.U[still])
            Ap, bp = np.concatenate([Ap, An], axis=1), np.concatenate([bp, bn], axis=1)
            n_lin[still] += 1
            lin_pt[still], lin_V[:, still] = run.U[still], Vn
        if restart.size:
            # one cut array per pass: the restarted commands' m cuts are repeated to the others'
            # count (duplicate rows change neither the feasible set nor the solution)
            reps = Ap.shape[1] // m if still.size else 1
            Ar, br = np.tile(Ar, (1, reps, 1)), np.tile(br, (1, reps))
            Ap = np.concatenate([Ap, Ar]) if still.size else Ar
            bp = np.concatenate([bp, br]) if still.size else br
        pending = np.concatenate([still, restart])
        whole = restart.size == 0 and still.size == k  # every command still pending, in order
    return run
