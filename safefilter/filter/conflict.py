"""Why a filter QP is infeasible: an irreducible infeasible subset of its constraints.

The filter's QP asks for a command ``u`` with the barrier rows ``A u ≥ b`` and the
actuator box ``lb ≤ u ≤ ub``. When no such ``u`` exists, :func:`find_conflict` names
a set of rows and box sides that cannot hold together while any smaller part of it
can — an *irreducible infeasible subset* (IIS) — so a result can say *which*
barriers fight each other or the box.

Feasibility and the tolerance
-----------------------------
Each constraint ``a · u ≥ β`` (a row, or a box side: ``u_j ≥ lb_j`` is ``e_j · u ≥ lb_j``,
``u_j ≤ ub_j`` is ``−e_j · u ≥ −ub_j``) gets the scale ``s = ‖a‖₂ + |β|``; a set of
constraints is *feasible* when some ``u`` violates none of them by more than
``tol · s``::

    min_u  max_i (β_i − a_i · u) / s_i  ≤  tol

The left side is an LP (variables ``u`` free and ``t ≥ 0``: minimise ``t`` subject to
``a_i · u / s_i + t ≥ β_i / s_i``), always feasible and bounded, solved by HiGHS; the
decision uses the violation recomputed at the LP's point, so "feasible" always comes
with a witness ``u``. Near-degenerate systems (violation ``≤ tol`` scaled, e.g. two
rows that just touch) count as feasible. The measure is relative for large rows
(``tol · ‖a‖``, ``tol · |β|``) and absolute for small ones.

Algorithm
---------
1. Test the whole system; feasible → ``None``.
2. Farkas step: the dual of that LP is ``max ĥ · y`` over ``y ≥ 0``, ``Ĝᵀ y = 0``,
   ``Σ y = 1`` (rows normalised by ``s``): a Farkas certificate of infeasibility. Its
   optimal vertex (HiGHS returns a basic solution) is a minimal positive dependency
   of the rows, and its support is an IIS in exact arithmetic (at most n + 1
   constraints). The support is re-tested; should rounding leave it feasible, the
   whole system is used instead.
3. Deletion filter: for each member in turn, drop it and re-test; if the rest is
   still infeasible it stays dropped, otherwise the member is kept. Every kept
   member made the then-current set feasible when dropped, and subsets of feasible
   sets are feasible, so each proper subset of the final set is feasible: the
   result is irreducible (with respect to the tolerance above) whatever the
   rounding in step 2.

The set is *irreducible* (no member can go), not necessarily of minimum size among
all conflicts (finding that is NP-hard in general); with n command components it
has at most n + 1 members after step 2 whenever the certificate is clean.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog

__all__ = ["Conflict", "PendingConflict", "find_conflict"]

_LP_OPTIONS = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}
"""HiGHS tolerances (on rows normalised to ``‖a‖ + |β| = 1``), below the default ``tol``."""


def _join(items: Sequence[str]) -> str:
    """``a``, ``a and b``, ``a, b and c``."""
    if len(items) <= 1:
        return "".join(items)
    return ", ".join(items[:-1]) + " and " + items[-1]


def _num(x: float) -> str:
    """A bound as written in a box side: ``1``, ``-0.8``, ``1.5``."""
    return f"{float(x) + 0.0:g}"


@dataclass(frozen=True, slots=True)
class Conflict:
    """An irreducible infeasible subset of a filter QP's constraints.

    Together these rows and box sides admit no command ``u``; without any one of
    them, the rest do (see :mod:`safefilter.filter.conflict` for the tolerance).

    Attributes
    ----------
    rows : tuple of int
        Indices (ascending) of the conflicting rows of ``A u ≥ b``.
    barriers : tuple of str
        The barrier names of those rows, deduplicated in row order (a barrier with
        several linearizations in the set appears once).
    box : tuple of str
        The conflicting box sides, e.g. ``"u[0] ≤ 1"`` or ``"v ≥ -0.8"`` (bounds in the
        command's units), ordered by component, lower before upper.
    box_sides : tuple of (int, str)
        The same sides machine-readably: ``(component, "lb" | "ub")``.

    Examples
    --------
    >>> str(Conflict(rows=(0, 1), barriers=("wall", "speed"), box=("u[0] ≤ 1",), box_sides=((0, "ub"),)))
    "infeasible: 'wall' and 'speed' conflict with u[0] ≤ 1"
    """

    rows: tuple[int, ...]
    barriers: tuple[str, ...]
    box: tuple[str, ...]
    box_sides: tuple[tuple[int, str], ...] = ()

    def __str__(self) -> str:
        """One line: ``infeasible: 'wall' and 'speed' conflict with u[0] ≤ 1``."""
        names = [f"'{name}'" for name in self.barriers]
        if names and self.box:
            verb = "conflicts" if len(names) == 1 else "conflict"
            return f"infeasible: {_join(names)} {verb} with {_join(self.box)}"
        if len(names) > 1:
            return f"infeasible: {_join(names)} conflict"
        if names:
            if len(self.rows) > 1:
                return f"infeasible: {names[0]} conflicts with itself ({len(self.rows)} linearizations)"
            return f"infeasible: {names[0]} cannot be satisfied"
        if self.box:
            return f"infeasible: {_join(self.box)} conflict"
        return "infeasible"


def _violation(G: np.ndarray, h: np.ndarray, members: np.ndarray) -> tuple[float, np.ndarray]:
    """Smallest worst violation of the normalised constraints ``G[members] u ≥ h[members]``.

    Returns the violation recomputed at the LP's point (≥ 0, in units of the scale
    ``s``) and the LP's dual weights ``y ≥ 0`` per member (the Farkas certificate
    when the violation is positive).
    """
    if members.size == 0:
        return 0.0, np.zeros(0)
    Gs, hs = G[members], h[members]
    k, n = Gs.shape
    c = np.zeros(n + 1)
    c[-1] = 1.0
    # a·u + t ≥ β  ⇔  −a·u − t ≤ −β
    A_ub = np.hstack([-Gs, -np.ones((k, 1))])
    bounds = [(None, None)] * n + [(0.0, None)]
    res = linprog(c, A_ub=A_ub, b_ub=-hs, bounds=bounds, method="highs", options=_LP_OPTIONS)
    if res.status != 0 or res.x is None:
        raise RuntimeError(f"find_conflict: the feasibility LP failed ({res.message})")
    u = res.x[:n]
    worst = float(np.max(hs - Gs @ u)) if k else 0.0
    y = np.maximum(-np.asarray(res.ineqlin.marginals, dtype=float), 0.0)
    return max(worst, 0.0), y


def find_conflict(
    A: np.ndarray,
    b: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    row_names: Sequence[str],
    *,
    components: Sequence[str] | None = None,
    tol: float = 1e-9,
) -> Conflict | None:
    """An irreducible infeasible subset of ``A u ≥ b``, ``lb ≤ u ≤ ub``, or None if feasible.

    Parameters
    ----------
    A : ndarray, shape (r, n)
        Barrier rows (``∇h_next`` per row, units of h per unit of each command component).
    b : ndarray, shape (r,)
        Right-hand sides [units of h]. A ``-inf`` entry is no constraint; a ``+inf``
        entry is a row no ``u`` satisfies (reported alone).
    lb, ub : ndarray, shape (n,)
        The actuator box [command units]; infinite entries (``-inf`` in ``lb``,
        ``+inf`` in ``ub``) are no constraint.
    row_names : sequence of str, length r
        The barrier each row belongs to; names may repeat (several linearizations
        of one barrier).
    components : sequence of str, length n, optional
        Names of the command components for the box sides (``"v ≥ -0.8"``);
        default ``u[j]`` (``"u[0] ≥ -0.8"``).
    tol : float
        Feasibility tolerance, relative to each constraint's scale ``‖a‖₂ + |β|``
        (see the module notes): a set counts as feasible when some ``u`` violates
        none of its constraints by more than ``tol`` scaled.

    Returns
    -------
    Conflict or None
        None when the whole system is feasible within ``tol``; otherwise a set of
        rows and box sides that is infeasible while each proper subset is feasible.

    Raises
    ------
    ValueError
        On mismatched shapes, NaN, non-finite ``A``, ``lb = +inf`` or ``ub = -inf``.
    RuntimeError
        If HiGHS fails on a feasibility LP (only on numerically hopeless input).

    Examples
    --------
    >>> c = find_conflict(np.array([[1.0], [-1.0]]), np.array([1.0, 0.0]), np.array([-np.inf]), np.array([np.inf]), ["go", "stop"])
    >>> c.rows, str(c)
    ((0, 1), "infeasible: 'go' and 'stop' conflict")
    >>> print(find_conflict(np.array([[1.0, 0.0]]), np.array([2.0]), np.array([-1.0, -1.0]), np.array([1.0, 1.0]), ["wall"], components=("v", "omega")))
    infeasible: 'wall' conflicts with v ≤ 1
    """
    A = np.asarray(A, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    lb = np.asarray(lb, dtype=np.float64)
    ub = np.asarray(ub, dtype=np.float64)
    if A.ndim != 2:
        raise ValueError(f"A must be 2-D (r, n), got shape {A.shape}")
    r, n = A.shape
    if b.shape != (r,) or lb.shape != (n,) or ub.shape != (n,):
        raise ValueError(
            f"shapes: A {A.shape}, b {b.shape}, lb {lb.shape}, ub {ub.shape}; need (r, n), (r,), (n,), (n,)"
        )
    names = [str(x) for x in row_names]
    if len(names) != r:
        raise ValueError(f"row_names has {len(names)} names for {r} rows")
    comps = [f"u[{j}]" for j in range(n)] if components is None else [str(x) for x in components]
    if len(comps) != n:
        raise ValueError(f"components has {len(comps)} names for {n} command components")
    if not np.all(np.isfinite(A)):
        raise ValueError("A must be finite")
    if np.isnan(b).any() or np.isnan(lb).any() or np.isnan(ub).any():
        raise ValueError("b, lb and ub must not be NaN")
    if np.isposinf(lb).any() or np.isneginf(ub).any():
        raise ValueError("lb = +inf or ub = -inf is not a box")

    impossible = np.flatnonzero(np.isposinf(b))
    if impossible.size:
        i = int(impossible[0])
        return Conflict(rows=(i,), barriers=(names[i],), box=())

    # Every constraint as g·u ≥ h: the finite rows, then the finite box sides.
    # kinds[k] = (row index, -1, "") for a row, (-1, j, "lb" | "ub") for a box side.
    G_parts: list[np.ndarray] = []
    h_parts: list[float] = []
    kinds: list[tuple[int, int, str]] = []
    for i in range(r):
        if np.isfinite(b[i]):
            G_parts.append(A[i])
            h_parts.append(float(b[i]))
            kinds.append((i, -1, ""))
    eye = np.eye(n)
    for j in range(n):
        if np.isfinite(lb[j]):
            G_parts.append(eye[j])
            h_parts.append(float(lb[j]))
            kinds.append((-1, j, "lb"))
        if np.isfinite(ub[j]):
            G_parts.append(-eye[j])
            h_parts.append(-float(ub[j]))
            kinds.append((-1, j, "ub"))
    if not kinds:
        return None
    G = np.vstack(G_parts)
    h = np.asarray(h_parts)
    scale = np.linalg.norm(G, axis=1) + np.abs(h)
    keep = scale > 0.0  # 0·u ≥ 0 holds for every u
    G = G[keep] / scale[keep, None]
    h = h[keep] / scale[keep]
    kinds = [kd for kd, k in zip(kinds, keep) if k]

    everything = np.arange(len(kinds))
    worst, y = _violation(G, h, everything)
    if worst <= tol:
        return None

    # Farkas step: the support of the certificate, if it is infeasible on its own.
    support = everything[y > 1e-9 * max(float(y.max(initial=0.0)), 1e-300)]
    members = support if support.size and _violation(G, h, support)[0] > tol else everything

    # Deletion filter.
    for k in list(members):
        rest = members[members != k]
        if _violation(G, h, rest)[0] > tol:
            members = rest

    chosen = sorted(kinds[int(k)] for k in members)
    rows = tuple(i for i, _, _ in chosen if i >= 0)
    sides = sorted(((j, side) for i, j, side in chosen if i < 0), key=lambda js: (js[0], js[1] != "lb"))
    barriers = tuple(dict.fromkeys(names[i] for i in rows))
    box = tuple(f"{comps[j]} ≥ {_num(lb[j])}" if side == "lb" else f"{comps[j]} ≤ {_num(ub[j])}" for j, side in sides)
    return Conflict(rows=rows, barriers=barriers, box=box, box_sides=tuple(sides))


@dataclass(frozen=True, slots=True)
class PendingConflict:
    """The data of an infeasible QP, kept so that :func:`find_conflict` runs only when a result's
    ``conflict`` is read (a few LPs: milliseconds, too much for every infeasible control step)."""

    A: np.ndarray
    b: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    row_names: tuple[str, ...]

    def resolve(self) -> Conflict | None:
        """:func:`find_conflict` on the kept rows (None when they turn out feasible within its tolerance)."""
        return find_conflict(self.A, self.b, self.lb, self.ub, self.row_names)
