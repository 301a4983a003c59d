"""The unicycle demo's closed loop: :func:`~safefilter.barriers.analytic.go_to_goal` through a safety filter.

Used by ``examples/unicycle_obstacle.py`` and ``safefilter demo --analytic``:
the unicycle of :mod:`safefilter.barriers.analytic` (one Euler step of
:func:`~safefilter.barriers.analytic.unicycle_step` per control period) drives
towards a goal past an obstacle, its commands filtered or not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from safefilter.barriers.analytic import go_to_goal, unicycle_step

if TYPE_CHECKING:  # pragma: no cover
    from safefilter.filter import SafetyFilter

__all__ = ["UnicycleRun", "simulate_unicycle"]


@dataclass
class UnicycleRun:
    """One closed-loop run of the unicycle demo.

    Attributes
    ----------
    states : ndarray, shape (T + 1, 3)
        States ``(x, y, θ)`` [m, m, rad], the start first.
    commands : ndarray, shape (T, 2)
        Applied commands (filtered when a filter was used).
    nominal : ndarray, shape (T, 2)
        The controller's commands.
    statuses : list of str
        Filter status per step (empty without a filter).
    min_distance : float
        Smallest distance of the robot's centre to the obstacle centre [m].
    goal_distance : float
        Final distance to the goal [m].
    """

    states: np.ndarray
    commands: np.ndarray
    nominal: np.ndarray
    statuses: list[str] = field(default_factory=list)
    min_distance: float = float("nan")
    goal_distance: float = float("nan")


def simulate_unicycle(
    start: Any,
    goal: Any,
    obstacle_center: Any,
    *,
    dt: float,
    steps: int,
    safety_filter: SafetyFilter | None = None,
    goal_tol: float = 0.05,
    controller_kwargs: dict | None = None,
) -> UnicycleRun:
    """Drive the unicycle from ``start`` towards ``goal`` with :func:`go_to_goal`.

    Parameters
    ----------
    start : (3,) array_like
        Initial state [m, m, rad].
    goal : (2,) array_like
        Goal position [m].
    obstacle_center : (2,) array_like
        Centre used for the reported ``min_distance`` [m].
    dt : float
        Step [s].
    steps : int
        Maximum number of steps; the run stops earlier within ``goal_tol`` [m] of the goal.
    safety_filter : SafetyFilter, optional
        Filters every command with the state as observation; ``None`` drives unfiltered.
    goal_tol : float
        [m].
    controller_kwargs : dict, optional
        Passed to :func:`go_to_goal`.

    Returns
    -------
    UnicycleRun
    """
    state = np.asarray(start, dtype=np.float64).copy()
    goal = np.asarray(goal, dtype=np.float64)
    centre = np.asarray(obstacle_center, dtype=np.float64)
    kwargs = controller_kwargs or {}
    states, commands, nominal, statuses = [state], [], [], []
    for _ in range(steps):
        if math.hypot(*(goal - state[:2])) <= goal_tol:
            break
        u_nom = go_to_goal(state, goal, **kwargs)
        if safety_filter is None:
            u = u_nom
        else:
            res = safety_filter.filter(u_nom, state)
            u = res.u
            statuses.append(res.status.value)
        state = unicycle_step(state, u, dt)
        states.append(state)
        commands.append(u)
        nominal.append(u_nom)
    S = np.array(states)
    return UnicycleRun(
        states=S,
        commands=np.array(commands).reshape(-1, 2),
        nominal=np.array(nominal).reshape(-1, 2),
        statuses=statuses,
        min_distance=float(np.min(np.hypot(S[:, 0] - centre[0], S[:, 1] - centre[1]))),
        goal_distance=float(np.hypot(*(goal - S[-1, :2]))),
    )
