"""The exact-row path of :meth:`SafetyFilter.filter`: barriers whose ``h_next`` is affine in u.

A barrier with ``exact_rows = True`` (e.g. :class:`~safefilter.barriers.ControlAffineBarrier`)
gives its rows ``h_next(u) = A u + c`` through ``affine_rows(obs)``. When every barrier of
a filter does, the filter needs no cutting planes: ū passes on the rows, or one QP on the
rows gives the answer, checked on the same rows. Everything here works on plain lists (a
few numbers per call: numpy's per-call overhead would dominate).

With many rows (m obstacles) the QP first takes a **working set** (:func:`working_rows`):
a QP over a subset of the rows is a relaxation of the full one, so if its answer satisfies
every row it is the full QP's answer; a violated row sends the call to one solve with all
rows. The result is exact either way.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from operator import mul
from typing import Any

import numpy as np

from safefilter.barriers.checked import checked_affine_rows
from safefilter.filter.solving import FilterSolver
from safefilter.qp.problem import QPStatus

__all__ = ["WORKING_ROWS", "gather_rows", "values_at", "working_rows", "solve_rows"]

#: The exact-row path solves with at most this many rows first (those nearest to ū, every
#: violated one included) and checks every row at the answer; see :func:`working_rows`.
WORKING_ROWS = 8


def gather_rows(barriers: Sequence[Any], sizes: Sequence[int | None], obs: Any, n: int) -> tuple[list, list, list]:
    """Every barrier's checked affine rows, concatenated: h_now (M,), A (M × n), c (M,) as lists."""
    if len(barriers) == 1:
        r = sizes[0]
        return checked_affine_rows(barriers[0], obs, 1 if r is None else r, n)
    H: list = []
    A: list = []
    C: list = []
    for bar, r in zip(barriers, sizes):
        h, a, c = checked_affine_rows(bar, obs, 1 if r is None else r, n)
        H += h
        A += a
        C += c
    return H, A, C


def values_at(A: list, C: list, u: list) -> list:
    """``A u + c`` row by row."""
    if len(u) == 2:
        u0, u1 = u
        return [a[0] * u0 + a[1] * u1 + c for a, c in zip(A, C)]
    return [sum(ai * ui for ai, ui in zip(a, u)) + c for a, c in zip(A, C)]


def solve_rows(
    solver: FilterSolver,
    P: np.ndarray,
    q: list,
    A: list,
    C: list,
    thr: list,
    value: list,
    lb: np.ndarray,
    ub: np.ndarray,
    tol: float,
) -> tuple[list, list, QPStatus, list] | None:
    """The QP ``min ½xᵀPx + qᵀx`` s.t. ``A x + c ≥ thr`` and the box, answered on the exact rows.

    ``value`` holds ``A ū + c`` (it chooses the working set). Returns ``(x, A x + c, status, b)``
    with every row satisfied within ``tol``, or None when the QP failed (an infeasible working
    set means an infeasible full QP) or the answer does not verify.
    """
    b = [r - c for r, c in zip(thr, C)]
    ntol = -tol
    work = working_rows(A, value, thr)
    while True:
        if work is None:
            x, st = solver.solve_lists(P, q, A, b, lb, ub)
        else:
            x, st = solver.solve_lists(P, q, [A[j] for j in work], [b[j] for j in work], lb, ub)
        if x is None:
            return None
        value = values_at(A, C, x)
        if all(v - r >= ntol for v, r in zip(value, thr)):
            return x, value, st, b
        if work is None:
            return None
        work = None  # a row left out is violated at the answer: solve with every row


def working_rows(A: list, value: list, thr: list) -> list | None:
    """The rows of a first QP when there are many exact rows, or None for all of them.

    The rows violated at ū and those whose boundary lies nearest to ū (distance
    ``(value − threshold) / ‖a‖``) go first, at most :data:`WORKING_ROWS` of them (a fixed
    count: iterative backends keep one problem shape and are updated, not set up anew).
    More violated rows than that: all rows at once.
    """
    M = len(A)
    if M <= WORKING_ROWS:
        return None
    dist = []
    for a, v, r in zip(A, value, thr):
        norm = math.sqrt(sum(map(mul, a, a)))  # ‖a‖, summed left to right from 0
        slack = v - r
        dist.append(slack / norm if norm > 0 else (math.inf if slack >= 0 else -math.inf))
    order = sorted(range(M), key=dist.__getitem__)
    if dist[order[WORKING_ROWS]] < 0:  # more violated rows than the working set holds
        return None
    return order[:WORKING_ROWS]
