"""Nominal controllers: what the robot would do without the safety filter.

* :class:`GoalStabilityMPC` — the T-CBF paper's planner: sampling MPC (MPPI)
  on the kinodynamic model with control, goal and stability costs, optionally
  rejecting samples that violate a barrier (the paper's eq. 6c).
* :class:`GoToGoalController` — a pure-pursuit style proportional controller.
* :class:`WMVCTPlanner` — a WM-VCT-style tree search over steering angles.
* :class:`Controller` — the interface they follow; :class:`PlanInfo` — their diagnostics.
* :data:`PLANNERS` — the planner registry (:mod:`safefilter.nominal.registry`):
  name → factory of ``(controller, safety_filter or None)`` for one episode.
"""

from safefilter.nominal.base import ALL_REJECTED_FALLBACKS, Controller, PlanInfo, goal_distance
from safefilter.nominal.costs import COST_TERMS, CostContext, CostWeights, total_cost
from safefilter.nominal.mppi import ALL_REJECTED_POLICIES, BARRIER_MODES, GoalStabilityMPC
from safefilter.nominal.registry import (
    PLANNERS,
    PlannerContext,
    PlannerSpec,
    build_planner,
    planner_available,
    register_planner,
)
from safefilter.nominal.simple import GoToGoalController
from safefilter.nominal.wmvct import WMVCTPlanner

__all__ = [
    "Controller",
    "PlanInfo",
    "ALL_REJECTED_FALLBACKS",
    "goal_distance",
    "CostWeights",
    "CostContext",
    "COST_TERMS",
    "total_cost",
    "GoalStabilityMPC",
    "BARRIER_MODES",
    "ALL_REJECTED_POLICIES",
    "GoToGoalController",
    "WMVCTPlanner",
    "PLANNERS",
    "PlannerContext",
    "PlannerSpec",
    "register_planner",
    "build_planner",
    "planner_available",
]
