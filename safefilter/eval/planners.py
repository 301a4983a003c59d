"""The benchmark's planners table: nominal controllers paired with safety filters.

Importing this module registers, into the planner registry
(:data:`safefilter.nominal.registry.PLANNERS`, where ``wmvct``, ``mppi`` and
``tal`` already stand), the planners that build a
:class:`~safefilter.filter.SafetyFilter` or a barrier. Table I
(:data:`PLANNER_ORDER`):

================  ===============================================================================
``wmvct``         :class:`~safefilter.nominal.WMVCTPlanner`: tree search over 11 steering angles,
                  depth 5, roll/pitch cost above 10°, 0.4 m/s; no filter
``tal``           the paper's TAL: :class:`~safefilter.nominal.GoalStabilityMPC` (goal +
                  stability cost, no barrier) rolling out the shipped *learned* forward model
                  (:func:`~safefilter.dynamics.load_default_dynamics`), one batched ``step``
                  per horizon step for all K samples, K = :data:`TAL_SAMPLES`,
                  T = :data:`TAL_HORIZON` (see "TAL's size" below); no filter
``tcbf``          the paper's T-CBF on TAL: ``tal`` filtered by
                  ``SafetyFilter([TCBFBarrier(model, model_dynamics=<the learned model>)])`` —
                  the learned forward model (the planner's own instance) predicts the pose
                  at which ``h_next`` reads its patch
``tcbf_planner``  the T-CBF condition inside TAL (the paper's own form): ``tal`` with
                  ``barrier=TCBFBarrier(model, model_dynamics=<the learned model>)``,
                  ``barrier_mode="reject"``, checked on every one of its samples; no filter
                  (version 2; before Table I v2 the analytic-model MPPI form, now
                  ``tcbf_planner_analytic``)
``mppi``          :class:`~safefilter.nominal.GoalStabilityMPC` on the *analytic*
                  kinodynamic model, K = 800, T = 10; no filter
``rollpitch``     ``mppi`` filtered by analytic roll/pitch barriers on the kinodynamic model
                  (:class:`~safefilter.barriers.terrain.RollPitchBarrier`) at the T-CBF label
                  thresholds (:data:`safefilter.data.labels.LABEL_CRITERIA`: 30° roll, 34° pitch)
================  ===============================================================================

Ablations, registered but not in the default table:

==========================  =====================================================================
``tcbf_analytic``           ``mppi`` filtered by ``SafetyFilter([TCBFBarrier(model)])``, the
                            analytic :class:`~safefilter.dynamics.KinodynamicModel` predicting
                            the next pose — what ``tcbf`` meant before Table I v2 (records made
                            before it name it ``tcbf``: :data:`RENAMED_PLANNERS`)
``tcbf_learned_dynamics``   ``tcbf_analytic`` with the learned forward model predicting the next
                            pose (``mppi`` + the learned model in the barrier only)
``tcbf_brake``              ``tcbf_analytic`` answering infeasible steps by braking
``tcbf_slow``               ``tcbf_analytic`` answering infeasible steps by slowing down (``"slow"``:
                            the slack QP inside a quarter of the box around standing still)
``tcbf_horizon``            ``tcbf_analytic`` with the T-CBF condition checked over
                            :data:`HORIZON_STEPS` periods of the command held
                            (``TCBFBarrier(horizon=3)``) and the one-step filter behind it
                            (:class:`~safefilter.filter.FilterCascade`)
``tcbf_geofence``           ``tcbf_analytic`` plus a :class:`~safefilter.barriers.WorkspaceBarrier`
                            keeping the robot's centre :data:`GEOFENCE_MARGIN` inside the map
``tcbf_known``              ``tcbf`` plus two hard barriers: a
                            :class:`~safefilter.barriers.KnownGroundBarrier` (reverse only onto
                            known cells of the local map, :data:`KNOWN_GROUND_MARGIN` behind the
                            footprint; stopping always allowed) and the testbed's geofence
                            (the ``tcbf_geofence`` one)
``tcbf_analytic_known``     ``tcbf_analytic`` plus the same two hard barriers
``tcbf_planner_analytic``   ``GoalStabilityMPC(barrier=TCBFBarrier(model), barrier_mode="reject")``
                            on the analytic model, K = 800, the condition checked on the best
                            :data:`TCBF_PLANNER_SAMPLES` samples by cost — what ``tcbf_planner``
                            meant before Table I v2 (its records: :data:`RENAMED_PLANNERS`)
==========================  =====================================================================

TAL's size
----------
The learned model costs a terrain patch (100 × 40 bilinear lookups) and a CNN
pass per sample and step: ≈ 2.5 ms per ``step`` call even for one sample,
plus ≈ 0.2–0.6 ms per sample (one CPU thread; the upper end on a map with
unknown cells, as the closed loop's local map is, where every lookup also
checks validity). K = 800, T = 10 would take ≈ 2 s a planner step, so
``tal`` runs K = :data:`TAL_SAMPLES` = 12, T = :data:`TAL_HORIZON` = 4
(0.4 s) and does not roll the returned plan out again
(``predict_plan=False``). Measured with ``python benchmarks/planner_speed.py
--model learned`` (medium training-split testbeds 0, 1, 2, the map's outer
ring of cells unknown, 60 closed-loop calls each, one thread, on the
project's 2-core dev machine while it was busy): ``tal`` median 20.2–22.8 ms
(p99 30–45 ms) against ``mppi``'s 11.5–12.4 ms (K = 800, T = 10) in the same
run, ratio 1.75–1.84; on the whole map (``--no-unknown-ring``) 15.0 ms
against 11.8 ms. In MuJoCo episodes on 8 training-split testbeds the
recorded planner step was 22.2 ms median (``mppi`` 13.7 ms). Rejected on the
same machine: K = 16, T = 4 (31–33 ms), K = 16, T = 5 (37–42 ms); K = 8,
T = 5 fits (17–25 ms) but reached fewer goals on those 8 testbeds (3 vs 4).
Machine-dependent: rerun the command on the machine that runs the benchmark.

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

Records made before Table I v2
------------------------------
A planner whose configuration changed under its name has a version in
:data:`PLANNER_VERSIONS` (``tcbf``: 2, the filter over ``tal``); a record's
version is its ``planner_version`` field, and a record without one predates
the versions (version 1: every record committed before Table I v2 — none
has the field). :data:`RENAMED_PLANNERS` names the planner that builds an old
version today (``tcbf`` version 1 → ``tcbf_analytic``);
:func:`current_planner` answers it for a record and
:func:`planner_as_recorded` rebuilds the record's configuration under its
recorded name (same episode seed and key), which
``benchmarks/reproduce_records.py`` uses to rerun old ``tcbf`` records.
This tells a new ``tcbf`` record from an old one only where the record writer
(:func:`~safefilter.eval.runner.run_episode_spec`, ``error_record``) stores
``planner_version`` (:func:`planner_version` of the planner) and
:attr:`~safefilter.eval.runner.EpisodeSpec.key` hashes it for planners above
version 1 — read at call time, which :func:`planner_as_recorded` relies on.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from typing import Any

from safefilter.errors import ConfigError
from safefilter.nominal.registry import (
    COMMAND_BOX,
    PLANNERS,
    TAL_HORIZON,
    TAL_SAMPLES,
    PlannerContext,
    PlannerSpec,
    build_planner,
    mppi_controller,
    planner_available,
    register_planner,
    tal_controller,
)

__all__ = [
    "PlannerContext",
    "PlannerSpec",
    "PLANNERS",
    "PLANNER_ORDER",
    "QUICK_PLANNERS",
    "TCBF_PLANNERS",
    "LEARNED_DYNAMICS_PLANNERS",
    "TCBF_PLANNER_SAMPLES",
    "TAL_SAMPLES",
    "TAL_HORIZON",
    "PLANNER_VERSIONS",
    "RENAMED_PLANNERS",
    "planner_version",
    "record_planner_version",
    "current_planner",
    "planner_as_recorded",
    "GEOFENCE_MARGIN",
    "KNOWN_GROUND_MARGIN",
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

KNOWN_GROUND_MARGIN = 0.05
"""How far behind the footprint [m] the ``*_known`` planners' :class:`~safefilter.barriers.KnownGroundBarrier`
wants known ground before it allows reversing (its default)."""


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


def _learned_dynamics() -> Any:
    """The shipped learned forward model (FileFormatError when it is missing)."""
    from safefilter.dynamics.learned import load_default_dynamics

    return load_default_dynamics()


def _tcbf_learned_dynamics(ctx: PlannerContext, dynamics: Any = None) -> Any:
    """The T-CBF barrier predicting the next pose with ``dynamics`` (default: the shipped learned model)."""
    return _tcbf_barrier(ctx, model_dynamics=_learned_dynamics() if dynamics is None else dynamics)


def _make_tcbf(ctx: PlannerContext) -> tuple[Any, Any]:
    """``tcbf``: ``tal`` filtered by the T-CBF barrier, both on one instance of the learned forward model."""
    dynamics = _learned_dynamics()
    return tal_controller(ctx, dynamics), _filter([_tcbf_learned_dynamics(ctx, dynamics)])


def _geofence(ctx: PlannerContext) -> Any:
    from safefilter.barriers.workspace import WorkspaceBarrier

    if ctx.bounds is None:
        raise ConfigError("the geofence planner needs the testbed's bounds (PlannerContext.bounds)")
    x0, x1, y0, y1 = ctx.bounds
    m = GEOFENCE_MARGIN
    return WorkspaceBarrier((x0 + m, x1 - m, y0 + m, y1 - m))


def _no_reversing_into_the_unknown(ctx: PlannerContext) -> list:
    """The hard barriers of the ``*_known`` planners: known ground behind the footprint, and the geofence."""
    from safefilter.barriers.known_ground import KnownGroundBarrier

    return [KnownGroundBarrier(margin=KNOWN_GROUND_MARGIN), _geofence(ctx)]


def _make_tcbf_known(ctx: PlannerContext) -> tuple[Any, Any]:
    """``tcbf_known``: ``tcbf`` with the known-ground barrier and the geofence beside the T-CBF barrier."""
    dynamics = _learned_dynamics()
    barriers = [_tcbf_learned_dynamics(ctx, dynamics), *_no_reversing_into_the_unknown(ctx)]
    return tal_controller(ctx, dynamics), _filter(barriers)


def _rollpitch_barrier() -> Any:
    from safefilter.barriers.terrain import RollPitchBarrier
    from safefilter.data.labels import LABEL_CRITERIA

    return RollPitchBarrier(roll_max=LABEL_CRITERIA.roll_thresh, pitch_max=LABEL_CRITERIA.pitch_thresh)


register_planner(
    "tcbf",
    _make_tcbf,
    "T-CBF on TAL: tal filtered by the T-CBF QP, the learned forward model predicting the next pose",
)
register_planner(
    "tcbf_analytic",
    lambda ctx: (mppi_controller(ctx), _filter([_tcbf_barrier(ctx)])),
    "ablation: MPPI (analytic model) filtered by the T-CBF QP on the analytic model (tcbf before Table I v2)",
)


def _make_tcbf_planner(ctx: PlannerContext) -> tuple[Any, Any]:
    """``tcbf_planner``: TAL rejecting samples whose first command violates the T-CBF condition, the
    learned model predicting the barrier's next pose (every sample checked: TAL has few)."""
    dynamics = _learned_dynamics()
    barrier = _tcbf_learned_dynamics(ctx, dynamics)
    return tal_controller(ctx, dynamics, barrier=barrier, barrier_mode="reject"), None


register_planner(
    "tcbf_planner",
    _make_tcbf_planner,
    "TAL rejecting samples that violate the T-CBF condition (the paper's form), the learned model in the barrier",
)
register_planner(
    "tcbf_planner_analytic",
    lambda ctx: (
        mppi_controller(ctx, barrier=_tcbf_barrier(ctx), barrier_mode="reject", barrier_samples=TCBF_PLANNER_SAMPLES),
        None,
    ),
    "ablation: MPPI (analytic model) rejecting samples that violate the T-CBF condition (tcbf_planner before "
    "Table I v2)",
)
register_planner(
    "tcbf_learned_dynamics",
    lambda ctx: (mppi_controller(ctx), _filter([_tcbf_learned_dynamics(ctx)])),
    "ablation: tcbf_analytic with the learned forward model predicting the next pose (not in the default table)",
)
register_planner(
    "tcbf_brake",
    lambda ctx: (mppi_controller(ctx), _filter([_tcbf_barrier(ctx)], policy="brake")),
    "ablation: tcbf_analytic answering infeasible steps with the brake policy (the paper pauses the robot)",
)
register_planner(
    "tcbf_slow",
    lambda ctx: (mppi_controller(ctx), _filter([_tcbf_barrier(ctx)], policy="slow")),
    "ablation: tcbf_analytic answering infeasible steps by slowing down (the slow policy: the slack QP "
    "inside a quarter of the box around standing still)",
)
HORIZON_STEPS = 3
"""Control periods the ``tcbf_horizon`` ablation holds each command for (``TCBFBarrier(horizon=...)``)."""


def _horizon_cascade(ctx: PlannerContext) -> Any:
    """The T-CBF condition over :data:`HORIZON_STEPS` periods, the one-step filter behind it."""
    from safefilter.filter import FilterCascade

    return FilterCascade([_filter([_tcbf_barrier(ctx, horizon=HORIZON_STEPS)]), _filter([_tcbf_barrier(ctx)])])


register_planner(
    "tcbf_horizon",
    lambda ctx: (mppi_controller(ctx), _horizon_cascade(ctx)),
    "ablation: tcbf_analytic with the T-CBF condition over 3 periods (the command held), "
    "the one-step filter where no command meets it",
)
register_planner(
    "tcbf_geofence",
    lambda ctx: (mppi_controller(ctx), _filter([_tcbf_barrier(ctx), _geofence(ctx)])),
    "ablation: tcbf_analytic plus a geofence barrier keeping the robot 0.1 m inside the map",
)
register_planner(
    "tcbf_known",
    _make_tcbf_known,
    "ablation: tcbf plus hard barriers that allow reversing only onto known ground (KnownGroundBarrier) "
    "and keep the robot inside the map (the geofence)",
)
register_planner(
    "tcbf_analytic_known",
    lambda ctx: (mppi_controller(ctx), _filter([_tcbf_barrier(ctx), *_no_reversing_into_the_unknown(ctx)])),
    "ablation: tcbf_analytic plus the known-ground barrier and the geofence (hard)",
)
register_planner(
    "rollpitch",
    lambda ctx: (mppi_controller(ctx), _filter([_rollpitch_barrier()])),
    "MPPI filtered by analytic roll/pitch barriers on the kinodynamic model",
)

PLANNER_ORDER: tuple[str, ...] = ("wmvct", "tal", "tcbf", "tcbf_planner", "mppi", "rollpitch")
"""The paper's planners in table order (Table I v2: ``tal`` and ``tcbf`` on the learned model)."""

QUICK_PLANNERS: tuple[str, ...] = ("mppi", "tcbf", "rollpitch")
"""Planners of a ``--quick`` run."""

TCBF_PLANNERS: frozenset[str] = frozenset(
    {
        "tcbf",
        "tcbf_analytic",
        "tcbf_planner",
        "tcbf_learned_dynamics",
        "tcbf_brake",
        "tcbf_slow",
        "tcbf_horizon",
        "tcbf_geofence",
        "tcbf_known",
        "tcbf_analytic_known",
        "tcbf_planner_analytic",
    }
)
"""Planners that read :attr:`PlannerContext.tcbf_model`."""

LEARNED_DYNAMICS_PLANNERS: frozenset[str] = frozenset(
    {"tal", "tcbf", "tcbf_planner", "tcbf_learned_dynamics", "tcbf_known"}
)
"""Planners that load the shipped learned forward model (:func:`~safefilter.dynamics.load_default_dynamics`):
their episode keys hash its weights (``tests/eval/test_episode_keys.py`` builds every registered planner and
checks this set against the loads it sees)."""

# ---------------------------------------------------------------------- planner versions (old records)
PLANNER_VERSIONS: dict[str, int] = {"tcbf": 2, "tcbf_planner": 2}
"""Planners whose configuration changed under the same name → the current version (absent: 1).

``tcbf`` 2 (Table I v2): ``tal`` filtered by T-CBF on the learned model; 1: ``tcbf_analytic``.
``tcbf_planner`` 2: the condition inside ``tal``; 1: ``tcbf_planner_analytic``."""

RENAMED_PLANNERS: dict[tuple[str, int], str] = {
    ("tcbf", 1): "tcbf_analytic",
    ("tcbf_planner", 1): "tcbf_planner_analytic",
}
"""(recorded planner name, recorded version) → the planner that builds that configuration today."""


def planner_version(name: str) -> int:
    """The current version of planner ``name`` (:data:`PLANNER_VERSIONS`; 1 when it never changed)."""
    return int(PLANNER_VERSIONS.get(name, 1))


def record_planner_version(record: Mapping[str, Any]) -> int:
    """The planner version a record was made with: its ``planner_version``, 1 for a record without one.

    No record made before Table I v2 has the field (they all predate the versions).
    """
    v = record.get("planner_version", 1)
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise ConfigError(f"record {record.get('planner')}/{record.get('testbed')}: bad planner_version {v!r}")
    return v


def current_planner(record: Mapping[str, Any]) -> str:
    """The registered planner that builds the configuration a record was made with.

    ``record["planner"]`` unless that planner has changed since (:data:`RENAMED_PLANNERS`):
    a ``tcbf`` record without ``planner_version`` is ``tcbf_analytic``.
    """
    name = str(record["planner"])
    return RENAMED_PLANNERS.get((name, record_planner_version(record)), name)


@contextmanager
def planner_as_recorded(record: Mapping[str, Any]) -> Iterator[str]:
    """Within the block, the record's planner name builds the configuration it was recorded with.

    For a renamed configuration (:func:`current_planner` differs from the record's name)
    the name is registered with the current planner's factory and its version set to
    the record's, so an :class:`~safefilter.eval.runner.EpisodeSpec` of the recorded name
    keeps the record's episode seed (a hash of the name) and key while building the old
    configuration; both are restored on exit. Yields the current planner's name. Not
    thread-safe: in-process reruns only (``benchmarks/reproduce_records.py``).
    """
    name = str(record["planner"])
    target = current_planner(record)
    if target == name:
        yield name
        return
    if target not in PLANNERS:
        raise ConfigError(f"record planner {name!r} maps to {target!r}, which is not registered")
    saved_spec = PLANNERS[name]
    had_version = name in PLANNER_VERSIONS
    saved_version = PLANNER_VERSIONS.get(name)
    PLANNERS[name] = PlannerSpec(name, f"{PLANNERS[target].description} (as recorded)", PLANNERS[target].factory)
    PLANNER_VERSIONS[name] = record_planner_version(record)
    try:
        yield target
    finally:
        PLANNERS[name] = saved_spec
        if had_version:
            assert saved_version is not None
            PLANNER_VERSIONS[name] = saved_version
        else:
            PLANNER_VERSIONS.pop(name, None)
