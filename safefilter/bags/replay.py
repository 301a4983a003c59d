"""``replay_bag``: run a safety filter over a recorded drive, as if it had been on the robot.

For every usable control instant k of the bag (:mod:`safefilter.bags.sync`) the
filter gets the observation it would have had on the robot,

    ``TerrainObservation(state_k, map_k, last_command = executed command in effect at k,
    dt = 1 / control_rate, map_age = t_k − stamp of map_k)``

and the command sent at k as its nominal; the result records ``h_now``, ``h_next`` of the
**sent** command (what the robot actually did next, per the barrier), the command the
filter would have sent instead, its ``h_next``, the margin, the status and whether
it intervened (status other than ``"passed"``). The filter is reset at the start of
every segment (after a gap).

This is open loop: the robot drove the recorded commands, so from the first
intervention on the states are the recorded ones, not those the filtered commands
would have led to. A replay answers "where would the filter have stepped in, and
what would it have sent" — not "what would have happened".

Outputs: :meth:`ReplayResult.save_csv` (one row per step), :meth:`ReplayResult.save_json`,
:meth:`ReplayResult.plot` (the path over a mosaic of the maps with the interventions,
and h over time; :mod:`safefilter.bags.plot`).
"""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from safefilter.bags.config import ReadConfig
from safefilter.bags.mosaic import MapMosaic
from safefilter.bags.read import iter_maps
from safefilter.bags.report import ImportReport
from safefilter.bags.sync import read_run
from safefilter.barriers.observation import TerrainObservation
from safefilter.errors import ConfigError
from safefilter.robot import V4W, RobotSpec

__all__ = ["ReplayConfig", "ReplayResult", "replay_bag"]


@dataclass(frozen=True)
class ReplayConfig:
    """What :func:`replay_bag` reads and how it builds observations.

    Attributes
    ----------
    read : ReadConfig
    footprint_prior : bool
        Fill unknown cells under the robot at each segment's first instant with the ground plane
        under its wheels (:class:`~safefilter.loop.FootprintPrior`, as the simulator's closed loop
        does), for maps without the elevation mapper's own initialization. Default off: the map is
        the one the robot published.
    robot : RobotSpec
        Body size for the footprint prior.
    mosaic_resolution : float or None
        Cell size of the map mosaic for the plot [m] (None: no mosaic).
    """

    read: ReadConfig = field(default_factory=ReadConfig)
    footprint_prior: bool = False
    robot: RobotSpec = V4W
    mosaic_resolution: float | None = 0.02

    def __post_init__(self) -> None:
        if not isinstance(self.read, ReadConfig):
            raise ConfigError("ReplayConfig.read must be a ReadConfig")
        if not isinstance(self.footprint_prior, bool):
            raise ConfigError(f"ReplayConfig.footprint_prior must be True or False, got {self.footprint_prior!r}")
        r = self.mosaic_resolution
        if r is not None and not (isinstance(r, (int, float)) and math.isfinite(r) and r > 0):
            raise ConfigError(f"ReplayConfig.mosaic_resolution must be a positive size [m] or None, got {r!r}")


@dataclass
class ReplayResult:
    """One replayed bag, step by step (N usable instants).

    Attributes
    ----------
    time : ndarray (N,)
        Relative to the bag's first message [s].
    segment : ndarray of int (N,)
    state : ndarray (N, 6)
        (x, y, z, roll, pitch, yaw) [m, rad].
    u_sent : ndarray (N, 2)
        The recorded command (the filter's nominal) (v [m/s], ω [rad/s]).
    u_filtered : ndarray (N, 2)
        What the filter would have sent.
    last_command : ndarray (N, 2)
        The executed command in effect (the observation's ``last_command``).
    status : list of str (N,)
        :class:`~safefilter.filter.FilterStatus` values.
    intervened : ndarray of bool (N,)
        Status other than ``"passed"``.
    barrier_names : list of str
        The filter's row keys.
    h_now, h_next_sent, h_next_filtered, margin : dict[str, ndarray (N,)]
        Per row key: h at the instant, h_next of the sent and of the filtered command, and the
        filter's margin at its command.
    map_age : ndarray (N,)
        [s]
    report : ImportReport
        What the reading kept and dropped.
    mosaic : MapMosaic or None
        The maps pasted together (for the plot).
    seconds : float
    """

    time: np.ndarray
    segment: np.ndarray
    state: np.ndarray
    u_sent: np.ndarray
    u_filtered: np.ndarray
    last_command: np.ndarray
    status: list
    intervened: np.ndarray
    barrier_names: list
    h_now: dict
    h_next_sent: dict
    h_next_filtered: dict
    margin: dict
    map_age: np.ndarray
    report: ImportReport
    mosaic: MapMosaic | None = None
    seconds: float = 0.0

    @property
    def n_steps(self) -> int:
        return int(self.time.shape[0])

    @property
    def n_interventions(self) -> int:
        return int(self.intervened.sum())

    def summary(self) -> dict[str, Any]:
        """Scalars: steps, interventions, per status counts, least h per barrier."""
        statuses: dict[str, int] = {}
        for s in self.status:
            statuses[s] = statuses.get(s, 0) + 1
        least = {k: (float(np.nanmin(v)) if v.size and np.isfinite(v).any() else None) for k, v in self.h_now.items()}
        unsafe_sent = {k: int((v < 0).sum()) for k, v in self.h_next_sent.items()}
        return {
            "steps": self.n_steps,
            "segments": int(np.unique(self.segment).size),
            "interventions": self.n_interventions,
            "statuses": statuses,
            "min_h_now": least,
            "sent_with_h_next_below_zero": unsafe_sent,
            "seconds": round(self.seconds, 3),
        }

    def rows(self) -> list[dict[str, Any]]:
        """One dict per step (the CSV's rows)."""
        out = []
        for k in range(self.n_steps):
            row: dict[str, Any] = {
                "time_s": float(self.time[k]),
                "segment": int(self.segment[k]),
                "x": float(self.state[k, 0]),
                "y": float(self.state[k, 1]),
                "z": float(self.state[k, 2]),
                "roll": float(self.state[k, 3]),
                "pitch": float(self.state[k, 4]),
                "yaw": float(self.state[k, 5]),
                "v_sent": float(self.u_sent[k, 0]),
                "w_sent": float(self.u_sent[k, 1]),
                "v_filtered": float(self.u_filtered[k, 0]),
                "w_filtered": float(self.u_filtered[k, 1]),
                "status": self.status[k],
                "intervened": bool(self.intervened[k]),
                "map_age_s": float(self.map_age[k]),
            }
            for name in self.barrier_names:
                row[f"h_now[{name}]"] = float(self.h_now[name][k])
                row[f"h_next_sent[{name}]"] = float(self.h_next_sent[name][k])
                row[f"h_next_filtered[{name}]"] = float(self.h_next_filtered[name][k])
                row[f"margin[{name}]"] = float(self.margin[name][k])
            out.append(row)
        return out

    def save_csv(self, path: str | Path) -> Path:
        """One row per step (:meth:`rows`)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        rows = self.rows()
        with open(path, "w", newline="", encoding="utf-8") as fh:
            if rows:
                w = csv.DictWriter(fh, fieldnames=list(rows[0]))
                w.writeheader()
                w.writerows(rows)
        return path

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: summary, report and the steps (NaN → None)."""
        steps = [
            {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()}
            for r in self.rows()
        ]
        return {"summary": self.summary(), "report": self.report.to_dict(), "steps": steps}

    def save_json(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=1, allow_nan=False), encoding="utf-8")
        return path

    def plot(self, path: str | Path, *, title: str | None = None) -> Path:
        """The path over the map with the interventions, and h over time (:func:`~safefilter.bags.plot.plot_replay`)."""
        from safefilter.bags.plot import plot_replay

        return plot_replay(self, path, title=title)


def replay_bag(
    path: str | Path, safety_filter: Any, config: ReplayConfig | None = None, *, progress: bool = False
) -> ReplayResult:
    """Replay a bag through ``safety_filter`` (module docstring).

    Parameters
    ----------
    path : str or Path
        A ROS 1 ``.bag`` or a ROS 2 bag folder.
    safety_filter : SafetyFilter
        Its barriers read :class:`~safefilter.barriers.TerrainObservation` s (e.g. ``TCBFBarrier``).
    config : ReplayConfig, optional
    progress : bool

    Returns
    -------
    ReplayResult

    Raises
    ------
    BagError
        As :func:`~safefilter.bags.importer.import_bag`; at a broken message or clock reset
        the steps replayed before it are in ``error.partial`` (a ReplayResult).
    """
    config = ReplayConfig() if config is None else config
    if not isinstance(config, ReplayConfig):
        raise ConfigError(f"config must be a ReplayConfig, got {type(config).__name__}")
    if not callable(getattr(safety_filter, "filter", None)):
        raise ConfigError(f"safety_filter must have filter(u_nom, obs), got {type(safety_filter).__name__}")
    t0 = time.perf_counter()
    contents, run = read_run(path, config.read)
    report = contents.report
    steps = np.flatnonzero(run.valid)
    by_map: dict[int, list[int]] = {}
    for k in steps.tolist():
        by_map.setdefault(int(run.map_ordinal[k]), []).append(k)
    barriers = list(safety_filter.barriers)
    keys = [key for b in barriers for key in b.row_keys]
    N = steps.size
    pos = {int(k): i for i, k in enumerate(steps.tolist())}
    u_filtered = np.zeros((N, 2))
    status = [""] * N
    h_now = {k: np.full(N, np.nan) for k in keys}
    h_sent = {k: np.full(N, np.nan) for k in keys}
    h_filt = {k: np.full(N, np.nan) for k in keys}
    margin = {k: np.full(N, np.nan) for k in keys}
    mosaic = _mosaic(run, steps, config)
    prior = None
    last_segment = -1
    bar = tqdm(total=N, desc="replay", unit="step", disable=not progress)
    try:
        for ordinal, hm in iter_maps(contents, set(by_map)):
            if mosaic is not None:
                mosaic.add(hm)
            for k in by_map[ordinal]:
                i = pos[k]
                state = run.states[k]
                if run.segment[k] != last_segment:
                    last_segment = int(run.segment[k])
                    reset = getattr(safety_filter, "reset", None)
                    if callable(reset):
                        reset()
                    prior = _prior(state, hm, config) if config.footprint_prior else None
                obs = TerrainObservation(
                    state=state,
                    heightmap=prior.apply(hm) if prior is not None else hm,
                    last_command=run.u_effect[k],
                    dt=run.dt,
                    map_age=float(run.map_age[k]),
                )
                res = safety_filter.filter(run.u_sent[k], obs)
                u_filtered[i] = res.u
                status[i] = res.status.value
                for key in keys:
                    h_now[key][i] = res.h_now[key]
                    h_filt[key][i] = res.h_next[key]
                    margin[key][i] = res.margin[key]
                for b in barriers:
                    value = np.asarray(b.evaluate_next(obs, np.asarray(run.u_sent[k], dtype=np.float64))).reshape(-1)
                    for key, v in zip(b.row_keys, value):
                        h_sent[key][i] = float(v)
                bar.update(1)
    finally:
        bar.close()
    result = ReplayResult(
        time=run.time_s[steps],
        segment=run.segment[steps],
        state=run.states[steps],
        u_sent=run.u_sent[steps],
        u_filtered=u_filtered,
        last_command=run.u_effect[steps],
        status=status,
        intervened=np.array([s != "passed" for s in status], dtype=bool),
        barrier_names=keys,
        h_now=h_now,
        h_next_sent=h_sent,
        h_next_filtered=h_filt,
        margin=margin,
        map_age=run.map_age[steps],
        report=report,
        mosaic=mosaic,
        seconds=time.perf_counter() - t0,
    )
    if contents.error is not None:
        contents.error.partial = result
        raise contents.error
    return result


def _prior(state: np.ndarray, hm: Any, config: ReplayConfig) -> Any:
    from safefilter.loop.observe import FootprintPrior

    r = config.robot
    return FootprintPrior(
        state,
        length=r.length,
        width=r.width,
        wheel_radius=r.wheel_radius,
        margin=0.0,
        grid_origin=hm.origin,
        resolution=hm.resolution,
    )


def _mosaic(run: Any, steps: np.ndarray, config: ReplayConfig) -> MapMosaic | None:
    if config.mosaic_resolution is None or steps.size == 0:
        return None
    xy = run.states[steps, :2]
    return MapMosaic.around(xy, margin=1.5, resolution=float(config.mosaic_resolution))
