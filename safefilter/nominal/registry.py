"""The planner registry: planner name → a factory of ``(controller, safety_filter or None)``.

Every factory builds a fresh pair for one episode from a :class:`PlannerContext`
(the episode seed, the control period, the T-CBF model, the map's area).
The plain nominal planners register themselves here, without a filter:

===============  ===============================================================================
``wmvct``        :class:`~safefilter.nominal.WMVCTPlanner`: tree search over 11 steering angles,
                 depth 5, roll/pitch cost above 10°, 0.4 m/s; no filter
``mppi``         :class:`~safefilter.nominal.GoalStabilityMPC` (goal + stability cost, no
                 barrier) on the analytic kinodynamic model in :data:`COMMAND_BOX`,
                 K = 800, T = 10; no filter
``tal``          the same MPPI rolling out the shipped *learned* forward model
                 (:func:`~safefilter.dynamics.load_default_dynamics`): the paper's TAL
                 (terrain-aware MPPI on a learned kinodynamic model), with
                 K = :data:`TAL_SAMPLES`, T = :data:`TAL_HORIZON` to fit the 30 ms step on
                 one CPU thread (see :mod:`safefilter.eval.planners`); no filter
===============  ===============================================================================

The benchmark's planners that pair a nominal controller with a safety filter
(``tcbf``, ``rollpitch``, the ablations) sit above the filter, in
:mod:`safefilter.eval.planners`, and register into the same :data:`PLANNERS`
when that module is imported (:mod:`safefilter.eval.runner` and
:mod:`safefilter.eval.benchmark` do).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from safefilter.errors import ConfigError, FileFormatError

__all__ = [
    "PlannerContext",
    "PlannerSpec",
    "PlannerFactory",
    "PLANNERS",
    "COMMAND_BOX",
    "register_planner",
    "build_planner",
    "planner_available",
    "mppi_controller",
    "tal_controller",
    "TAL_SAMPLES",
    "TAL_HORIZON",
]

COMMAND_BOX: tuple[tuple[float, float], tuple[float, float]] = ((-0.8, -1.5), (1.0, 1.5))
"""(u_min, u_max) = ((v [m/s], ω [rad/s]), …): the MPPI planner's box, shared by the benchmark's filters."""


@dataclass(frozen=True)
class PlannerContext:
    """What a planner factory gets for one episode.

    Attributes
    ----------
    seed : int
        The episode seed (seed the controller's sampler with it).
    dt : float
        Control period [s].
    tcbf_model : str, optional
        Path of a saved T-CBF model (:func:`~safefilter.barriers.tcbf.save_model`);
        None: the model shipped with the package.
    bounds : (x_min, x_max, y_min, y_max), optional
        The testbed map's area [m] (for a geofence); None where unknown.
    """

    seed: int
    dt: float = 0.1
    tcbf_model: str | None = None
    bounds: tuple[float, float, float, float] | None = None


PlannerFactory = Callable[[PlannerContext], tuple[Any, Any]]


@dataclass(frozen=True)
class PlannerSpec:
    """A registered planner: a factory of ``(controller, safety_filter or None)``."""

    name: str
    description: str
    factory: PlannerFactory


PLANNERS: dict[str, PlannerSpec] = {}
"""Registry: planner name → :class:`PlannerSpec` (see the module docstring)."""


def register_planner(name: str, factory: PlannerFactory, description: str = "") -> None:
    """Add (or replace) a planner: ``factory(PlannerContext) -> (controller, safety_filter or None)``."""
    if not isinstance(name, str) or not name or "," in name or name.strip() != name:
        raise ConfigError(f"planner name must be a non-empty string without commas or spaces, got {name!r}")
    if not callable(factory):
        raise ConfigError(f"planner {name!r}: factory must be callable")
    PLANNERS[name] = PlannerSpec(name, description, factory)


def build_planner(name: str, ctx: PlannerContext) -> tuple[Any, Any]:
    """``(controller, safety_filter or None)`` of a registered planner."""
    try:
        spec = PLANNERS[name]
    except KeyError:
        raise ConfigError(f"unknown planner {name!r}; choose from {sorted(PLANNERS)}") from None
    return spec.factory(ctx)


def planner_available(name: str, *, tcbf_model: str | None = None) -> str | None:
    """``None`` when the planner can be built here, else why not (e.g. no shipped T-CBF model)."""
    try:
        # any area will do: only whether the planner can be built is asked
        build_planner(name, PlannerContext(seed=0, tcbf_model=tcbf_model, bounds=(0.0, 1.0, 0.0, 1.0)))
    except (ConfigError, FileFormatError) as exc:
        return str(exc)
    return None


# ---------------------------------------------------------------------- the plain planners
def mppi_controller(ctx: PlannerContext, **kwargs: Any) -> Any:
    """The benchmark's :class:`~safefilter.nominal.GoalStabilityMPC` in :data:`COMMAND_BOX` (``kwargs`` passed on)."""
    from safefilter.nominal.mppi import GoalStabilityMPC

    lo, hi = COMMAND_BOX
    return GoalStabilityMPC(dt=ctx.dt, u_min=lo, u_max=hi, seed=ctx.seed, **kwargs)


TAL_SAMPLES = 12
"""K of ``tal``: a learned-model step costs ≈ 2.5 ms + 0.2–0.6 ms per sample on one core (see
:mod:`safefilter.eval.planners`, "TAL's size"), so K = 800 would take seconds."""

TAL_HORIZON = 4
"""T of ``tal`` (0.4 s at dt = 0.1 s); K × T = 48 learned steps fit the 30 ms planner step."""


def tal_controller(ctx: PlannerContext, dynamics: Any = None, **kwargs: Any) -> Any:
    """``tal``: :func:`mppi_controller` rolling out the learned forward model (K, T = :data:`TAL_SAMPLES`, :data:`TAL_HORIZON`).

    ``dynamics`` is a :class:`~safefilter.dynamics.LearnedKinodynamicModel` (default: the
    shipped one, :func:`~safefilter.dynamics.load_default_dynamics`, a FileFormatError when
    missing); its period must be ``ctx.dt`` (ConfigError otherwise). ``kwargs`` override the
    planner's (``samples``, ``horizon``, ``barrier``, ...). The returned plan is not rolled out
    again (``predict_plan=False``: ``PlanInfo.mean_states`` is None).
    """
    if dynamics is None:
        from safefilter.dynamics.learned.io import load_default_dynamics

        dynamics = load_default_dynamics()
    opts: dict[str, Any] = {"samples": TAL_SAMPLES, "horizon": TAL_HORIZON, "predict_plan": False}
    opts.update(kwargs)
    return mppi_controller(ctx, model=dynamics, **opts)


def _make_wmvct(ctx: PlannerContext) -> tuple[Any, Any]:
    from safefilter.nominal.wmvct import WMVCTPlanner

    return WMVCTPlanner(), None


register_planner("wmvct", _make_wmvct, "WM-VCT-style tree search: 11 steering angles, depth 5, tilt cost above 10°")
register_planner(
    "mppi", lambda ctx: (mppi_controller(ctx), None), "MPPI on the analytic model, goal + stability cost, no barrier"
)
register_planner(
    "tal",
    lambda ctx: (tal_controller(ctx), None),
    "TAL: MPPI on the shipped learned forward model, goal + stability cost, no barrier",
)
