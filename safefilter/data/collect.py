"""Drive collection: scripted tele-operated drives in the MuJoCo world, logged as T-CBF transitions.

What one drive is
-----------------
A :class:`~safefilter.sim.TerrainEnv` (10 Hz control) on a generated
training testbed (:func:`~safefilter.terrain.testbed_seeds` with
``split="train"``; every difficulty of :attr:`CollectConfig.difficulties`),
driven by a scripted operator (:mod:`safefilter.data.drivers`: smooth random
commands, or a drive aimed at a hazard). At every control instant k the log
holds the state (x, y, z, roll, pitch, yaw), the command in effect (the one
executed over the step that ended at k; zero at k = 0) and the robot's local
elevation map as the environment gives it (:func:`~safefilter.sim.local_heightmap`:
NaN where the camera has not seen the terrain).

Patches (the :mod:`safefilter.data.dataset` convention)
------------------------------------------------------
* ``patch_t`` — :func:`~safefilter.terrain.extract_patches` of the local map
  of instant t at the pose of t, heights relative to the robot's z at t
  (``z_ref = state_t[2]``), NaN where unknown;
* ``patch_next`` — the **same map of instant t** at the pose of t+1,
  relative to the z of t+1: exactly what the filter evaluates at time t
  (``h_next(u)`` reads the current map at the predicted next pose).

Labels, stops, censoring
------------------------
Instants are labelled by :func:`~safefilter.data.labels.label_drive` (the
criteria of :data:`~safefilter.data.labels.LABEL_CRITERIA` with a look-ahead).
A drive stops ``post_event_steps`` after the first instant that meets a
label criterion (a few unsafe instants past the event are kept), when the
environment ends the episode (physical rollover or immobilization, leaving
the map, its goal) or after ``max_steps``. Samples (t, t+1) are kept only
where both labels are certain (not censored by the end of the record).

Determinism and parallelism
---------------------------
Drive i is a pure function of ``(seed, i)`` and the config: its difficulty,
testbed, driver kind and every random draw come from
``numpy.random.default_rng([seed, i])``, and each drive builds a fresh
environment (so nothing carries over from an earlier drive in the same
process). :func:`collect` runs drives in ``workers`` processes
(:class:`~safefilter.parallel.ProcessExecutor`, "spawn" start method) or as
tasks on a Ray cluster (``executor=`` a :class:`~safefilter.parallel.RayExecutor`)
and keeps them in drive order, so the dataset does not depend on the number
of workers or where they ran. Workers exchange only plain NumPy arrays and
numbers with the parent (through multiprocessing's pipes or Ray's object
store); nothing is written to disk but the final ``.npz``.
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from functools import lru_cache
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from safefilter._version import __version__
from safefilter.criteria import DEFAULT_CRITERIA
from safefilter.data.dataset import DIFFICULTY_NAMES, FIELDS, DatasetMetadata, TransitionDataset
from safefilter.data.drivers import DriverConfig, make_driver
from safefilter.data.labels import LabelConfig, label_drive
from safefilter.errors import ConfigError, InputError, SimulationError
from safefilter.parallel import Executor, ProcessExecutor, in_order
from safefilter.sim.events import EventDetector
from safefilter.sim.localmap import LocalMapConfig, local_heightmap
from safefilter.terrain.generate import TERRAIN_KINDS, Testbed, generate, testbed_seeds
from safefilter.terrain.patches import PatchSpec, extract_patches

logger = logging.getLogger(__name__)

__all__ = [
    "CollectConfig",
    "DriveSpec",
    "DriveStats",
    "CollectResult",
    "plan_drives",
    "start_drive",
    "run_drive",
    "collect",
]


@dataclass(frozen=True)
class CollectConfig:
    """What :func:`collect` drives and logs.

    Attributes
    ----------
    difficulties : tuple of str
        Testbed kinds (rock difficulties or natural families, :data:`~safefilter.terrain.TERRAIN_KINDS`), taken in turn by consecutive drives.
    testbeds_per_difficulty : int
        Distinct training testbeds per difficulty (seeds of the "train" split,
        from ``testbed_offset`` on); drives cycle through them.
    testbed_offset : int
        Skip the train split's first seeds (e.g. to collect a test set on testbeds
        no other collection used).
    hazard_share : float
        Share of drives aimed at a hazard (where the testbed has one).
    max_steps : int
        Control steps per drive at most.
    post_event_steps : int
        Steps driven on after the first instant that meets a label criterion.
    control_rate : float
        [Hz].
    labels : LabelConfig
    driver : DriverConfig
    patch : PatchSpec
    local_map : LocalMapConfig
        The robot's local map (its resolution is the map handed to patch extraction).
    safe_keep : float
        Share of safe samples kept (drawn per drive; 1 keeps all). Unsafe samples are always kept.
    lead_in : float
        The drive starts as if the robot had just driven this far [m] straight to its
        start pose: the local map holds what the camera saw from every
        ``lead_in_step`` along that approach (0: the map starts empty, and the
        ground under the robot stays unknown until it has been seen from behind).
    lead_in_step : float
        [m].
    """

    difficulties: tuple[str, ...] = ("low", "medium", "high")
    testbeds_per_difficulty: int = 12
    testbed_offset: int = 0
    hazard_share: float = 0.6
    max_steps: int = 100
    post_event_steps: int = 3
    control_rate: float = 10.0
    labels: LabelConfig = field(default_factory=LabelConfig)
    driver: DriverConfig = field(default_factory=DriverConfig)
    patch: PatchSpec = field(default_factory=PatchSpec)
    local_map: LocalMapConfig = field(default_factory=LocalMapConfig)
    safe_keep: float = 1.0
    lead_in: float = 1.2
    lead_in_step: float = 0.3

    def __post_init__(self) -> None:
        diffs = tuple(self.difficulties)
        if not diffs:
            raise ConfigError("CollectConfig.difficulties must name at least one difficulty")
        for d in diffs:
            if d not in TERRAIN_KINDS or d not in DIFFICULTY_NAMES:
                raise ConfigError(f"unknown difficulty {d!r}; choose from {list(DIFFICULTY_NAMES)}")
        object.__setattr__(self, "difficulties", diffs)
        for name in ("testbeds_per_difficulty", "max_steps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"CollectConfig.{name} must be a positive integer, got {v!r}")
        for name in ("post_event_steps", "testbed_offset"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ConfigError(f"CollectConfig.{name} must be an integer ≥ 0, got {v!r}")
        for name in ("hazard_share", "safe_keep"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise ConfigError(f"CollectConfig.{name} must be in [0, 1], got {v!r}")
        if not (math.isfinite(self.lead_in) and self.lead_in >= 0):
            raise ConfigError(f"CollectConfig.lead_in must be a distance ≥ 0 [m], got {self.lead_in!r}")
        if not (math.isfinite(self.lead_in_step) and self.lead_in_step > 0):
            raise ConfigError(f"CollectConfig.lead_in_step must be a positive distance [m], got {self.lead_in_step!r}")
        if not (math.isfinite(self.control_rate) and self.control_rate > 0):
            raise ConfigError(f"CollectConfig.control_rate must be a positive rate [Hz], got {self.control_rate!r}")
        for name, cls in (
            ("labels", LabelConfig),
            ("driver", DriverConfig),
            ("patch", PatchSpec),
            ("local_map", LocalMapConfig),
        ):
            if not isinstance(getattr(self, name), cls):
                raise ConfigError(f"CollectConfig.{name} must be a {cls.__name__}")

    @property
    def dt(self) -> float:
        """Control period [s]."""
        return 1.0 / self.control_rate

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description (stored in the dataset's metadata)."""
        out = {k: v for k, v in asdict(self).items() if k not in ("labels", "driver", "patch", "local_map")}
        out["difficulties"] = list(self.difficulties)
        out["labels"] = self.labels.to_dict()
        out["driver"] = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self.driver).items()}
        out["patch"] = asdict(self.patch)
        out["local_map"] = asdict(self.local_map)
        return out


@dataclass(frozen=True)
class DriveSpec:
    """One planned drive.

    Attributes
    ----------
    index : int
        Drive number (also its ``drive_id``).
    seed : int
        The collection seed; the drive draws from ``default_rng([seed, index])``.
    difficulty : str
    testbed_seed : int
        Seed of the training testbed (``generate(difficulty, seed=testbed_seed)``).
    testbed_id : int
        ``DIFFICULTY_NAMES.index(difficulty) · 10_000 + testbed_seed``: one id per terrain.
    kind : str
        Driver kind (a key of :data:`~safefilter.data.drivers.DRIVERS`).
    """

    index: int
    seed: int
    difficulty: str
    testbed_seed: int
    testbed_id: int
    kind: str


@dataclass(frozen=True)
class DriveStats:
    """What happened in one drive.

    Attributes
    ----------
    index : int
    kind : str
        Driver kind actually used ("hazard" drives on a testbed without hazards drive "random").
    steps : int
        Control steps driven.
    end : str
        Why it stopped: ``"label_event"``, an environment event (``"rollover"``,
        ``"immobilized"``, ``"off_map"``, ``"goal"``), ``"max_steps"`` or ``"sim_error"``.
    event_reason : int
        Reason bits of the first instant that met a label criterion (0: none).
    samples, unsafe : int
        Samples kept and how many are unsafe.
    """

    index: int
    kind: str
    steps: int
    end: str
    event_reason: int
    samples: int
    unsafe: int


@dataclass(frozen=True)
class CollectResult:
    """What :func:`collect` returns: the dataset and per-drive statistics."""

    dataset: TransitionDataset
    drives: list[DriveStats]
    seconds: float


# ------------------------------------------------------------------ planning
def _rng(spec: DriveSpec, salt: int) -> np.random.Generator:
    return np.random.default_rng([spec.seed, spec.index, salt])


def plan_drives(n_drives: int, *, seed: int, config: CollectConfig | None = None, offset: int = 0) -> list[DriveSpec]:
    """The drives :func:`collect` runs, in order.

    Parameters
    ----------
    n_drives : int
    seed : int
        Non-negative.
    config : CollectConfig, optional
    offset : int
        Index of the first drive (to extend an earlier collection with the same seed).
    """
    config = CollectConfig() if config is None else config
    if isinstance(n_drives, bool) or not isinstance(n_drives, int) or n_drives < 0:
        raise ConfigError(f"n_drives must be a non-negative integer, got {n_drives!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"seed must be a non-negative integer, got {seed!r}")
    diffs = config.difficulties
    seeds = {d: _seeds(d, config) for d in diffs}
    specs = []
    for i in range(offset, offset + n_drives):
        d = diffs[i % len(diffs)]
        tb_seed = seeds[d][(i // len(diffs)) % config.testbeds_per_difficulty]
        rng = np.random.default_rng([int(seed), i, 0])
        kind = "hazard" if rng.random() < config.hazard_share else "random"
        specs.append(DriveSpec(i, int(seed), d, int(tb_seed), DIFFICULTY_NAMES.index(d) * 10_000 + int(tb_seed), kind))
    return specs


def _seeds(difficulty: str, config: CollectConfig) -> list[int]:
    return testbed_seeds(difficulty, config.testbeds_per_difficulty, split="train", offset=config.testbed_offset)


@lru_cache(maxsize=8)
def _testbed(difficulty: str, seed: int) -> Testbed:
    return generate(difficulty, seed=seed)


# ------------------------------------------------------------------ one drive
def _goal_far_from(testbed: Testbed, x: float, y: float) -> tuple[float, float]:
    """A goal in the map corner farthest from (x, y): it must exist for the env but is not driven to."""
    x0, x1, y0, y1 = testbed.heightmap.extent
    gx = x0 + 0.05 if x > 0.5 * (x0 + x1) else x1 - 0.05
    gy = y0 + 0.05 if y > 0.5 * (y0 + y1) else y1 - 0.05
    return gx, gy


def _lead_in(env: Any, testbed: Testbed, start: tuple[float, float, float], config: CollectConfig) -> dict:
    """Let the camera look from poses behind the start (see ``CollectConfig.lead_in``); the new observation maps."""
    x, y, yaw = start
    hm = testbed.heightmap
    cam = config.local_map
    c, s = math.cos(yaw), math.sin(yaw)
    n = int(math.floor(config.lead_in / config.lead_in_step + 1e-9))
    for k in range(n, 0, -1):
        d = k * config.lead_in_step
        bx, by = x - d * c, y - d * s
        if not bool(hm.contains(bx, by)):
            continue
        ground = float(hm.height_at(bx, by))
        env.mapper.observe(
            (bx + cam.camera_forward * c, by + cam.camera_forward * s, ground + cam.camera_height), yaw=yaw
        )
    elev, known, origin = env.mapper.window(x, y)
    return {"elevation": elev, "known": known, "map_origin": origin}


def start_drive(spec: DriveSpec, config: CollectConfig) -> tuple[Any, Any, str, dict, dict]:
    """The environment, driver, driver kind, first observation and info of a drive, reset at its start.

    A pure function of ``spec`` and ``config`` (a fresh :class:`~safefilter.sim.TerrainEnv`); the
    local map already holds the lead-in's view (``CollectConfig.lead_in``).
    """
    from safefilter.sim.env import TerrainEnv

    testbed = _testbed(spec.difficulty, spec.testbed_seed)
    dt = config.dt
    kind = spec.kind if testbed.hazards or spec.kind != "hazard" else "random"
    driver = make_driver(kind, testbed, _rng(spec, 1), config.driver, dt)
    start = driver.start_pose()
    env = TerrainEnv(
        heightmap=testbed.heightmap,
        control_rate=config.control_rate,
        timeout=(config.max_steps + 1) * dt,
        criteria=DEFAULT_CRITERIA,
        local_map=config.local_map,
    )
    obs, info = env.reset(options={"start": start, "goal": _goal_far_from(testbed, start[0], start[1])})
    if config.lead_in > 0:
        obs = _lead_in(env, testbed, (float(info["state"][0]), float(info["state"][1]), start[2]), config)
    return env, driver, kind, obs, info


def drive_stop(
    detector: EventDetector,
    times: list[float],
    state: np.ndarray,
    command: np.ndarray,
    event_at: int | None,
    episode_over: bool,
    info: dict,
    config: CollectConfig,
) -> tuple[int | None, str | None]:
    """After instant ``len(times) − 1`` of a drive: the first label-event instant so far, and why the drive
    stops now (an environment event, ``"label_event"`` ``post_event_steps`` after the first label event) or None."""
    if event_at is None and detector.update(times[-1], state, command) in ("rollover", "immobilized"):
        event_at = len(times) - 1
    if episode_over:
        return event_at, str(info["event"])
    if event_at is not None and len(times) - 1 - event_at >= config.post_event_steps:
        return event_at, "label_event"
    return event_at, None


def run_drive(spec: DriveSpec, config: CollectConfig) -> tuple[dict[str, np.ndarray], DriveStats]:
    """Drive one drive and return its samples (the schema's arrays) and statistics.

    A pure function of ``spec`` and ``config`` (a fresh environment per drive).
    """
    env, driver, kind, obs, info = start_drive(spec, config)
    res = config.local_map.resolution
    spec_p = config.patch
    detector = EventDetector(config.labels.criteria)

    times, states, commands = [0.0], [info["state"][:6].copy()], [np.zeros(2)]
    local = local_heightmap(obs, res)  # the robot's map at the latest instant
    detector.update(0.0, states[0], commands[0])
    patch_t = [extract_patches(local, states[0][[0, 1, 5]], spec_p, z_ref=states[0][2], nan_unknown=True).heights]
    patch_next: list[np.ndarray] = []
    end, event_at = "max_steps", None
    for k in range(config.max_steps):
        u = driver.command(info["state"], info["time"])
        try:
            obs, _, terminated, truncated, info = env.step(np.array(u, dtype=np.float64))
        except SimulationError as exc:
            logger.warning("drive %d: %s; the drive ends at step %d", spec.index, exc, k)
            end = "sim_error"
            break
        s = info["state"][:6].copy()
        cmd = np.asarray(info["command"], dtype=np.float64)
        # the map of the previous instant at this pose: that sample's patch_next
        patch_next.append(extract_patches(local, s[[0, 1, 5]], spec_p, z_ref=s[2], nan_unknown=True).heights)
        times.append(float(info["time"]))
        states.append(s)
        commands.append(cmd)
        local = local_heightmap(obs, res)
        patch_t.append(extract_patches(local, s[[0, 1, 5]], spec_p, z_ref=s[2], nan_unknown=True).heights)
        event_at, stop = drive_stop(detector, times, s, cmd, event_at, terminated or truncated, info, config)
        if stop is not None:
            end = stop
            break

    T = len(times)
    S = np.array(states)
    U = np.array(commands)
    labels = label_drive(np.array(times), S, U, config.labels)
    keep = labels.certain[:-1] & labels.certain[1:]  # sample t needs t and t+1
    unsafe = labels.unsafe[:-1]
    if config.safe_keep < 1.0:
        keep &= unsafe | (_rng(spec, 2).random(T - 1) < config.safe_keep)
    idx = np.flatnonzero(keep)
    n = idx.size
    arrays = {
        "patch_t": np.array([patch_t[i] for i in idx], dtype=np.float32).reshape(n, *spec_p.shape),
        "u_t": U[idx].astype(np.float32),
        "patch_next": np.array([patch_next[i] for i in idx], dtype=np.float32).reshape(n, *spec_p.shape),
        "u_next": U[idx + 1].astype(np.float32),
        "state_t": S[idx],
        "state_next": S[idx + 1],
        "label_unsafe": labels.unsafe[idx],
        "next_unsafe": labels.unsafe[idx + 1],
        "unsafe_reason": labels.reason[idx],
        "testbed_id": np.full(n, spec.testbed_id, dtype=np.int64),
        "drive_id": np.full(n, spec.index, dtype=np.int64),
        "step": idx.astype(np.int64),
        "difficulty": np.full(n, DIFFICULTY_NAMES.index(spec.difficulty), dtype=np.int8),
    }
    stats = DriveStats(
        index=spec.index,
        kind=kind,
        steps=T - 1,
        end=end,
        event_reason=int(labels.met[labels.first_event]) if labels.first_event is not None else 0,
        samples=int(n),
        unsafe=int(labels.unsafe[idx].sum()),
    )
    return arrays, stats


def _run(args: tuple[DriveSpec, CollectConfig]) -> tuple[dict[str, np.ndarray], DriveStats]:
    return run_drive(*args)


def _init_worker() -> None:
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover - torch is a core dependency
        pass


# ------------------------------------------------------------------ many drives
def collect(
    n_drives: int,
    *,
    seed: int,
    config: CollectConfig | None = None,
    workers: int = 1,
    progress: bool = True,
    creation: dict[str, Any] | None = None,
    executor: Executor | None = None,
) -> CollectResult:
    """Run ``n_drives`` drives and gather them into one :class:`TransitionDataset`.

    Parameters
    ----------
    n_drives : int
    seed : int
        Non-negative; with the config it fixes every drive (see the module docstring).
    config : CollectConfig, optional
    workers : int
        Processes (1 runs in this process). The result does not depend on it.
    progress : bool
        A tqdm bar over the drives.
    creation : dict, optional
        Extra creation info for the metadata (e.g. the command line).
    executor : :class:`~safefilter.parallel.Executor`, optional
        Where the drives run instead (e.g. a :class:`~safefilter.parallel.RayExecutor`, entered by
        the caller); ``workers`` is then not used, and the dataset is the same. A drive that
        fails (on Ray: after its retries, as a :class:`~safefilter.parallel.WorkUnitError`) stops
        the collection with its error, as in this process; arrays from another machine are
        checked against the schema before they are kept.

    Returns
    -------
    CollectResult
    """
    config = CollectConfig() if config is None else config
    if not isinstance(config, CollectConfig):
        raise ConfigError(f"config must be a CollectConfig, got {type(config).__name__}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"workers must be a positive integer, got {workers!r}")
    specs = plan_drives(n_drives, seed=seed, config=config)
    t0 = time.perf_counter()
    bar = tqdm(total=len(specs), desc="collect drives", unit="drive", disable=not progress)
    results: list[tuple[dict[str, np.ndarray], DriveStats]] = []
    jobs = [(s, config) for s in specs]
    try:
        if executor is None and (workers == 1 or len(specs) <= 1):
            for job in jobs:
                results.append(_run(job))
                bar.update(1)
                bar.set_postfix(unsafe=sum(r[1].unsafe for r in results))
        else:
            pool = ProcessExecutor(workers) if executor is None else executor
            runs = pool.run(_run, jobs, initializer=_init_worker)
            with pool if executor is None else contextlib.nullcontext(pool), contextlib.closing(runs):
                for res in in_order(runs):  # drive order, as the serial loop
                    if res.error is not None:
                        raise res.error
                    out = _check_drive(res.value, specs[res.index], config.patch) if pool.remote else res.value
                    results.append(out)
                    bar.update(1)
                    bar.set_postfix(unsafe=sum(r[1].unsafe for r in results))
    finally:
        bar.close()
    seconds = time.perf_counter() - t0
    metadata = DatasetMetadata(
        patch_shape=config.patch.shape,
        patch_resolution=config.patch.resolution,
        control_dt=config.dt,
        difficulty_names=DIFFICULTY_NAMES,
        criteria=config.labels.to_dict(),
        patch_extra={
            "forward_offset": config.patch.forward_offset,
            "z_ref": "robot z (state[2]) of the patch's instant",
            "unknown": "NaN (local map cells the camera has not seen)",
            "map": f"TerrainEnv local map, {config.local_map.resolution} m cells",
            "patch_next_map": "the local map of instant t (what the filter sees at t)",
        },
        seeds={
            "seed": int(seed),
            "drives": int(n_drives),
            "testbed_seeds": {d: _seeds(d, config) for d in config.difficulties},
        },
        creation={
            "library": f"safefilter {__version__}",
            "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "config": config.to_dict(),
            **(creation or {}),
        },
    )
    if results:
        merged = {name: np.concatenate([arrays[name] for arrays, _ in results], axis=0) for name in FIELDS}
    else:
        merged = {
            name: np.zeros((0, *_trailing(name, config.patch)), dtype=spec.dtype) for name, spec in FIELDS.items()
        }
    dataset = TransitionDataset(**merged, metadata=metadata)
    return CollectResult(dataset=dataset, drives=[s for _, s in results], seconds=seconds)


def _check_drive(value: Any, spec: DriveSpec, patch: PatchSpec) -> tuple[dict[str, np.ndarray], DriveStats]:
    """A drive's result from another machine, checked like any other input: the schema's arrays, of this drive.

    The names, dtypes and shapes of :data:`~safefilter.data.dataset.FIELDS` (no object arrays), one length,
    every sample of drive ``spec.index``; the merged dataset then passes the checks of a loaded file.
    """
    if not (isinstance(value, tuple) and len(value) == 2 and isinstance(value[0], dict)):
        raise InputError(f"drive {spec.index}: a worker returned a {type(value).__name__}, not (arrays, stats)")
    arrays, stats = value
    if not isinstance(stats, DriveStats) or stats.index != spec.index:
        raise InputError(f"drive {spec.index}: a worker returned the statistics of another drive")
    if set(arrays) != set(FIELDS):
        raise InputError(f"drive {spec.index}: a worker returned the arrays {sorted(arrays)}, not {sorted(FIELDS)}")
    n = stats.samples
    for name, field_spec in FIELDS.items():
        arr = arrays[name]
        shape = (n, *_trailing(name, patch))
        if not isinstance(arr, np.ndarray) or arr.dtype != np.dtype(field_spec.dtype) or arr.shape != shape:
            got = f"{arr.dtype} {arr.shape}" if isinstance(arr, np.ndarray) else type(arr).__name__
            raise InputError(f"drive {spec.index}: array {name} from a worker is {got}, not {field_spec.dtype} {shape}")
    if not (arrays["drive_id"] == spec.index).all():
        raise InputError(f"drive {spec.index}: a worker returned samples of another drive")
    return arrays, stats


def _trailing(name: str, patch: PatchSpec) -> tuple[int, ...]:
    rows, cols = patch.shape
    return tuple(rows if d == "rows" else cols if d == "cols" else d for d in FIELDS[name].trailing)
