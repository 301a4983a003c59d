"""Counterfactual collection: branched drives → a compact log → T-CBF samples.

Three steps (the question the labels answer: :mod:`safefilter.data.branches`):

1. :func:`run_branched_drive` drives one planned drive exactly like
   :func:`~safefilter.data.collect.run_drive` (same testbed, driver, start,
   lead-in and stop rules) and, at every branched instant, saves the world,
   holds each of :func:`~safefilter.data.branches.branch_commands` and restores
   it. The branch commands come from their own random stream
   (``default_rng([seed, drive, 3])``), so the drive is the one the plain
   collection drives (tested: the same states bit for bit).
2. :func:`collect_branches` runs many drives in worker processes and writes
   them in **chunks** of ``chunk_size`` drives (``chunk_000000.npz`` …) of a
   :class:`~safefilter.data.branch_log.BranchLog`; chunks already on disk are
   skipped, so a cut-off run resumes where it stopped. The result depends on
   the seed and the configs only, not on the number of workers.
3. :func:`build_dataset` turns a log into a :class:`~safefilter.data.TransitionDataset`:
   it regenerates each testbed, replays the camera into a fresh
   :class:`~safefilter.sim.LocalMapper` and extracts, per kept branch,
   ``patch_t`` (map of t at the pose of t) and ``patch_next`` (map of t at the
   branch's pose at t+1). A sample is a branch whose labels of t and t+1 are
   both certain: ``u_t = u_next =`` the held command, ``label_unsafe`` /
   ``next_unsafe`` the branch's labels, ``state_next`` its state at t+1, and
   ``(drive_id, step)`` names the branched state (the group of a ranking).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import math
import multiprocessing
import time
import warnings
from collections.abc import Iterable
from dataclasses import asdict
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from safefilter._version import __version__
from safefilter.data.branch_log import BranchLog
from safefilter.data.branches import BranchConfig, branch_commands, run_branch
from safefilter.data.collect import (
    CollectConfig,
    DriveSpec,
    DriveStats,
    _init_worker,
    _rng,
    _testbed,
    drive_stop,
    plan_drives,
    start_drive,
)
from safefilter.data.dataset import DIFFICULTY_NAMES, DatasetMetadata, TransitionDataset
from safefilter.errors import ConfigError, FileFormatError, InputError, SimulationError
from safefilter.parallel import Executor, ProcessExecutor, in_order
from safefilter.sim.events import EventDetector
from safefilter.sim.localmap import LocalMapConfig, LocalMapper, local_heightmap
from safefilter.terrain.patches import PatchSpec, extract_patches

logger = logging.getLogger(__name__)

__all__ = [
    "run_branched_drive",
    "collect_branches",
    "load_logs",
    "build_dataset",
    "terrain_digest",
    "exact_terrain_digest",
    "CHUNK_PATTERN",
]

CHUNK_PATTERN = "chunk_{:06d}.npz"
"""File name of chunk i of a collection folder."""

_KIND_CODES = {"random": 0, "hazard": 1}


def _history(config: CollectConfig) -> int:
    """Instants of drive history a branch label needs: the stuck window plus the look-ahead."""
    lab = config.labels
    return int(math.ceil((lab.criteria.stuck_window + lab.lookahead_s) / config.dt)) + 2


def run_branched_drive(
    spec: DriveSpec, config: CollectConfig, branch: BranchConfig
) -> tuple[dict[str, np.ndarray], DriveStats]:
    """Drive one drive, branching it (module docstring); its log arrays and statistics.

    A pure function of ``spec`` and the configs (a fresh environment per drive).
    """
    env, driver, kind, _obs, info = start_drive(spec, config)
    detector = EventDetector(config.labels.criteria)
    mapper = env.mapper
    rng = _rng(spec, 3)
    keep = _history(config)
    times, states, commands = [0.0], [info["state"].copy()], [np.zeros(2)]
    obs_count = [len(mapper.observations)]
    detector.update(0.0, states[0], commands[0])
    rows: dict[str, list] = {k: [] for k in ("step", "kind", "command", "state_next", "unsafe", "certain", "reason")}
    steps_sim: list[int] = []
    end, event_at = "max_steps", None
    for k in range(config.max_steps):
        u = np.array(driver.command(info["state"], info["time"]), dtype=np.float64)
        t_idx = len(times) - 1
        if branch.branched(t_idx):
            world = env.world
            snap = world.snapshot()
            T, S, U = np.array(times[-keep:]), np.array(states[-keep:]), np.array(commands[-keep:])
            cmds, kinds = branch_commands(rng, u, branch)
            for c, kd in zip(cmds, kinds):
                out = run_branch(env, T, S, U, c, labels=config.labels, config=branch)
                world.restore(snap)
                rows["step"].append(t_idx)
                rows["kind"].append(kd)
                rows["command"].append(np.clip(c, env.action_space.low, env.action_space.high))
                rows["state_next"].append(out.state_next)
                rows["unsafe"].append(out.unsafe)
                rows["certain"].append(out.certain)
                rows["reason"].append(out.reason)
                steps_sim.append(out.steps)
        try:
            _, _, terminated, truncated, info = env.step(u)
        except SimulationError as exc:
            logger.warning("drive %d: %s; the drive ends at step %d", spec.index, exc, k)
            end = "sim_error"
            break
        s = info["state"].copy()
        cmd = np.asarray(info["command"], dtype=np.float64)
        times.append(float(info["time"]))
        states.append(s)
        commands.append(cmd)
        obs_count.append(len(mapper.observations))
        event_at, stop = drive_stop(detector, times, s, cmd, event_at, terminated or truncated, info, config)
        if stop is not None:
            end = stop
            break
    n_b = len(rows["step"])
    observations = mapper.observations
    arrays = {
        "drive_id": np.array([spec.index], dtype=np.int64),
        "drive_difficulty": np.array([DIFFICULTY_NAMES.index(spec.difficulty)], dtype=np.int8),
        "drive_testbed": np.array([spec.testbed_seed], dtype=np.int64),
        "drive_kind": np.array([_KIND_CODES[kind]], dtype=np.int8),
        "drive_steps": np.array([len(times)], dtype=np.int64),
        "drive_obs": np.array([len(observations)], dtype=np.int64),
        "step_time": np.array(times, dtype=np.float64),
        "step_state": np.array(states, dtype=np.float64).reshape(-1, 12),
        "step_command": np.array(commands, dtype=np.float64).reshape(-1, 2),
        "step_obs_count": np.array(obs_count, dtype=np.int64),
        "observations": observations,
        "branch_drive": np.full(n_b, spec.index, dtype=np.int64),
        "branch_step": np.array(rows["step"], dtype=np.int64),
        "branch_kind": np.array(rows["kind"], dtype=np.int8),
        "branch_command": np.array(rows["command"], dtype=np.float64).reshape(-1, 2),
        "branch_state_next": np.array(rows["state_next"], dtype=np.float64).reshape(-1, 12),
        "branch_unsafe": np.array(rows["unsafe"], dtype=bool).reshape(-1, 2),
        "branch_certain": np.array(rows["certain"], dtype=bool).reshape(-1, 2),
        "branch_reason": np.array(rows["reason"], dtype=np.uint8).reshape(-1, 2),
        "branch_steps": np.array(steps_sim, dtype=np.int16),
    }
    kept = arrays["branch_certain"].all(axis=1)
    stats = DriveStats(
        index=spec.index,
        kind=kind,
        steps=len(times) - 1,
        end=end,
        event_reason=0,
        samples=int(kept.sum()),
        unsafe=int((arrays["branch_unsafe"][:, 0] & kept).sum()),
    )
    return arrays, stats


DRIVE_KEY_STRIDE = 100_000
"""A dataset built from collections of different seeds whose drive ids repeat numbers its drives
``seed · DRIVE_KEY_STRIDE + id`` (:func:`build_dataset`), so no two drives share an id."""

DIGEST_QUANTUM = 1e-6
"""[m] Heights are rounded to this grid before hashing (:func:`terrain_digest`)."""


def terrain_digest(difficulty: str, testbed_seed: int) -> str:
    """A short sha256 of a generated testbed's heights on a 1 µm grid: a log records it, the rebuild checks it.

    The heights are rounded to :data:`DIGEST_QUANTUM` first, so the digest does not
    depend on the last bits of the floating-point arithmetic (vectorized math differs
    between CPUs and numpy builds) but does change with any change of the terrain.
    """
    heights = np.ascontiguousarray(_testbed(difficulty, int(testbed_seed)).heightmap.heights, dtype=np.float64)
    return hashlib.sha256(np.round(heights / DIGEST_QUANTUM).astype(np.int64).tobytes()).hexdigest()[:16]


def exact_terrain_digest(difficulty: str, testbed_seed: int) -> str:
    """The digest of the logs written before 2026-12-22 (key ``terrain_sha256``): the raw float bytes.

    It depends on the machine's floating-point arithmetic: on another CPU it differs for
    the same generator, so a mismatch is only a warning (see :func:`build_dataset`).
    """
    heights = np.ascontiguousarray(_testbed(difficulty, int(testbed_seed)).heightmap.heights, dtype=np.float64)
    return hashlib.sha256(heights.tobytes()).hexdigest()[:16]


def _run(args: tuple[DriveSpec, CollectConfig, BranchConfig]) -> tuple[dict[str, np.ndarray], DriveStats, str]:
    spec = args[0]
    arrays, stats = run_branched_drive(*args)
    return arrays, stats, terrain_digest(spec.difficulty, spec.testbed_seed)


def _metadata(seed: int, config: CollectConfig, branch: BranchConfig, extra: dict[str, Any]) -> dict[str, Any]:
    return {
        "seed": int(seed),
        "difficulty_names": list(DIFFICULTY_NAMES),
        "collect_config": config.to_dict(),
        "branch_config": branch.to_dict(),
        "library": f"safefilter {__version__}",
        **extra,
    }


def collect_branches(
    n_drives: int,
    *,
    seed: int,
    out_dir: str | Path,
    config: CollectConfig | None = None,
    branch: BranchConfig | None = None,
    workers: int = 1,
    chunk_size: int = 20,
    progress: bool = True,
    creation: dict[str, Any] | None = None,
    executor: Executor | None = None,
) -> list[Path]:
    """Run ``n_drives`` branched drives and write them to ``out_dir`` in chunks (resumable).

    Parameters
    ----------
    n_drives : int
    seed : int
        With the configs it fixes every drive and branch.
    out_dir : path
        Folder of ``chunk_*.npz`` files; chunks already there are kept (and checked to come
        from the same seed and configs), the missing ones are collected.
    config, branch : CollectConfig, BranchConfig, optional
    workers : int
        Processes (1 runs in this process); the files do not depend on it.
    chunk_size : int
        Drives per chunk file.
    progress : bool
        A tqdm bar over the drives still to run.
    creation : dict, optional
        Extra creation info for each chunk's metadata (e.g. the command line).
    executor : :class:`~safefilter.parallel.Executor`, optional
        Where the drives run instead of ``workers`` processes (e.g. a
        :class:`~safefilter.parallel.RayExecutor`): the chunks are still written here, on the
        caller's side, in drive order, so the files and the resume are the same.

    Returns
    -------
    list of Path
        Every chunk of the collection, in order.
    """
    config = CollectConfig() if config is None else config
    branch = BranchConfig() if branch is None else branch
    if not isinstance(config, CollectConfig) or not isinstance(branch, BranchConfig):
        raise ConfigError("config must be a CollectConfig and branch a BranchConfig")
    for name, v in (("workers", workers), ("chunk_size", chunk_size)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ConfigError(f"{name} must be a positive integer, got {v!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    specs = plan_drives(n_drives, seed=seed, config=config)
    chunks = [specs[i : i + chunk_size] for i in range(0, len(specs), chunk_size)]
    paths = [out / CHUNK_PATTERN.format(i) for i in range(len(chunks))]
    expect = _metadata(seed, config, branch, {})
    todo = []
    for i, (chunk, path) in enumerate(zip(chunks, paths)):
        if path.exists():
            meta = BranchLog.load(path).metadata
            for key in ("seed", "collect_config", "branch_config"):
                if meta.get(key) != json.loads(json.dumps(expect[key])):
                    raise ConfigError(f"{path} was collected with another {key}; use a new folder")
            if meta.get("drives") != [s.index for s in chunk]:
                raise ConfigError(f"{path} holds other drives than chunk {i} of this plan; use a new folder")
            continue
        todo.append(i)
    jobs = [(s, config, branch) for i in todo for s in chunks[i]]
    bar = tqdm(total=len(jobs), desc="branched drives", unit="drive", disable=not progress)
    pending: list[tuple[dict[str, np.ndarray], DriveStats, str]] = []
    samples = unsafe = 0
    order = iter(todo)
    current = next(order, None)
    t_chunk = time.perf_counter()

    def _accept(result: tuple[dict[str, np.ndarray], DriveStats, str]) -> None:
        nonlocal current, samples, unsafe, t_chunk
        pending.append(result)
        samples += result[1].samples
        unsafe += result[1].unsafe
        bar.update(1)
        bar.set_postfix(samples=samples, unsafe=unsafe)
        assert current is not None
        if len(pending) == len(chunks[current]):
            meta = _metadata(
                seed,
                config,
                branch,
                {
                    "chunk": current,
                    "drives": [s.index for s in chunks[current]],
                    "drive_stats": [asdict(r[1]) for r in pending],
                    "terrain_digest_um": {str(r[1].index): r[2] for r in pending},
                    "seconds": time.perf_counter() - t_chunk,
                    "workers": workers,
                    "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                    **(creation or {}),
                },
            )
            BranchLog.from_drives([r[0] for r in pending], meta).save(paths[current])
            pending.clear()
            t_chunk = time.perf_counter()
            current = next(order, None)

    try:
        if executor is None and (workers == 1 or len(jobs) <= 1):
            for job in jobs:
                _accept(_run(job))
        else:
            pool = ProcessExecutor(min(workers, len(jobs))) if executor is None else executor
            runs = pool.run(_run, jobs, initializer=_init_worker)
            with pool if executor is None else contextlib.nullcontext(pool), contextlib.closing(runs):
                for res in in_order(runs):  # drive order: the chunks fill as in the serial loop
                    if res.error is not None:
                        raise res.error
                    _accept(_check_branch_drive(res.value, jobs[res.index][0]) if pool.remote else res.value)
    finally:
        bar.close()
    return paths


def _check_branch_drive(result: Any, spec: DriveSpec) -> tuple[dict[str, np.ndarray], DriveStats, str]:
    """A branched drive that came back from another machine, checked like any input before it is written."""
    ok = (
        isinstance(result, tuple)
        and len(result) == 3
        and isinstance(result[0], dict)
        and all(isinstance(k, str) and isinstance(v, np.ndarray) for k, v in result[0].items())
        and isinstance(result[1], DriveStats)
        and isinstance(result[2], str)
    )
    if not ok:
        raise FileFormatError(f"drive {spec.index}: a worker returned {type(result).__name__}, not a branched drive")
    if result[1].index != spec.index:
        raise FileFormatError(f"drive {spec.index}: a worker returned drive {result[1].index}")
    return result


def load_logs(paths: Iterable[str | Path]) -> BranchLog:
    """One :class:`BranchLog` from files and/or collection folders (their ``chunk_*.npz``, in order)."""
    files: list[Path] = []
    for p in paths:
        p = Path(p)
        if p.is_dir():
            found = sorted(p.glob("chunk_*.npz"))
            if not found:
                raise FileFormatError(f"{p} holds no chunk_*.npz branch logs")
            files.extend(found)
        else:
            files.append(p)
    if not files:
        raise InputError("no branch log files given")
    return BranchLog.concat([BranchLog.load(f) for f in files])


# ------------------------------------------------------------------ patches
def _configs(meta: dict[str, Any]) -> tuple[LocalMapConfig, PatchSpec, float, str]:
    try:
        cc = meta["collect_config"]
        return (
            LocalMapConfig(**cc["local_map"]),
            PatchSpec(**cc["patch"]),
            1.0 / float(cc["control_rate"]),
            json.dumps(cc["labels"]),
        )
    except (KeyError, TypeError) as exc:
        raise FileFormatError(f"branch log metadata lacks the collection config: {exc}") from exc


def _drive_patches(args: tuple[Any, ...]) -> tuple[np.ndarray, np.ndarray, bool]:
    """patch_t, patch_next of one drive's kept branches (module docstring), and whether a
    legacy (exact-byte) terrain digest differed."""
    meta, difficulty, testbed_seed, digest, obs, obs_count, states, b_step, b_next = args
    local_cfg, patch_spec, _, _ = _configs(meta)
    kind, recorded = digest if digest is not None else (None, None)
    if kind == "um" and terrain_digest(difficulty, testbed_seed) != recorded:
        raise FileFormatError(
            f"the {difficulty!r} testbed of seed {testbed_seed} is not the terrain this log was collected on "
            "(the generator changed since): collect again"
        )
    exact_mismatch = kind == "exact" and exact_terrain_digest(difficulty, testbed_seed) != recorded
    hm = _testbed(difficulty, int(testbed_seed)).heightmap
    mapper = LocalMapper(local_cfg, hm)
    n = b_step.shape[0]
    p_t = np.empty((n, *patch_spec.shape), dtype=np.float32)
    p_n = np.empty((n, *patch_spec.shape), dtype=np.float32)
    applied = 0
    for t in np.unique(b_step):
        need = int(obs_count[t])
        mapper.replay(obs[applied:need])
        applied = need
        s = states[t]
        elev, known, origin = mapper.window(float(s[0]), float(s[1]))
        local = local_heightmap({"elevation": elev, "known": known, "map_origin": origin}, local_cfg.resolution)
        rows = np.flatnonzero(b_step == t)
        p_t[rows] = extract_patches(local, s[[0, 1, 5]], patch_spec, z_ref=s[2], nan_unknown=True).heights
        nxt = b_next[rows]
        p_n[rows] = extract_patches(local, nxt[:, [0, 1, 5]], patch_spec, z_ref=nxt[:, 2], nan_unknown=True).heights
    return p_t, p_n, exact_mismatch


def build_dataset(log: BranchLog, *, workers: int = 1, progress: bool = True) -> TransitionDataset:
    """The T-CBF samples of a branch log (module docstring): one per branch with both labels certain.

    Parameters
    ----------
    log : BranchLog
    workers : int
        Processes rebuilding patches (1: this process); the result does not depend on it.
    progress : bool
        A tqdm bar over the drives.
    """
    if not isinstance(log, BranchLog):
        raise InputError(f"log must be a BranchLog, got {type(log).__name__}")
    meta = log.metadata
    parts = meta.get("parts") or []
    names = tuple(meta.get("difficulty_names") or DIFFICULTY_NAMES)
    if names == DIFFICULTY_NAMES[: len(names)]:  # kinds are only appended: today's names keep the codes
        names = DIFFICULTY_NAMES
    _, patch_spec, dt, labels_json = _configs(meta)
    A = log.arrays
    keep = A["branch_certain"].all(axis=1) & np.isfinite(A["branch_state_next"]).all(axis=1)
    s_off, o_off = log.step_offsets(), log.obs_offsets()
    owner = log.branch_owner()  # drive row of each branch (ids repeat across joined collections)
    # per drive row: its collection's seed and terrain digest — ("um", digest) from logs since
    # 2026-12-22, ("exact", digest) from older logs (raw float bytes)
    seed_of = np.full(log.n_drives, int(meta.get("seed", -1)), dtype=np.int64)
    digest_of: list[tuple[str, str] | None] = [None] * log.n_drives
    row = 0
    for part in parts or [meta]:
        ids = part.get("drives")
        n = log.n_drives if not parts else len(ids or ())
        if parts and (ids is None or row + n > log.n_drives):
            raise FileFormatError("a joined branch log part does not list its drives ('drives' in its metadata)")
        found = {k: ("exact", v) for k, v in (part.get("terrain_sha256") or {}).items()}
        found.update({k: ("um", v) for k, v in (part.get("terrain_digest_um") or {}).items()})
        for r in range(row, row + n):
            seed_of[r] = int(part.get("seed", -1))
            digest_of[r] = found.get(str(int(A["drive_id"][r])))
        row += n
    # the dataset's drive ids: the plan index, made unique across collections when ids repeat
    drive_key = A["drive_id"].astype(np.int64)
    if np.unique(drive_key).size != drive_key.size:
        drive_key = seed_of * DRIVE_KEY_STRIDE + drive_key
    jobs, rows_of = [], []
    for i in range(log.n_drives):
        rows = np.flatnonzero(keep & (owner == i))
        if rows.size == 0:
            continue
        s0, s1 = s_off[i], s_off[i + 1]
        jobs.append(
            (
                meta,
                names[int(A["drive_difficulty"][i])],
                int(A["drive_testbed"][i]),
                digest_of[i],
                A["observations"][o_off[i] : o_off[i + 1]],
                A["step_obs_count"][s0:s1],
                A["step_state"][s0:s1],
                A["branch_step"][rows],
                A["branch_state_next"][rows],
            )
        )
        rows_of.append(rows)
    bar = tqdm(total=len(jobs), desc="patches", unit="drive", disable=not progress)
    # drives of one testbed one after another: each terrain is generated once per process
    order = sorted(range(len(jobs)), key=lambda k: (jobs[k][1], jobs[k][2]))
    done: dict[int, tuple[np.ndarray, np.ndarray, bool]] = {}
    try:
        if workers == 1 or len(jobs) <= 1:
            for k in order:
                done[k] = _drive_patches(jobs[k])
                bar.update(1)
        else:
            ctx = multiprocessing.get_context("spawn")
            with ctx.Pool(min(workers, len(jobs)), initializer=_init_worker) as pool:
                for k, out in zip(order, pool.imap(_drive_patches, [jobs[k] for k in order], chunksize=4)):
                    done[k] = out
                    bar.update(1)
    finally:
        bar.close()
    results = [done[k] for k in range(len(jobs))]
    legacy = sum(r[2] for r in results)
    if legacy:
        warnings.warn(
            f"{legacy} of {len(results)} drives were logged with an exact-byte terrain digest that differs here: "
            "such digests depend on the CPU's floating-point arithmetic (the same generator gives other last bits "
            "on another machine), so the terrain cannot be told apart from a changed generator; logs written "
            "since 2026-12-22 record a digest on a 1 µm grid that is checked strictly",
            stacklevel=2,
        )
    rows = np.concatenate(rows_of) if rows_of else np.zeros(0, dtype=np.int64)
    if results:
        patch_t = np.concatenate([r[0] for r in results])
        patch_next = np.concatenate([r[1] for r in results])
    else:
        patch_t = np.zeros((0, *patch_spec.shape), dtype=np.float32)
        patch_next = np.zeros((0, *patch_spec.shape), dtype=np.float32)
    drive_of = owner[rows]
    state_t = A["step_state"][s_off[drive_of] + A["branch_step"][rows]][:, :6]
    difficulty = A["drive_difficulty"][drive_of]
    testbed_id = difficulty.astype(np.int64) * 10_000 + A["drive_testbed"][drive_of]
    u = A["branch_command"][rows].astype(np.float32)
    metadata = DatasetMetadata(
        patch_shape=patch_spec.shape,
        patch_resolution=patch_spec.resolution,
        control_dt=dt,
        difficulty_names=names,
        criteria=json.loads(labels_json),
        patch_extra={
            "forward_offset": patch_spec.forward_offset,
            "z_ref": "robot z (state[2]) of the patch's instant",
            "unknown": "NaN (local map cells the camera has not seen)",
            "patch_next_map": "the local map of instant t (what the filter sees at t)",
            "labels": "counterfactual: the branch that holds u_t from t (safefilter.data.branches)",
            "group": "(drive_id, step) names the branched state; its samples differ only in the command",
        },
        seeds={"seed": int(meta.get("seed", -1)), "drives": int(log.n_drives)},
        creation={
            "library": f"safefilter {__version__}",
            "source": "branch log",
            "config": meta.get("collect_config"),
            "branch_config": meta.get("branch_config"),
            "chunks": len(parts) if parts else 1,
            "collection_seconds": sum(float(p.get("seconds", 0.0)) for p in parts) if parts else meta.get("seconds"),
            "collection_workers": sorted({p.get("workers") for p in parts}) if parts else meta.get("workers"),
        },
    )
    return TransitionDataset(
        patch_t=patch_t,
        u_t=u,
        patch_next=patch_next,
        u_next=u,
        state_t=state_t,
        state_next=A["branch_state_next"][rows][:, :6],
        label_unsafe=A["branch_unsafe"][rows, 0],
        next_unsafe=A["branch_unsafe"][rows, 1],
        unsafe_reason=A["branch_reason"][rows, 0],
        testbed_id=testbed_id,
        drive_id=drive_key[drive_of],
        step=A["branch_step"][rows],
        difficulty=difficulty,
        metadata=metadata,
    )
