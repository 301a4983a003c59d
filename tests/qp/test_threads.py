"""One filter per thread, every backend: identical answers to a lone run, sys.stdout left as it was."""

from __future__ import annotations

import sys
import threading

import numpy as np
import pytest

from safefilter import FunctionBarrier, SafetyFilter
from safefilter.qp import available_solvers


def _problems(seed: int, n: int = 40) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    return [(rng.uniform(-1.5, 1.5, 2), rng.uniform(-1.0, 1.0, 2)) for _ in range(n)]


def _disc():
    import torch

    c = torch.tensor([0.6, 0.0], dtype=torch.float64)
    return FunctionBarrier(
        h_now=lambda p: float(np.sum((np.asarray(p) - c.numpy()) ** 2) - 0.25),
        h_next=lambda p, u: ((torch.as_tensor(p) + 0.2 * u - c) ** 2).sum(-1) - 0.25,
        gamma=0.5, name="disc",
    )


def _run(solver: str, problems) -> list[np.ndarray]:
    flt = SafetyFilter([_disc()], [-1.0, -1.0], [1.0, 1.0], solver=solver, on_infeasible="slack")
    return [flt.filter(u, p).u for u, p in problems]


def _in_threads(jobs: dict) -> dict:
    """Run every ``jobs[name]()`` in its own thread, all released at once; their results by name
    (the test fails on any exception raised in a thread)."""
    out: dict = {}
    errors: list[BaseException] = []
    start = threading.Barrier(len(jobs))

    def work(name) -> None:
        try:
            start.wait()
            out[name] = jobs[name]()
        except BaseException as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(name,)) for name in jobs]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    return out


@pytest.mark.parametrize("solver", [s for s in available_solvers() if s != "cvxpy"] + ["cvxpy"])
def test_filters_in_threads_match_lone_runs_and_leave_stdout_alone(solver):
    if solver not in available_solvers():
        pytest.skip(f"{solver} not installed")
    before = sys.stdout
    seeds = [0, 1, 2, 3]
    lone = {s: _run(solver, _problems(s)) for s in seeds}
    out = _in_threads({s: (lambda s=s: _run(solver, _problems(s))) for s in seeds})
    assert sys.stdout is before
    for s in seeds:
        np.testing.assert_array_equal(np.array(out[s]), np.array(lone[s]))


def test_the_polish_notice_is_dropped(capfd):
    """An interior optimum (no active set) makes OSQP 1.x print its polish notice; the filter drops it."""
    if "osqp" not in available_solvers():
        pytest.skip("osqp not installed")
    import osqp
    from scipy import sparse

    from safefilter.qp import QP, make_solver

    P, q = np.eye(2), np.array([-0.1, 0.1])
    A, b, lb, ub = np.array([[-1.0, 0.0]]), np.array([-0.5]), np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    raw = osqp.OSQP()  # OSQP alone prints the notice (the reason for the filter)
    raw.setup(sparse.csc_matrix(P), q, sparse.csc_matrix(np.vstack([A, np.eye(2)])),
              np.concatenate([b, lb]), np.concatenate([[np.inf], ub]), verbose=False, polishing=True)
    raw.solve(raise_error=False)
    assert "Polishing not needed" in capfd.readouterr().out
    sol = make_solver("osqp").solve(QP(P, q, A, b, lb, ub))
    np.testing.assert_allclose(sol.x, [0.1, -0.1], atol=1e-7)
    assert "Polishing not needed" not in capfd.readouterr().out


def test_every_backend_at_once_in_threads_matches_its_lone_run():
    """One thread per backend, all solving at the same time: each answers as it does alone."""
    solvers = [s for s in available_solvers() if s != "cvxpy"]
    assert {"closed_form", "osqp", "clarabel"} <= set(solvers)
    before = sys.stdout
    lone = {s: _run(s, _problems(7)) for s in solvers}
    out = _in_threads({s: (lambda s=s: _run(s, _problems(7))) for s in solvers})
    assert sys.stdout is before
    for s in solvers:
        np.testing.assert_array_equal(np.array(out[s]), np.array(lone[s]), err_msg=s)
