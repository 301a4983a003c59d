"""QP solve latency of every available backend on safety-filter-sized problems.

Problems: 2 variables u = (v [m/s], ω [rad/s]), cost ‖W(u − u_nom)‖² (P = 2·diag(1, 0.25)),
the V4W box v ∈ [−0.8, 2.1], ω ∈ [−2, 2], and m ∈ {1, 3, 10} barrier-like rows
``a·u ≥ b``. Every call gets perturbed data (u_nom, rows and right-hand sides), so
the "updated" numbers are what a running filter sees: one backend instance, data
changed each call (OSQP and Clarabel update their workspace in place).

Measured, each in this process:

* ``updated``: one instance, ``n_iter`` perturbed problems; median and p99 [µs];
  ratio to ``closed_form`` at the same m. This includes every installed
  ``qpsolvers:<name>`` (DAQP, PIQP, HiGHS, ... through qpsolvers), which sets its
  solver up anew on every call (qpsolvers has no update API), so its number is
  setup + solve, comparable with the ``fresh`` rows of OSQP and Clarabel; they run
  one thread (``threads=1`` for HiGHS, ``num_threads=1`` for PIQP).
* ``fresh`` (OSQP, Clarabel): a new instance per call, i.e. setup + solve; ratio
  to the same backend's updated solve.
* ``batch``: :func:`solve_batch` on B = 1024 problems at once; µs per problem, ratio
  to ``closed_form`` one by one.

Run ``python benchmarks/qp_latency.py [--n-iter N]``; other scripts import :func:`run`.
cvxpy, the qpsolvers solvers and the fresh-setup runs use ``max(20, n_iter // 10)`` solves.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from tqdm import tqdm

from safefilter.qp import QP, available_solvers, make_solver
from safefilter.qp.backends import solve_batch

__all__ = ["run", "main", "make_problems"]

ROWS = (1, 3, 10)
BATCH = 1024
_P = 2.0 * np.diag([1.0, 0.25])
_LB = np.array([-0.8, -2.0])
_UB = np.array([2.1, 2.0])
# keep the qpsolvers solvers that can use threads on one, like every other backend here
_ONE_THREAD = {"qpsolvers:highs": {"threads": 1}, "qpsolvers:piqp": {"num_threads": 1}}


def make_problems(count: int, m: int, *, seed: int = 0) -> list[QP]:
    """``count`` feasible filter-like QPs with 2 variables and ``m`` rows.

    Every problem has a safe command ``u_safe`` (a perturbation of the nominal one,
    inside the box) satisfying all rows with a small margin, so the QP is feasible;
    the nominal command violates some rows (about half of the problems need a
    correction), as in a filter near an obstacle.
    """
    rng = np.random.default_rng(seed)
    a0 = rng.normal(size=(m, 2))
    out = []
    for _ in range(count):
        u_nom = rng.uniform(_LB, _UB)
        u_safe = np.clip(u_nom + rng.normal(scale=0.3, size=2), _LB, _UB)
        A = a0 + 0.1 * rng.normal(size=(m, 2))
        b = A @ u_safe - rng.exponential(0.1, size=m)
        out.append(QP.build(_P, -_P @ u_nom, A, b, _LB, _UB))
    return out


def _stats(seconds: list[float]) -> tuple[float, float]:
    arr = np.asarray(seconds) * 1e6
    return float(np.median(arr)), float(np.percentile(arr, 99))


def _slow(name: str) -> bool:
    """Backends timed on fewer solves: cvxpy and the qpsolvers ones (set up every call)."""
    return name == "cvxpy" or name.startswith("qpsolvers:")


def _time_updated(name: str, problems: list[QP]) -> list[float]:
    backend = make_solver(name, **_ONE_THREAD.get(name, {}))
    backend.solve(problems[0])  # build the workspace (not timed)
    times = []
    for qp in problems:
        t0 = time.perf_counter()
        backend.solve(qp)
        times.append(time.perf_counter() - t0)
    return times


def _time_fresh(name: str, problems: list[QP]) -> list[float]:
    times = []
    for qp in problems:
        t0 = time.perf_counter()
        make_solver(name).solve(qp)
        times.append(time.perf_counter() - t0)
    return times


def _time_batch(problems: list[QP], reps: int) -> list[float]:
    q = np.stack([qp.q for qp in problems])
    A = np.stack([qp.A for qp in problems])
    b = np.stack([qp.b for qp in problems])
    solve_batch(_P, q, A, b, _LB, _UB)  # warm-up (index tables)
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        solve_batch(_P, q, A, b, _LB, _UB)
        times.append((time.perf_counter() - t0) / len(problems))
    return times


def run(n_iter: int = 2000, *, seed: int = 0, progress: bool = True) -> list[dict]:
    """Benchmark every available backend; returns one dict per measurement.

    Parameters
    ----------
    n_iter : int
        Solves per (backend, m) for the fast backends; cvxpy, the qpsolvers solvers
        and the fresh-setup runs use ``max(20, n_iter // 10)``; the batch
        ``max(5, n_iter // 100)`` reps.
    seed : int
        Seed of the problem generator.
    progress : bool
        Show a tqdm bar.

    Returns
    -------
    list of dict
        Keys: ``solver``, ``mode`` ("updated", "fresh", "batch"), ``n``, ``m``,
        ``count`` (timed solves), ``median_us``, ``p99_us`` (per problem for batch),
        ``ratio`` and ``ratio_to`` (what the ratio divides by).
    """
    solvers = available_solvers()
    slow = max(20, n_iter // 10)
    jobs = [(s, "updated", m) for m in ROWS for s in solvers]
    jobs += [(s, "fresh", m) for m in ROWS for s in ("osqp", "clarabel") if s in solvers]
    jobs += [("closed_form", "batch", m) for m in ROWS]
    results: list[dict] = []
    updated: dict[tuple[str, int], float] = {}
    for name, mode, m in tqdm(jobs, desc="qp latency", disable=not progress, leave=False):
        if mode == "batch":
            problems = make_problems(BATCH, m, seed=seed + m)
            times = _time_batch(problems, max(5, n_iter // 100))
        else:
            count = slow if (_slow(name) or mode == "fresh") else n_iter
            problems = make_problems(count, m, seed=seed + m)
            times = (_time_updated if mode == "updated" else _time_fresh)(name, problems)
        med, p99 = _stats(times)
        if mode == "updated":
            updated[(name, m)] = med
            ref = "closed_form updated"
            ratio = med / updated[("closed_form", m)] if ("closed_form", m) in updated else float("nan")
        elif mode == "fresh":
            ref = f"{name} updated"
            ratio = med / updated[(name, m)]
        else:
            ref = "closed_form updated"
            ratio = med / updated[("closed_form", m)]
        results.append(
            dict(
                solver=name, mode=mode, n=2, m=m, count=len(times), median_us=med, p99_us=p99, ratio=ratio, ratio_to=ref
            )
        )
    return results


def _table(results: list[dict]) -> str:
    head = f"{'solver':<20} {'mode':<8} {'m':>3} {'count':>6} {'median µs':>10} {'p99 µs':>10} {'ratio':>8}  ratio to"
    lines = [head, "-" * len(head)]
    for r in results:
        lines.append(
            f"{r['solver']:<20} {r['mode']:<8} {r['m']:>3} {r['count']:>6} {r['median_us']:>10.2f} "
            f"{r['p99_us']:>10.2f} {r['ratio']:>8.2f}  {r['ratio_to']}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-iter", type=int, default=2000, help="solves per backend and row count")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    results = run(args.n_iter, seed=args.seed)
    print(f"QP latency, 2 variables (batch: µs per problem at B = {BATCH})")
    print(_table(results))


if __name__ == "__main__":
    main()
