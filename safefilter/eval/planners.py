"""The benchmark's planners table: nominal controllers paired with safety filters.

Importing this module registers, into the planner registry
(:data:`safefilter.nominal.registry.PLANNERS`, where ``wmvct`` and ``mppi``
already stand), the planners that build a
:class:`~safefilter.filter.SafetyFilter` or a barrier:

===============  ===============================================================================
``wmvct``        :class:`~safefilter.nominal.WMVCTPlanner`: tree search over 11 steering angles,
                 depth 5, roll/pitch cost above 10°, 0.4 m/s; no filter
``mppi``         :class:`~safefilter.nominal.GoalStabilityMPC` (goal + stability cost, no
                 barrier — the role TAL plays in the paper); no filter
``tcbf``         ``mppi`` filtered by ``SafetyFilter([TCBFBarrier(model)])``
``tcbf_planner`` ``GoalStabilityMPC(barrier=TCBFBarrier(model), barrier_mode="reject")``:
                 the T-CBF condition inside the planner (the paper's own form), checked on
                 the best :data:`TCBF_PLANNER_SAMPLES` samples by cost; no filter
``rollpitch``    ``mppi`` filtered by analytic roll/pitch barriers on the kinodynamic model
                 (:class:`~safefilter.barriers.terrain.RollPitchBarrier`) at the T-CBF label
                 thresholds (:data:`safefilter.data.labels.LABEL_CRITERIA`: 30° roll, 34° pitch)
===============  ===============================================================================

Three more planners are registered for ablations and are not in the default
table (:data:`PLANNER_ORDER`): ``tcbf_learned_dynamics``, ``tcbf`` with the
learned forward model (:func:`~safefilter.dynamics.load_default_dynamics`)
predicting the pose at which ``h_next`` reads its patch (the analytic
:class:`~safefilter.dynamics.KinodynamicModel` does it in ``tcbf``), and
``tcbf_brake``, ``tcbf`` answering infeasible steps by braking, and
``tcbf_geofence``, ``tcbf`` plus a :class:`~safefilter.barriers.WorkspaceBarrier`
keeping the robot's centre :data:`GEOFENCE_MARGIN` inside the map.

The T-CBF ``model`` is the shipped one (:func:`~safefilter.barriers.tcbf.load_default`)
unless :attr:`PlannerContext.tcbf_model` names a saved model; either way the
barrier is :meth:`TCBFBarrier.from_file`, which takes γ from the model's
training config (the γ its CBF loss term was trained for).

Filters use the planner's command box (:data:`COMMAND_BOX`: v ∈ [−0.8, 1.0] m/s,
ω ∈ [−1.5, 1.5] rad/s), the closed-form QP and the :data:`FILTER_POLICY`
infeasibility policy (``"slack"``: the command that violates the barrier rows
least). The paper pauses the robot (``"brake"``); in our closed loop braking
left the robot standing where the barrier was already negative, so it never
recovered and timed out (the demo found the same, see the README).
"""

from __future__ import annotations

from typing import Any

from safefilter.errors import ConfigError
from safefilter.nominal.registry import (
    COMMAND_BOX,
    PLANNERS,
    PlannerContext,
    PlannerSpec,
    build_planner,
    mppi_controller,
    planner_available,
    register_planner,
)

__all__ = [
    "PlannerContext",
    "PlannerSpec",
    "PLANNERS",
    "PLANNER_ORDER",
    "QUICK_PLANNERS",
    "TCBF_PLANNERS",
    "TCBF_PLANNER_SAMPLES",
    "GEOFENCE_MARGIN",
    "COMMAND_BOX",
    "FILTER_POLICY",
    "register_planner",
    "build_planner",
    "planner_available",
]

FILTER_POLICY = "slack"
"""Infeasibility policy of the benchmark's filters (``tcbf``, ``rollpitch``); part of every episode key."""

TCBF_PLANNER_SAMPLES = 48
"""``tcbf_planner`` checks the T-CBF condition on the 48 lowest-cost of MPPI's 800
samples (plus the warm start and the brake sequence) and rejects the rest: a
network pass on all 800 first commands takes over a second a step on one core."""

GEOFENCE_MARGIN = 0.1
"""How far inside the map's edges [m] the ``tcbf_geofence`` planner keeps the robot's centre."""


def _filter(barriers: list, policy: str = FILTER_POLICY) -> Any:
    from safefilter.filter import SafetyFilter

    lo, hi = COMMAND_BOX
    return SafetyFilter(barriers, lo, hi, solver="closed_form", on_infeasible=policy)


def _tcbf_barrier(ctx: PlannerContext, **kwargs: Any) -> Any:
    """The T-CBF barrier of ``ctx.tcbf_model`` or the shipped model (FileFormatError when it is missing)."""
    try:
        from safefilter.barriers.tcbf.barrier import TCBFBarrier
    except ImportError as exc:
        raise ConfigError(f"the T-CBF planners need safefilter.barriers.tcbf.barrier.TCBFBarrier: {exc}") from exc
    from safefilter.barriers.tcbf.io import default_model_path, load_default

    if ctx.tcbf_model is None:
        if not default_model_path().is_file():
            load_default()  # raises the FileFormatError that says how to get a model
        return TCBFBarrier.from_file(default_model_path(), **kwargs)
    return TCBFBarrier.from_file(ctx.tcbf_model, **kwargs)


def _tcbf_learned_dynamics(ctx: PlannerContext) -> Any:
    """The T-CBF barrier predicting the next pose with the shipped learned dynamics model."""
    from safefilter.dynamics.learned import load_default_dynamics

    return _tcbf_barrier(ctx, model_dynamics=load_default_dynamics())


def _geofence(ctx: PlannerContext) -> Any:
    from safefilter.barriers.workspace import WorkspaceBarrier

    if ctx.bounds is None:
        raise ConfigError("the geofence planner needs the testbed's bounds (PlannerContext.bounds)")
    x0, x1, y0, y1 = ctx.bounds
    m = GEOFENCE_MARGIN
    return WorkspaceBarrier((x0 + m, x1 - m, y0 + m, y1 - m))


def _rollpitch_barrier() -> Any:
    from safefilter.barriers.terrain import RollPitchBarrier
    from safefilter.data.labels import LABEL_CRITERIA

    return RollPitchBarrier(roll_max=LABEL_CRITERIA.roll_thresh, pitch_max=LABEL_CRITERIA.pitch_thresh)


register_planner(
    "tcbf", lambda ctx: (mppi_controller(ctx), _filter([_tcbf_barrier(ctx)])), "MPPI filtered by the T-CBF QP"
)
register_planner(
    "tcbf_planner",
    lambda ctx: (
        mppi_controller(ctx, barrier=_tcbf_barrier(ctx), barrier_mode="reject", barrier_samples=TCBF_PLANNER_SAMPLES),
        None,
    ),
    "MPPI rejecting samples that violate the T-CBF condition (the paper's form)",
)
register_planner(
    "tcbf_learned_dynamics",
    lambda ctx: (mppi_controller(ctx), _filter([_tcbf_learned_dynamics(ctx)])),
    "ablation: tcbf with the learned forward model predicting the next pose (not in the default table)",
)
register_planner(
    "tcbf_brake",
    lambda ctx: (mppi_controller(ctx), _filter([_tcbf_barrier(ctx)], policy="brake")),
    "ablation: tcbf answering infeasible steps with the brake policy (the paper pauses the robot)",
)
register_planner(
    "tcbf_geofence",
    lambda ctx: (mppi_controller(ctx), _filter([_tcbf_barrier(ctx), _geofence(ctx)])),
    "ablation: tcbf plus a geofence barrier keeping the robot 0.1 m inside the map",
)
register_planner(
    "rollpitch",
    lambda ctx: (mppi_controller(ctx), _filter([_rollpitch_barrier()])),
    "MPPI filtered by analytic roll/pitch barriers on the kinodynamic model",
)

PLANNER_ORDER: tuple[str, ...] = ("wmvct", "mppi", "tcbf", "tcbf_planner", "rollpitch")
"""The paper's planners in table order."""

QUICK_PLANNERS: tuple[str, ...] = ("mppi", "tcbf", "rollpitch")
"""Planners of a ``--quick`` run."""

TCBF_PLANNERS: frozenset[str] = frozenset(
    {"tcbf", "tcbf_planner", "tcbf_learned_dynamics", "tcbf_brake", "tcbf_geofence"}
)
"""Planners that read :attr:`PlannerContext.tcbf_model`."""
