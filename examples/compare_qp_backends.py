"""Run the same episode through every available QP backend and compare commands and solve times.

One closed-loop episode (a go-to-goal controller filtered with the shipped
T-CBF on a generated testbed) is driven by the ``closed_form`` filter. At
every step, the *same* nominal command and the *same* observation also go to
one filter per other available backend (``osqp``, ``clarabel``, ``cvxpy``,
... whatever :func:`safefilter.qp.available_solvers` lists), so all backends
see identical problems even though only the reference drives the robot
(filters that drove themselves would diverge after the first tiny difference
and compare different problems).

Printed per backend: the largest difference of its command from closed_form's
(max |Δu| over all steps), the steps it solved a QP on, its status counts, and
the median and p99 time in QP solves and in the whole filter call.

Run::

    python examples/compare_qp_backends.py
    python examples/compare_qp_backends.py --steps 100
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
import torch

from safefilter import SafetyFilter, SolverNotFoundError
from safefilter.barriers.tcbf.barrier import TCBFBarrier
from safefilter.loop.episode import run_episode
from safefilter.nominal import GoToGoalController
from safefilter.qp import available_solvers
from safefilter.sim import TerrainEnv
from safefilter.terrain import generate

U_MIN = (-0.8, -1.5)  # v [m/s], ω [rad/s]
U_MAX = (1.0, 1.5)
REFERENCE = "closed_form"


class SideBySide:
    """Looks like one SafetyFilter to :func:`run_episode`; runs several on every command.

    The reference filter's result is returned (it drives the robot); every
    filter's command, status and timings are kept in :attr:`log`. The order
    rotates from step to step: the first filter to see an observation also
    pays for the barrier's per-observation preparation (cached in the
    observation), so each backend pays it equally often.
    """

    def __init__(self, filters: dict[str, SafetyFilter], reference: str) -> None:
        self.filters = filters
        self.reference = reference
        self.barriers = filters[reference].barriers
        self.log: dict[str, list[tuple[np.ndarray, str, float, float]]] = {name: [] for name in filters}
        self._turn = 0

    def reset(self) -> None:
        for f in self.filters.values():
            f.reset()

    def filter(self, u_nom: Any, obs: Any):
        out = None
        names = list(self.filters)
        k = self._turn % len(names)
        self._turn += 1
        for name in names[k:] + names[:k]:
            res = self.filters[name].filter(u_nom, obs)
            self.log[name].append((res.u.copy(), res.status.value, res.timings.qp_s, res.timings.total_s))
            if name == self.reference:
                out = res
        return out


def main(argv: list[str] | None = None, *, steps: int | None = 120) -> dict[str, dict]:
    """Returns one dict per backend: ``max_abs_diff``, ``qp_steps``, ``statuses``, timings [ms]."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--difficulty", default="medium", choices=["low", "medium", "high"])
    p.add_argument("--seed", type=int, default=10_000, help="testbed seed")
    p.add_argument("--steps", type=int, default=steps, help="max control steps")
    args = p.parse_args(argv)
    torch.set_num_threads(1)

    barrier = TCBFBarrier.from_file()
    filters = {}
    for name in [REFERENCE] + [s for s in available_solvers() if s != REFERENCE]:
        try:
            # "slack": infeasible steps solve the minimum-violation QP (one more variable), so the
            # comparison covers both QPs the filter solves
            filters[name] = SafetyFilter([barrier], U_MIN, U_MAX, solver=name, on_infeasible="slack")
        except SolverNotFoundError:  # listed but not importable after all
            continue
    side = SideBySide(filters, REFERENCE)
    testbed = generate(args.difficulty, seed=args.seed)
    env = TerrainEnv(heightmap=testbed.heightmap, start=testbed.start, goal=testbed.goal, timeout=30.0)
    result = run_episode(env, GoToGoalController(u_min=U_MIN, u_max=U_MAX), side, seed=0, max_steps=args.steps)

    ref_u = np.array([u for u, *_ in side.log[REFERENCE]])
    print(f"{result.n_steps} steps ({result.event or 'step limit'}), the reference {REFERENCE!r} solved a QP on "
          f"{sum(s != 'passed' for _, s, _, _ in side.log[REFERENCE])} of them")
    head = f"{'backend':<12}{'max |du| vs closed_form':>24}{'QP steps':>10}{'QP median ms':>14}{'QP p99 ms':>11}" \
           f"{'filter median ms':>18}  statuses"
    print(head)
    print("-" * len(head))
    rows = {}
    for name, log in side.log.items():
        u = np.array([x[0] for x in log])
        statuses = [x[1] for x in log]
        qp = np.array([x[2] for x in log])
        total = np.array([x[3] for x in log])
        solved = qp > 0
        counts = {s: statuses.count(s) for s in sorted(set(statuses))}
        row = {
            "max_abs_diff": float(np.max(np.abs(u - ref_u))) if len(u) else 0.0,
            "qp_steps": int(solved.sum()),
            "statuses": counts,
            "qp_median_ms": float(np.median(qp[solved]) * 1e3) if solved.any() else None,
            "qp_p99_ms": float(np.percentile(qp[solved], 99) * 1e3) if solved.any() else None,
            "filter_median_ms": float(np.median(total) * 1e3) if len(total) else None,
        }
        rows[name] = row

        def ms(v):
            return f"{v:.3f}" if v is not None else "-"

        print(f"{name:<12}{row['max_abs_diff']:>24.2e}{row['qp_steps']:>10}{ms(row['qp_median_ms']):>14}"
              f"{ms(row['qp_p99_ms']):>11}{ms(row['filter_median_ms']):>18}  {counts}")
    return rows


if __name__ == "__main__":
    main()
