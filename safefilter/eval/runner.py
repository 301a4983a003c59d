"""The benchmark's episodes: testbeds × planners → one episode record each, in parallel, resumable.

Episodes
--------
An :class:`EpisodeSpec` names the planner (:mod:`safefilter.eval.planners`),
the testbed (:class:`~safefilter.eval.testbeds.TestbedSpec`: a generated
testbed by difficulty and seed, or a pair on a user's DEM), the timeout and
the maps planners and barriers read. :func:`run_episode_spec` runs it in a
:class:`~safefilter.sim.TerrainEnv` through
:func:`~safefilter.loop.episode.run_episode` and returns a plain JSON record.

Seeds: every planner meets the same testbeds (same terrain, start and goal:
the testbed seed fixes them); the episode seed — env reset, controller
sampling, torch's global generator (inside a forked RNG state, so the caller's
is untouched) — is :func:`episode_seed` (testbed seed, planner). The physics
and the planners run on one thread, so a record is a function of its spec:
everything but the wall-time fields (:data:`~safefilter.eval.records.TIMING_KEYS`) repeats exactly.

The record (one per episode)
----------------------------
``planner``, ``testbed``, ``difficulty``, ``seed`` (testbed seed),
``episode_seed``, ``key`` (hash of the spec: what resuming matches on),
``timeout_s``, ``map``, ``tcbf_model``, ``start``, ``goal``, ``event``, ``success``, ``time_s``
(simulated), ``steps``, ``mean_roll``, ``mean_pitch`` (mean |roll|, |pitch|
over the episode [rad]), ``max_roll``, ``max_pitch``, ``rollover``,
``immobilized``, ``timeout``, ``off_map`` (bools: how it ended),
``filtered``, ``interventions`` (steps where the filter changed the
command), ``plan_checked_steps`` (steps where the planner's own barrier
checked samples: it reported a margin), ``plan_rejected_steps`` (steps where it
rejected every sample it checked: the planner fell back to ``"safest"`` or
``"brake"``, :data:`~safefilter.nominal.base.ALL_REJECTED_FALLBACKS`; records
written before issue 13 have no ``plan_checked_steps`` and counted every step on
which any sample went unchecked), ``path_length``, ``final_distance``, ``trajectory``
([[x, y], …] per step [m]), ``trace`` (per step: ``t`` [s], ``roll``,
``pitch`` [rad], ``nominal`` and ``command`` [[v, ω]], filter ``status``,
``h_now`` and ``margin`` per barrier, the planner's own ``plan_margin``,
``plan_rejected`` (checked samples it rejected) and ``plan_fallback``; what
:mod:`safefilter.eval.diagnose` reads); timing: ``wall_s`` and ``step_ms``
(``{"planner": [...], "filter": [...]}`` per step [ms]). An episode that raised has these keys but ``trace``
and measured nothing (:func:`error_record`: event ``"error"``, its message in ``error``).

Running many: :func:`run_benchmark`
-----------------------------------
Skips the specs whose ``key`` is already in the results file (:mod:`safefilter.eval.records`;
an error record there does not count, see below), runs
the rest in-process (``workers=1``), over a spawn-context process pool
(:class:`~safefilter.parallel.ProcessExecutor`, torch set to one thread per worker)
or as tasks on a Ray cluster (``executor=`` a :class:`~safefilter.parallel.RayExecutor`),
and appends each record to the file as soon as it finishes, so an interrupted run
resumes where it stopped. On Ray, an episode whose task is lost or fails after its
retries is recorded as an error record (see below) and the run goes on.

An episode that raises a library error (:class:`~safefilter.errors.SafeFilterError`:
a barrier that fails, a model file that cannot be read, ...) is never dropped:
it is logged, its message comes back in :attr:`BenchmarkRun.errors`, and it is
recorded by :func:`error_record` with the event :data:`~safefilter.eval.records.ERROR_EVENT`
(``"error"``, ``success`` false, the message in ``error``), so the tables count it
in the episodes ``n`` and as a failure (their ``error`` column). Resuming re-runs
an episode whose latest record is an error (the cause may have been fixed since);
its new record is appended and, when several share a key, the last one counts.
Any other exception (a bug, an interrupt) stops the whole run; on Ray, where a lost
worker or a node's trouble shows as one, the task is retried first and, failing still,
recorded as a :class:`~safefilter.parallel.WorkUnitError` (an interrupt stops the run).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import math
import os
import time
import zlib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from safefilter.errors import ConfigError, InputError, SafeFilterError
from safefilter.eval.planners import (
    FILTER_POLICY,
    LEARNED_DYNAMICS_PLANNERS,
    PLANNERS,
    TCBF_PLANNERS,
    PlannerContext,
    build_planner,
    planner_version,
)
from safefilter.eval.records import ERROR_EVENT, append_record, load_records
from safefilter.eval.testbeds import TestbedSpec, load_testbed
from safefilter.parallel import Executor, ProcessExecutor

__all__ = [
    "MAPS",
    "EpisodeSpec",
    "episode_seed",
    "episode_specs",
    "find_record",
    "LEGACY_DYNAMICS_SHA256",
    "run_episode_spec",
    "trace_episode_spec",
    "error_record",
    "BenchmarkRun",
    "run_benchmark",
]

logger = logging.getLogger(__name__)


def episode_seed(testbed_seed: int, planner: str) -> int:
    """The episode seed of (testbed seed, planner): 32 bits from a ``numpy.random.SeedSequence``."""
    if isinstance(testbed_seed, bool) or not isinstance(testbed_seed, (int, np.integer)) or testbed_seed < 0:
        raise ConfigError(f"testbed seed must be a non-negative integer, got {testbed_seed!r}")
    ss = np.random.SeedSequence([int(testbed_seed), zlib.crc32(planner.encode("utf-8"))])
    return int(ss.generate_state(1, dtype=np.uint32)[0])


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
    def from_dict(cls, d: dict[str, Any]) -> EpisodeSpec:
        tb = dict(d["testbed"])
        for k in ("start", "goal"):
            if tb.get(k) is not None:
                tb[k] = tuple(float(v) for v in tb[k])
        return cls(d["planner"], TestbedSpec(**tb), float(d["timeout_s"]), d.get("map", "local"), d.get("tcbf_model"))

    @property
    def key(self) -> str:
        """Hash of everything that determines the episode (what resuming matches on).

        Besides the spec's fields: the filters' :data:`FILTER_POLICY`, the planner's
        version where its configuration changed under the same name
        (:func:`~safefilter.eval.planners.planner_version` > 1; other keys stay as they
        were), for the T-CBF planners the sha256 of the model's weights and, for the
        planners that load the learned forward model
        (:data:`~safefilter.eval.planners.LEARNED_DYNAMICS_PLANNERS`), the sha256 of its
        weights, so replacing a shipped model (or the file a path names) never reuses
        stale records.
        """
        return _hash(self._key_fields(dynamics=True))

    @property
    def legacy_key(self) -> str | None:
        """The key of this spec in records made before the learned model's weights entered the keys.

        Those records (no ``dynamics_weights_sha256`` field) are taken as made with the learned
        forward model of :data:`LEGACY_DYNAMICS_SHA256`, the only one shipped from 2026-12-12 until
        the keys changed (2026-12-22); their key is this spec's fields without it. None for planners
        that do not load the learned model (their key never changed) and once the shipped learned
        model is another one (then no old record matches: they are rerun).
        """
        if self.planner not in LEARNED_DYNAMICS_PLANNERS or _dynamics_weights_sha256() != LEGACY_DYNAMICS_SHA256:
            return None
        return _hash(self._key_fields(dynamics=False))

    def _key_fields(self, *, dynamics: bool) -> dict[str, Any]:
        d = self.to_dict()
        d["filter_policy"] = FILTER_POLICY
        if planner_version(self.planner) > 1:  # a changed configuration under the same name: a new key
            d["planner_version"] = planner_version(self.planner)
        if self.planner in TCBF_PLANNERS:
            d["tcbf_weights_sha256"] = _model_weights_sha256(self.tcbf_model)
        if dynamics and self.planner in LEARNED_DYNAMICS_PLANNERS:
            d["dynamics_weights_sha256"] = _dynamics_weights_sha256()
        return d

    @property
    def dynamics_weights_sha256(self) -> str | None:
        """sha256 of the learned forward model's weights this episode loads (None: it loads none)."""
        return _dynamics_weights_sha256() if self.planner in LEARNED_DYNAMICS_PLANNERS else None


LEGACY_DYNAMICS_SHA256 = "b1a5e41642c1999f585c7544b0caa83c088bfbdb5fcb1fb05539df55d831b9ee"
"""sha256 of ``dynamics_default.safetensors`` as shipped on 2026-12-12 (commit 0fa39ab) and unchanged
until the episode keys included it: what a record without a ``dynamics_weights_sha256`` is taken to be
made with (the oldest were committed after it shipped; they do not name their model)."""


def _hash(fields: dict[str, Any]) -> str:
    blob = json.dumps(fields, sort_keys=True, separators=(",", ":"))
    return hashlib.sha1(blob.encode("utf-8")).hexdigest()[:16]


def _file_sha256(path: Path) -> str | None:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None


def _model_weights_sha256(model: str | None) -> str | None:
    """sha256 of a T-CBF model's ``.safetensors`` (None when there is no such file)."""
    from safefilter.barriers.tcbf.io import default_model_path

    path = default_model_path() if model is None else Path(model)
    return _file_sha256(path if path.suffix == ".safetensors" else path.with_suffix(".safetensors"))


def _dynamics_weights_sha256() -> str | None:
    """sha256 of the shipped learned forward model's ``.safetensors`` (None when it is missing)."""
    from safefilter.dynamics.learned.io import default_dynamics_path

    path = default_dynamics_path()
    return _file_sha256(path if path.suffix == ".safetensors" else path.with_suffix(".safetensors"))


def find_record(done: dict[str, dict[str, Any]], spec: EpisodeSpec, key: str | None = None) -> dict[str, Any] | None:
    """The record of ``spec`` among ``done`` (key → last record of that key): by its key (``key``, when
    the caller has computed ``spec.key`` already), or by its :attr:`~EpisodeSpec.legacy_key` for a
    record made before the learned model entered the keys."""
    rec = done.get(spec.key if key is None else key)
    if rec is None:
        legacy = spec.legacy_key
        if legacy is not None:
            old = done.get(legacy)
            if old is not None and "dynamics_weights_sha256" not in old:
                rec = old
    return rec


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
    return [
        EpisodeSpec(p, tb, timeout_s, map, model if p in TCBF_PLANNERS else None) for tb in testbeds for p in planners
    ]


def _map_bounds(hm: Any) -> tuple[float, float, float, float]:
    """The area [m] a height map covers, between its outer cell centres (the env's off-map test)."""
    x0, x1, y0, y1 = (float(v) for v in hm.extent)
    return (x0, x1, y0, y1)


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
        "plan_fallback": [None if f is None else str(f) for f in res.plan_fallback],
    }


def _plan_steps(res: Any) -> tuple[int, int]:
    """(steps where the planner's barrier checked samples, steps where it rejected every checked one).

    A step counts as checked when the planner reported a barrier margin (finite
    ``plan_margin``) or fell back because every checked sample was rejected; as
    rejected in the second case (:data:`~safefilter.nominal.base.ALL_REJECTED_FALLBACKS`).
    """
    from safefilter.nominal.base import ALL_REJECTED_FALLBACKS

    rejected = np.array([f in ALL_REJECTED_FALLBACKS for f in res.plan_fallback], dtype=bool)
    checked = np.isfinite(np.asarray(res.plan_margin, dtype=np.float64)) | rejected
    return int(checked.sum()), int(rejected.sum())


def _ms(a: np.ndarray) -> list[float]:
    return [round(float(x) * 1e3, 4) for x in np.asarray(a, dtype=np.float64)]


def run_episode_spec(spec: EpisodeSpec | dict) -> dict[str, Any]:
    """Run one episode and return its record (see the module docstring)."""
    return trace_episode_spec(spec)[0]


def trace_episode_spec(spec: EpisodeSpec | dict) -> tuple[dict[str, Any], Any]:
    """Run one episode; return its record and the step-by-step :class:`~safefilter.loop.episode.EpisodeResult`.

    The record is the one :func:`run_episode_spec` returns; the result holds
    every step's state, nominal and filtered command, filter status and barrier
    values (what a diagnosis of a failed episode reads).
    """
    import torch

    from safefilter.loop.episode import run_episode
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
            ctx = PlannerContext(
                seed=seed, dt=1.0 / env.control_rate, tcbf_model=spec.tcbf_model, bounds=_map_bounds(hm)
            )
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
    plan_checked, plan_rejected = _plan_steps(res)
    return (
        {
            "planner": spec.planner,
            "planner_version": planner_version(spec.planner),
            "testbed": spec.testbed.id,
            "difficulty": spec.testbed.difficulty,
            "seed": int(spec.testbed.seed),
            "episode_seed": int(seed),
            "key": spec.key,
            "timeout_s": float(spec.timeout_s),
            "map": spec.map,
            "tcbf_model": spec.tcbf_model,
            "dynamics_weights_sha256": spec.dynamics_weights_sha256,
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
            "plan_checked_steps": plan_checked,
            "plan_rejected_steps": plan_rejected,
            "path_length": float(res.path_length),
            "final_distance": float(res.final_distance),
            "trajectory": [[round(float(x), 4), round(float(y), 4)] for x, y in res.states[:, :2]],
            "trace": _trace(res),
            "wall_s": time.perf_counter() - t0,
            "step_ms": {
                "planner": _ms(res.planner_s),
                "filter": _ms(res.filter_s) if safety_filter is not None else [],
            },
        },
        res,
    )


def error_record(spec: EpisodeSpec, error: BaseException, *, wall_s: float | None = None) -> dict[str, Any]:
    """The record of an episode that raised ``error``: event ``"error"``, not a success, no measurements.

    It has every key of a finished episode's record, so resuming, the metrics and
    the tables read it like any other: ``success``, ``rollover``, ``immobilized``,
    ``timeout`` and ``off_map`` are false, ``steps`` and ``interventions`` 0,
    ``trajectory`` empty and there is no ``trace``; what was not measured
    (``time_s``, the roll and pitch, ``path_length``, ``final_distance``,
    ``filtered``) is None. ``error`` holds ``"<ExceptionType>: <message>"``; ``wall_s``
    the time until it raised where known (in-process runs), else None.
    """
    tb = spec.testbed
    return {
        "planner": spec.planner,
        "planner_version": planner_version(spec.planner),
        "testbed": tb.id,
        "difficulty": tb.difficulty,
        "seed": int(tb.seed),
        "episode_seed": int(spec.seed),
        "key": spec.key,
        "timeout_s": float(spec.timeout_s),
        "map": spec.map,
        "tcbf_model": spec.tcbf_model,
        "dynamics_weights_sha256": spec.dynamics_weights_sha256,
        "start": None if tb.start is None else [float(v) for v in tb.start],
        "goal": None if tb.goal is None else [float(v) for v in tb.goal],
        "event": ERROR_EVENT,
        "error": f"{type(error).__name__}: {error}",
        "success": False,
        "time_s": None,
        "steps": 0,
        "mean_roll": None,
        "mean_pitch": None,
        "max_roll": None,
        "max_pitch": None,
        "rollover": False,
        "immobilized": False,
        "timeout": False,
        "off_map": False,
        "filtered": None,
        "interventions": 0,
        "plan_checked_steps": 0,
        "plan_rejected_steps": 0,
        "path_length": None,
        "final_distance": None,
        "trajectory": [],
        "wall_s": None if wall_s is None else float(wall_s),
        "step_ms": {"planner": [], "filter": []},
    }


@dataclass
class BenchmarkRun:
    """What :func:`run_benchmark` did.

    Attributes
    ----------
    records : list[dict]
        Every record of the requested specs (resumed and new), in spec order; an episode
        that raised is there as its :func:`error_record`.
    ran, skipped : int
        Episodes run now (those that raised included), and found in the results file
        (an error record found there is not skipped: the episode runs again).
    errors : dict[str, str]
        ``"<planner> on <testbed>"`` → error message, for the episodes of this run that raised
        (recorded with the event ``"error"``).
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


def _check_record(spec: EpisodeSpec, record: Any) -> dict[str, Any]:
    """A record that came back from another machine, checked like any other input: plain JSON answering ``spec``."""
    if not isinstance(record, dict):
        raise InputError(f"a worker returned a {type(record).__name__}, not an episode record")
    try:
        plain = json.loads(json.dumps(record, allow_nan=False))
    except (TypeError, ValueError) as exc:
        raise InputError(f"a worker returned an episode record that is not plain JSON: {exc}") from None
    for name, want in (("key", spec.key), ("planner", spec.planner), ("testbed", spec.testbed.id)):
        if plain.get(name) != want:
            raise InputError(
                f"a worker returned the record of another episode ({name} {plain.get(name)!r}, not {want!r})"
            )
    if not isinstance(plain.get("event"), str) or not isinstance(plain.get("success"), bool):
        raise InputError("a worker returned an episode record without its 'event' and 'success'")
    return plain


def run_benchmark(
    specs: Sequence[EpisodeSpec],
    results_path: str | os.PathLike,
    *,
    workers: int = 1,
    progress: bool = True,
    runner: Callable[[dict], dict] = run_episode_spec,
    executor: Executor | None = None,
) -> BenchmarkRun:
    """Run the specs not yet in ``results_path``, appending each record as it finishes.

    A spec whose latest record there is an error record (event ``"error"``) runs again;
    an episode that raises a :class:`~safefilter.errors.SafeFilterError` is recorded as
    an :func:`error_record` (see the module docstring).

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
        The episode function (a module-level function when ``workers > 1`` or with ``executor``).
    executor : :class:`~safefilter.parallel.Executor`, optional
        Where the episodes run instead (e.g. a :class:`~safefilter.parallel.RayExecutor`, entered
        by the caller); ``workers`` is then not used. An episode that fails there after its
        retries comes back as a :class:`~safefilter.parallel.WorkUnitError` and is recorded like
        one that raised; a record from another machine is checked first (plain JSON, the key,
        planner and testbed of its spec) and recorded as an error when it is not right.
    """
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ConfigError(f"workers must be a positive integer, got {workers!r}")
    keys = [s.key for s in specs]
    if len(set(keys)) != len(keys):
        raise InputError("the episode specs contain duplicates")
    t0 = time.perf_counter()
    path = Path(results_path)
    done = {r["key"]: r for r in load_records(path)}  # the last record of a key counts
    found = [find_record(done, s, k) for s, k in zip(specs, keys)]  # each key (two file hashes) computed once
    todo = [s for s, r in zip(specs, found) if (r or {}).get("event", ERROR_EVENT) == ERROR_EVENT]
    skipped = len(specs) - len(todo)
    errors: dict[str, str] = {}
    bar = None
    if progress and todo:
        from tqdm import tqdm

        bar = tqdm(total=len(todo), desc="episodes", unit="ep")

    def finish(
        spec: EpisodeSpec, record: dict | None, error: BaseException | None, wall_s: float | None = None
    ) -> None:
        label = f"{spec.planner} on {spec.testbed.id}"
        if error is not None:
            record = error_record(spec, error, wall_s=wall_s)
            errors[label] = record["error"]
            logger.error("episode %s raised %s (recorded as event %r)", label, errors[label], ERROR_EVENT)
        assert record is not None
        append_record(path, record)
        done[spec.key] = record
        if bar is not None:
            bar.update(1)
            bar.set_postfix_str(f"{label}: {record['event']}", refresh=False)

    try:
        if executor is None and (workers == 1 or len(todo) <= 1):
            for spec in todo:
                t_ep = time.perf_counter()
                try:
                    record = runner(spec.to_dict())
                except SafeFilterError as exc:
                    finish(spec, None, exc, time.perf_counter() - t_ep)
                else:
                    finish(spec, record, None)
        else:
            pool = ProcessExecutor(int(workers)) if executor is None else executor
            results = pool.run(runner, [s.to_dict() for s in todo], initializer=_worker_init)
            with pool if executor is None else contextlib.nullcontext(pool), contextlib.closing(results):
                for res in results:
                    spec = todo[res.index]
                    error, record = res.error, res.value
                    if error is not None and not isinstance(error, SafeFilterError):
                        raise error  # a bug or an interrupt stops the run (the pool cancels the rest)
                    if error is None and pool.remote:
                        try:
                            record = _check_record(spec, record)
                        except InputError as exc:
                            error = exc
                    finish(spec, None if error else record, error)
    finally:
        if bar is not None:
            bar.close()
    latest = (done.get(k) or r for k, r in zip(keys, found))  # a record made before the keys changed: found
    records = [r for r in latest if r is not None]
    return BenchmarkRun(records, len(todo), skipped, errors, time.perf_counter() - t0)
