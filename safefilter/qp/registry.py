"""Solver registry: backend name → factory of a stateful solver object.

Backends are objects (not bare functions) because OSQP and Clarabel keep their
factorization alive between calls of the same shape and are *updated* rather
than set up anew. A backend is registered with the Python package it needs;
it shows up in :func:`available_solvers` only when that package imports.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from safefilter.errors import SolverNotFoundError
from safefilter.qp.problem import QP, QPSolution

__all__ = ["QPBackend", "register_solver", "available_solvers", "make_solver", "solve_qp", "SOLVERS"]


class QPBackend(Protocol):
    """A stateful QP solver. ``solve`` never returns ``None`` and never raises for an
    infeasible or failed problem: it reports it in ``QPSolution.status``.

    A backend may declare what more it can do as a class attribute
    ``capabilities`` (:class:`~safefilter.qp.capabilities.SolverCapabilities`:
    a variable limit, a plain-list fast path, a vectorized batch solve);
    users query it with :func:`~safefilter.qp.capabilities.capabilities_of`.
    """

    name: str

    def solve(self, qp: QP) -> QPSolution: ...


@dataclass(frozen=True)
class _Entry:
    factory: Callable[..., QPBackend]
    requires: str | None  # importable module name, or None for pure numpy
    pip_name: str | None


SOLVERS: dict[str, _Entry] = {}


def register_solver(
    name: str,
    factory: Callable[..., QPBackend],
    *,
    requires: str | None = None,
    pip_name: str | None = None,
) -> None:
    """Add a backend to the registry (third-party backends may call this too)."""
    SOLVERS[name] = _Entry(factory=factory, requires=requires, pip_name=pip_name or requires)


def _importable(module: str | None) -> bool:
    return module is None or importlib.util.find_spec(module) is not None


def available_solvers() -> list[str]:
    """Names of the registered backends whose package is importable."""
    return [name for name, e in SOLVERS.items() if _importable(e.requires)]


def make_solver(name: str, **options) -> QPBackend:
    """A new backend instance by registry name.

    Raises
    ------
    SolverNotFoundError
        If ``name`` is unknown or its package is not installed (the message says
        what to ``pip install``).
    """
    try:
        entry = SOLVERS[name]
    except KeyError:
        raise SolverNotFoundError(f"unknown QP solver {name!r}; registered: {sorted(SOLVERS)}") from None
    if not _importable(entry.requires):
        raise SolverNotFoundError(
            f"QP solver {name!r} needs the package {entry.pip_name!r}: pip install {entry.pip_name}"
        )
    return entry.factory(**options)


def solve_qp(qp: QP, solver: str = "closed_form", **options) -> QPSolution:
    """Solve ``qp`` once with a fresh backend (convenience; filters keep their own)."""
    return make_solver(solver, **options).solve(qp)
