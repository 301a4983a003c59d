"""The benchmark: testbeds × planners → one episode record each, in parallel, resumable.

Planners (:data:`PLANNERS`, name → :class:`PlannerSpec`)
--------------------------------------------------------
Each factory builds a fresh ``(controller, safety_filter)`` for one episode
from a :class:`PlannerContext` (the episode seed, the control period):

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

Filters use the planner's command box (v ∈ [−0.8, 1.0] m/s, ω ∈ [−1.5, 1.5]
rad/s), the closed-form QP and the :data:`FILTER_POLICY` infeasibility policy
(``"slack"``: the command that violates the barrier rows least). The paper
pauses the robot (``"brake"``); in our closed loop braking left the robot
standing where the barrier was already negative, so it never recovered and
timed out (the demo found the same, see the README).

Episodes
--------
An :class:`EpisodeSpec` names the planner, the testbed (:class:`TestbedSpec`:
a generated testbed by difficulty and seed, or a pair on a user's DEM), the
timeout and the maps planners and barriers read. :func:`run_episode_spec`
runs it in a :class:`~safefilter.sim.TerrainEnv` through
:func:`~safefilter.eval.episode.run_episode` and returns a plain JSON record.

Seeds: every planner meets the same testbeds (same terrain, start and goal:
the testbed seed fixes them); the episode seed — env reset, controller
sampling, torch's global generator (inside a forked RNG state, so the caller's
is untouched) — is :func:`episode_seed` (testbed seed, planner). The physics
and the planners run on one thread, so a record is a function of its spec:
everything but the wall-time fields (:data:`TIMING_KEYS`) repeats exactly.

The record (one per episode)
----------------------------
``planner``, ``testbed``, ``difficulty``, ``seed`` (testbed seed),
``episode_seed``, ``key`` (hash of the spec: what resuming matches on),
``timeout_s``, ``map``, ``tcbf_model``, ``start``, ``goal``, ``event``, ``success``, ``time_s``
(simulated), ``steps``, ``mean_roll``, ``mean_pitch`` (mean |roll|, |pitch|
over the episode [rad]), ``max_roll``, ``max_pitch``, ``rollover``,
``immobilized``, ``timeout``, ``off_map`` (bools: how it ended),
``filtered``, ``interventions`` (steps where the filter changed the
command), ``plan_rejected_steps`` (steps where the planner's own barrier
rejected every sample), ``path_length``, ``final_distance``, ``trajectory``
([[x, y], …] per step [m]), ``trace`` (per step: ``t`` [s], ``roll``,
``pitch`` [rad], ``nominal`` and ``command`` [[v, ω]], filter ``status``,
``h_now`` and ``margin`` per barrier, the planner's own ``plan_margin`` and
``plan_rejected``; what :mod:`safefilter.eval.diagnose` reads); timing: ``wall_s`` and ``step_ms``
(``{"planner": [...], "filter": [...]}`` per step [ms]).

Running many: :func:`run_benchmark`
-----------------------------------
Skips the specs whose ``key`` is already in the results file (JSON Lines), runs
the rest in-process (``workers=1``) or over a spawn-context
``ProcessPoolExecutor`` (torch set to one thread per worker), and appends each
record to the file as soon as it finishes, so an interrupted run resumes where
it stopped. An episode that raises is not recorded (a rerun retries it); the
errors come back in :class:`BenchmarkRun`.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import multiprocessing
import os
import time
import zlib
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from safefilter.errors import ConfigError, FileFormatError, InputError, SafeFilterError

__all__ = [
    "PlannerContext",
    "PlannerSpec",
    "PLANNERS",
    "PLANNER_ORDER",
    "QUICK_PLANNERS",
    "TCBF_PLANNERS",
    "TERRAIN_SOURCES",
    "MAPS",
    "TIMING_KEYS",
    "COMMAND_BOX",
    "FILTER_POLICY",
    "register_planner",
    "trace_episode_spec",
    "build_planner",
    "planner_available",
    "TestbedSpec",
    "EpisodeSpec",
    "generated_testbeds",
    "episode_specs",
    "episode_seed",
    "load_testbed",
    "run_episode_spec",
    "BenchmarkRun",
    "run_benchmark",
    "load_records",
    "append_record",
    "deterministic_view",
]

logger = logging.getLogger(__name__)

COMMAND_BOX: tuple[tuple[float, float], tuple[float, float]] = ((-0.8, -1.5), (1.0, 1.5))
"""(u_min, u_max) = ((v [m/s], ω [rad/s]), …): the MPPI planner's box, shared by the filters."""

TIMING_KEYS: tuple[str, ...] = ("wall_s", "step_ms")
"""Record keys holding wall-clock times: the only ones that differ between reruns of a spec."""


# ---------------------------------------------------------------------- planners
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
    """A planner of the benchmark: a factory of ``(controller, safety_filter or None)``."""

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


def _mppi(ctx: PlannerContext, **kwargs: Any) -> Any:
    from safefilter.nominal.mppi import GoalStabilityMPC

    lo, hi = COMMAND_BOX
    return GoalStabilityMPC(dt=ctx.dt, u_min=lo, u_max=hi, seed=ctx.seed, **kwargs)


FILTER_POLICY = "slack"
"""Infeasibility policy of the benchmark's filters (``tcbf``, ``rollpitch``); part of every episode key."""


def _filter(barriers: list, policy: str = FILTER_POLICY) -> Any:
    from safefilter.filter import SafetyFilter

    lo, hi = COMMAND_BOX
    return SafetyFilter(barriers, lo, hi, solver="closed_form", on_infeasible=policy)


TCBF_PLANNER_SAMPLES = 48
"""``tcbf_planner`` checks the T-CBF condition on the 48 lowest-cost of MPPI's 800
samples (plus the warm start and the brake sequence) and rejects the rest: a
network pass on all 800 first commands takes over a second a step on one core."""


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


GEOFENCE_MARGIN = 0.1
"""How far inside the map's edges [m] the ``tcbf_geofence`` planner keeps the robot's centre."""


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


def _make_wmvct(ctx: PlannerContext) -> tuple[Any, Any]:
    from safefilter.nominal.wmvct import WMVCTPlanner

    return WMVCTPlanner(), None


register_planner("wmvct", _make_wmvct, "WM-VCT-style tree search: 11 steering angles, depth 5, tilt cost above 10°")
register_planner("mppi", lambda ctx: (_mppi(ctx), None), "MPPI, goal + stability cost, no barrier (TAL's role)")
register_planner("tcbf", lambda ctx: (_mppi(ctx), _filter([_tcbf_barrier(ctx)])), "MPPI filtered by the T-CBF QP")
register_planner(
    "tcbf_planner",
    lambda ctx: (
        _mppi(ctx, barrier=_tcbf_barrier(ctx), barrier_mode="reject", barrier_samples=TCBF_PLANNER_SAMPLES),
        None,
    ),
    "MPPI rejecting samples that violate the T-CBF condition (the paper's form)",
)
register_planner(
    "tcbf_learned_dynamics",
    lambda ctx: (_mppi(ctx), _filter([_tcbf_learned_dynamics(ctx)])),
    "ablation: tcbf with the learned forward model predicting the next pose (not in the default table)",
)
register_planner(
    "tcbf_brake",
    lambda ctx: (_mppi(ctx), _filter([_tcbf_barrier(ctx)], policy="brake")),
    "ablation: tcbf answering infeasible steps with the brake policy (the paper pauses the robot)",
)
register_planner(
    "tcbf_geofence",
    lambda ctx: (_mppi(ctx), _filter([_tcbf_barrier(ctx), _geofence(ctx)])),
    "ablation: tcbf plus a geofence barrier keeping the robot 0.1 m inside the map",
)
register_planner(
    "rollpitch",
    lambda ctx: (_mppi(ctx), _filter([_rollpitch_barrier()])),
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


def episode_seed(testbed_seed: int, planner: str) -> int:
    """The episode seed of (testbed seed, planner): 32 bits from a ``numpy.random.SeedSequence``."""
    if isinstance(testbed_seed, bool) or not isinstance(testbed_seed, (int, np.integer)) or testbed_seed < 0:
        raise ConfigError(f"testbed seed must be a non-negative integer, got {testbed_seed!r}")
    ss = np.random.SeedSequence([int(testbed_seed), zlib.crc32(planner.encode("utf-8"))])
    return int(ss.generate_state(1, dtype=np.uint32)[0])


# ---------------------------------------------------------------------- testbeds
@dataclass(frozen=True)
class TestbedSpec:
    """One terrain with its start and goal.

    Attributes
    ----------
    id : str
        Unique name (``"medium-10003"``; ``"<dem stem>-<k>"`` for DEM pairs).
    difficulty : str
        ``"low"``/``"medium"``/``"high"`` for generated testbeds, ``"custom"`` for a DEM.
    seed : int
        Testbed seed (generated) or pair index (DEM).
    terrain : dict
        Where the map comes from: ``{"kind": "generated", "difficulty", "seed"}`` or
        ``{"kind": "dem", "path", "scale", "vertical_scale", "resolution"}``
        (see :data:`TERRAIN_SOURCES`).
    start : (x, y, yaw) or None
        [m, m, rad]; None: the generated testbed's own.
    goal : (x, y) or None
        [m]; None: the generated testbed's own.
    """

    __test__ = False

    id: str
    difficulty: str
    seed: int
    terrain: dict
    start: tuple[float, float, float] | None = None
    goal: tuple[float, float] | None = None


def generated_testbeds(
    n_per_difficulty: int = 10, difficulties: Sequence[str] = ("low", "medium", "high"), *, offset: int = 0
) -> list[TestbedSpec]:
    """``n`` testbeds per difficulty from the eval seed split (never used in training)."""
    from safefilter.terrain.generate import testbed_seeds

    out = []
    for diff in difficulties:
        for s in testbed_seeds(diff, n_per_difficulty, split="eval", offset=offset):
            terrain = {"kind": "generated", "difficulty": diff, "seed": int(s)}
            out.append(TestbedSpec(f"{diff}-{s}", diff, int(s), terrain))
    return out


def _load_generated(terrain: dict) -> tuple[Any, tuple, tuple, list]:
    from safefilter.terrain.generate import generate

    tb = generate(terrain["difficulty"], seed=int(terrain["seed"]))
    return tb.heightmap, tuple(tb.start), tuple(tb.goal), list(tb.hazards)


def _load_dem_source(terrain: dict) -> tuple[Any, None, None, list]:
    from safefilter.eval.custom_terrain import load_terrain

    return load_terrain(terrain["path"], scale=terrain["scale"], vertical_scale=terrain.get("vertical_scale"),
                        resolution=terrain["resolution"]), None, None, []


TERRAIN_SOURCES: dict[str, Callable[[dict], tuple[Any, Any, Any, list]]] = {
    "generated": _load_generated,
    "dem": _load_dem_source,
}
"""Registry: terrain kind → ``load(terrain dict) -> (HeightMap, start or None, goal or None, hazards)``."""


def load_testbed(testbed: TestbedSpec) -> tuple[Any, tuple, tuple, list]:
    """``(heightmap, start (x, y, yaw), goal (x, y), hazards)`` of a testbed."""
    kind = testbed.terrain.get("kind")
    if kind not in TERRAIN_SOURCES:
        raise ConfigError(
            f"testbed {testbed.id!r}: unknown terrain kind {kind!r}; choose from {sorted(TERRAIN_SOURCES)}"
        )
    hm, start, goal, hazards = TERRAIN_SOURCES[kind](testbed.terrain)
    start = testbed.start if testbed.start is not None else start
    goal = testbed.goal if testbed.goal is not None else goal
    if start is None or goal is None:
        raise ConfigError(f"testbed {testbed.id!r} has no start or goal")
    return hm, tuple(float(v) for v in start), tuple(float(v) for v in goal), hazards


# ---------------------------------------------------------------------- episodes
MAPS = ("local", "full")
"""What planners and barriers read: the robot's local map (default) or the whole testbed (privileged)."""


@dataclass(frozen=True)
class EpisodeSpec:
    """One (planner, testbed) episode.

    Attributes
    ----------
    planner : str
    testbed : TestbedSpec
    timeout_s : float
        Simulated time limit [s].
    map : {"local", "full"}
        The map the planner and the barriers read (see :data:`MAPS`).
    tcbf_model : str, optional
        Saved T-CBF model for the T-CBF planners (None: the shipped one).
    """

    planner: str
    testbed: TestbedSpec
    timeout_s: float = 60.0
    map: str = "local"
    tcbf_model: str | None = None

    def __post_init__(self) -> None:
        if self.planner not in PLANNERS:
            raise ConfigError(f"unknown planner {self.planner!r}; choose from {sorted(PLANNERS)}")
        if not (isinstance(self.timeout_s, (int, float)) and math.isfinite(self.timeout_s) and self.timeout_s > 0):
            raise ConfigError(f"timeout_s must be a positive number of seconds, got {self.timeout_s!r}")
        if self.map not in MAPS:
            raise ConfigError(f"unknown map {self.map!r}; choose from {MAPS}")

    @property
    def seed(self) -> int:
        """The episode seed (:func:`episode_seed`)."""
        return episode_seed(self.testbed.seed, self.planner)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (what crosses to a worker process)."""
        d = asdict(self)
        d["timeout_s"] = float(self.timeout_s)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "EpisodeSpec":
        tb = dict(d["testbed"])
        for k in ("start", "goal"):
            if tb.get(k) is not None:
                tb[k] = tuple(float(v) for v in tb[k])
        return cls(d["planner"], TestbedSpec(**tb), float(d["timeout_s"]), d.get("map", "local"), d.get("tcbf_model"))

    @property
    def key(self) -> str:
        """Hash of everything that determines the episode (what resuming matches on).

        Besides the spec's fields: the filters' :data:`FILTER_POLICY` and, for
        the T-CBF planners, the sha256 of the model's weights, so replacing the
        shipped model (or the file a path names) never reuses stale records.
        """
        d = self.to_dict()
        d["filter_policy"] = FILTER_POLICY
        if self.planner in TCBF_PLANNERS:
            d["tcbf_weights_sha256"] = _model_weights_sha256(self.tcbf_model)
        blob = json.dumps(d, sort_keys=True, separators=(",", ":"))
        return hashlib.sha1(blob.encode("utf-8")).hexdigest()[:16]


def _model_weights_sha256(model: str | None) -> str | None:
    """sha256 of a T-CBF model's ``.safetensors`` (None when there is no such file)."""
    from safefilter.barriers.tcbf.io import default_model_path

    path = default_model_path() if model is None else Path(model)
    weights = path if path.suffix == ".safetensors" else path.with_suffix(".safetensors")
    if not weights.is_file():
        return None
    return hashlib.sha256(weights.read_bytes()).hexdigest()


def episode_specs(
    testbeds: Iterable[TestbedSpec],
    planners: Sequence[str],
    *,
    timeout_s: float = 60.0,
    map: str = "local",
    tcbf_model: str | os.PathLike | None = None,
) -> list[EpisodeSpec]:
    """Every planner on every testbed (testbed-major order); ``tcbf_model`` only enters the T-CBF planners' specs."""
    model = None if tcbf_model is None else str(Path(tcbf_model).resolve())
    return [EpisodeSpec(p, tb, timeout_s, map, model if p in TCBF_PLANNERS else None)
            for tb in testbeds for p in planners]


def _map_bounds(hm: Any) -> tuple[float, float, float, float]:
    """The area [m] a height map covers, between its outer cell centres (the env's off-map test)."""
    return tuple(float(v) for v in hm.extent)


def _r(a: Any, nd: int = 4) -> list:
    """Rounded nested list of finite floats (NaN → None, so the record stays valid JSON)."""
    arr = np.asarray(a, dtype=np.float64)
    out = np.round(arr, nd).tolist()
    if np.isnan(arr).any():
        def fix(x: Any) -> Any:
            return [fix(v) for v in x] if isinstance(x, list) else (None if x != x else x)

        out = fix(out)
    return out


def _trace(res: Any) -> dict[str, Any]:
    """Per-step series a diagnosis reads (:mod:`safefilter.eval.diagnose`): N steps each, roll/pitch N + 1."""
    return {
        "t": _r(res.time, 3),
        "roll": _r(res.states[:, 3]),
        "pitch": _r(res.states[:, 4]),
        "nominal": _r(res.nominal, 3),
        "command": _r(res.command, 3),
        "status": list(res.status),
        "h_now": {k: _r(v) for k, v in res.h_now.items()},
        "margin": {k: _r(v) for k, v in res.margin.items()},
        "plan_margin": _r(res.plan_margin),
        "plan_rejected": [int(v) for v in np.asarray(res.plan_rejected)],
    }


def _ms(a: np.ndarray) -> list[float]:
    return [round(float(x) * 1e3, 4) for x in np.asarray(a, dtype=np.float64)]


def run_episode_spec(spec: EpisodeSpec | dict) -> dict[str, Any]:
    """Run one episode and return its record (see the module docstring)."""
    return trace_episode_spec(spec)[0]


def trace_episode_spec(spec: EpisodeSpec | dict) -> tuple[dict[str, Any], Any]:
    """Run one episode; return its record and the step-by-step :class:`~safefilter.eval.episode.EpisodeResult`.

    The record is the one :func:`run_episode_spec` returns; the result holds
    every step's state, nominal and filtered command, filter status and barrier
    values (what a diagnosis of a failed episode reads).
    """
    import torch

    from safefilter.eval.episode import run_episode
    from safefilter.sim.env import TerrainEnv

    if isinstance(spec, dict):
        spec = EpisodeSpec.from_dict(spec)
    t0 = time.perf_counter()
    hm, start, goal, _ = load_testbed(spec.testbed)
    seed = spec.seed
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        env = TerrainEnv(heightmap=hm, start=start, goal=goal, timeout=spec.timeout_s)
        try:
            ctx = PlannerContext(seed=seed, dt=1.0 / env.control_rate, tcbf_model=spec.tcbf_model,
                                 bounds=_map_bounds(hm))
            controller, safety_filter = build_planner(spec.planner, ctx)
            res = run_episode(
                env,
                controller,
                safety_filter,
                seed=seed,
                options={"heightmap": hm, "start": start, "goal": goal},
                observe=spec.map,
                planner_map="observed",
                meta={"planner": spec.planner, "testbed": spec.testbed.id},
            )
        finally:
            env.close()
    event = res.event
    plan_rej = np.asarray(res.plan_rejected) > 0
    return ({
        "planner": spec.planner,
        "testbed": spec.testbed.id,
        "difficulty": spec.testbed.difficulty,
        "seed": int(spec.testbed.seed),
        "episode_seed": int(seed),
        "key": spec.key,
        "timeout_s": float(spec.timeout_s),
        "map": spec.map,
        "tcbf_model": spec.tcbf_model,
        "start": [float(v) for v in start],
        "goal": [float(v) for v in goal],
        "event": event,
        "success": event == "goal",
        "time_s": float(res.time_s),
        "steps": int(res.n_steps),
        "mean_roll": float(res.mean_abs_roll),
        "mean_pitch": float(res.mean_abs_pitch),
        "max_roll": float(res.max_abs_roll),
        "max_pitch": float(res.max_abs_pitch),
        "rollover": event == "rollover",
        "immobilized": event == "immobilized",
        "timeout": event == "timeout",
        "off_map": event == "off_map",
        "filtered": bool(safety_filter is not None),
        "interventions": int(res.n_interventions),
        "plan_rejected_steps": int(plan_rej.sum()),
        "path_length": float(res.path_length),
        "final_distance": float(res.final_distance),
        "trajectory": [[round(float(x), 4), round(float(y), 4)] for x, y in res.states[:, :2]],
        "trace": _trace(res),
        "wall_s": time.perf_counter() - t0,
        "step_ms": {"planner": _ms(res.planner_s), "filter": _ms(res.filter_s) if safety_filter is not None else []},
    }, res)


def deterministic_view(record: dict[str, Any]) -> dict[str, Any]:
    """The record without its wall-time fields (:data:`TIMING_KEYS`): equal across reruns of a spec."""
    return {k: v for k, v in record.items() if k not in TIMING_KEYS}


# ---------------------------------------------------------------------- results file
def load_records(path: str | os.PathLike) -> list[dict[str, Any]]:
    """Records of a JSON Lines results file ([] if it does not exist).

    A truncated last line (a run killed while writing) is skipped with a warning;
    any other malformed line raises :class:`FileFormatError`.
    """
    p = Path(path)
    if not p.exists():
        return []
    if not p.is_file():
        raise FileFormatError(f"results file {p} is not a file")
    lines = p.read_text(encoding="utf-8").splitlines()
    out = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            if not isinstance(rec, dict) or "key" not in rec:
                raise ValueError("not an episode record (a JSON object with a 'key')")
        except ValueError as exc:
            if i == len(lines) - 1:
                logger.warning("%s: ignoring a malformed last line (interrupted write?): %s", p, exc)
                continue
            raise FileFormatError(f"{p}, line {i + 1}: {exc}") from None
        out.append(rec)
    return out


def append_record(path: str | os.PathLike, record: dict[str, Any]) -> None:
    """Append one record as a JSON line and flush it to disk."""
    p = Path(path)
    needs_newline = p.exists() and p.stat().st_size > 0 and not p.read_bytes().endswith(b"\n")
    with p.open("a", encoding="utf-8") as f:
        if needs_newline:  # a truncated last line stays on its own line
            f.write("\n")
        f.write(json.dumps(record, separators=(",", ":"), allow_nan=False) + "\n")
        f.flush()
        os.fsync(f.fileno())


@dataclass
class BenchmarkRun:
    """What :func:`run_benchmark` did.

    Attributes
    ----------
    records : list[dict]
        Every record of the requested specs (resumed and new), in spec order.
    ran, skipped : int
        Episodes run now, and found in the results file.
    errors : dict[str, str]
        ``"<planner> on <testbed>"`` → error message, for episodes that raised (not recorded).
    wall_s : float
    """

    records: list[dict[str, Any]]
    ran: int
    skipped: int
    errors: dict[str, str] = field(default_factory=dict)
    wall_s: float = 0.0


def _worker_init() -> None:
    import torch

    torch.set_num_threads(1)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:  # already set in this process
        pass


def run_benchmark(
    specs: Sequence[EpisodeSpec],
    results_path: str | os.PathLike,
    *,
    workers: int = 1,
    progress: bool = True,
    runner: Callable[[dict], dict] = run_episode_spec,
) -> BenchmarkRun:
    """Run the specs not yet in ``results_path``, appending each record as it finishes.

    Parameters
    ----------
    specs : sequence of EpisodeSpec
    results_path : path
        JSON Lines file of records (created if missing).
    workers : int
        1: in this process; more: a spawn-context process pool of that size.
    progress : bool
        tqdm bar over the episodes to run.
    runner : callable ``(spec dict) -> record``
        The episode function (a module-level function when ``workers > 1``).
    """
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ConfigError(f"workers must be a positive integer, got {workers!r}")
    keys = [s.key for s in specs]
    if len(set(keys)) != len(keys):
        raise InputError("the episode specs contain duplicates")
    t0 = time.perf_counter()
    path = Path(results_path)
    done = {r["key"]: r for r in load_records(path)}
    todo = [s for s in specs if s.key not in done]
    skipped = len(specs) - len(todo)
    errors: dict[str, str] = {}
    bar = None
    if progress and todo:
        from tqdm import tqdm

        bar = tqdm(total=len(todo), desc="episodes", unit="ep")

    def finish(spec: EpisodeSpec, record: dict | None, error: BaseException | None) -> None:
        label = f"{spec.planner} on {spec.testbed.id}"
        if error is not None:
            errors[label] = f"{type(error).__name__}: {error}"
            logger.error("episode %s raised %s", label, errors[label])
        else:
            assert record is not None
            append_record(path, record)
            done[spec.key] = record
        if bar is not None:
            bar.update(1)
            bar.set_postfix_str(f"{label}: {record['event'] if record else 'error'}", refresh=False)

    try:
        if workers == 1 or len(todo) <= 1:
            for spec in todo:
                try:
                    finish(spec, runner(spec.to_dict()), None)
                except SafeFilterError as exc:
                    finish(spec, None, exc)
        else:
            ctx = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(max_workers=int(workers), mp_context=ctx, initializer=_worker_init) as pool:
                pending = {pool.submit(runner, s.to_dict()): s for s in todo}
                while pending:
                    finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in finished:
                        spec = pending.pop(fut)
                        exc = fut.exception()
                        if exc is not None and not isinstance(exc, SafeFilterError):
                            for other in pending:
                                other.cancel()
                            raise exc
                        finish(spec, None if exc else fut.result(), exc)
    finally:
        if bar is not None:
            bar.close()
    records = [done[k] for k in keys if k in done]
    return BenchmarkRun(records, len(todo) - len(errors), skipped, errors, time.perf_counter() - t0)
