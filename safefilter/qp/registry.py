"""Solver registry: backend name → factory of a stateful solver object.

Backends are objects (not bare functions) because OSQP and Clarabel keep their
factorization alive between calls of the same shape and are *updated* rather
than set up anew. A backend is registered with the Python package it needs (or
a tuple of them, e.g. ``("qpsolvers", "daqp")``); it shows up in
:func:`available_solvers` only when every one of them can be found
(``importlib.util.find_spec``: nothing is imported).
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
    requires: str | tuple[str, ...] | None  # importable module name(s), or None for pure numpy
    pip_name: str | None  # what to pip install (None with a tuple: not on PyPI)


SOLVERS: dict[str, _Entry] = {}


def register_solver(
    name: str,
    factory: Callable[..., QPBackend],
    *,
    requires: str | tuple[str, ...] | None = None,
    pip_name: str | None = None,
) -> None:
    """Add a backend to the registry (third-party backends may call this too).

    ``requires``: the top-level module the backend needs, or a tuple of them (all
    must be findable); ``pip_name``: what to ``pip install`` (default: ``requires``
    when it is one module name).
    """
    if pip_name is None and isinstance(requires, str):
        pip_name = requires
    SOLVERS[name] = _Entry(factory=factory, requires=requires, pip_name=pip_name)


def _importable(module: str | tuple[str, ...] | None) -> bool:
    if isinstance(module, tuple):
        return all(_importable(m) for m in module)
    return module is None or importlib.util.find_spec(module) is not None


def available_solvers() -> list[str]:
    """Names of the registered backends whose package(s) can be imported."""
    found: dict[str | None, bool] = {}  # each module looked up once per call

    def ok(module: str | None) -> bool:
        if module not in found:
            found[module] = _importable(module)
        return found[module]

    return [
        name
        for name, e in SOLVERS.items()
        if (all(ok(m) for m in e.requires) if isinstance(e.requires, tuple) else ok(e.requires))
    ]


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
        if isinstance(entry.requires, tuple):
            missing = [m for m in entry.requires if not _importable(m)]
            how = f"pip install {entry.pip_name}" if entry.pip_name else "not on PyPI, build it from source"
            raise SolverNotFoundError(f"QP solver {name!r} needs the Python module(s) {missing} ({how})")
        raise SolverNotFoundError(
            f"QP solver {name!r} needs the package {entry.pip_name!r}: pip install {entry.pip_name}"
        )
    return entry.factory(**options)


def solve_qp(qp: QP, solver: str = "closed_form", **options) -> QPSolution:
    """Solve ``qp`` once with a fresh backend (convenience; filters keep their own)."""
    return make_solver(solver, **options).solve(qp)
