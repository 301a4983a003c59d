"""The closed loop: the nominal proposes, the filter projects, physics steps.

:func:`run_episode` drives one episode of a :class:`~safefilter.sim.TerrainEnv`
(or any gymnasium env with the same observation and info layout) and returns an
:class:`EpisodeResult` with everything that happened, step by step.

One control step ``k`` (``obs``/``info`` are what the env returned last)
-------------------------------------------------------------------------
1. **Observe**: ``tobs = observe(obs, info)`` — by default an
   :class:`~safefilter.loop.observe.EnvObserver` building a
   :class:`~safefilter.barriers.observation.TerrainObservation` (measured pose,
   the robot's *local* elevation map with NaN where unknown — except under the
   robot's start pose, filled with the plane under its wheels, see
   :mod:`safefilter.loop.observe` —, the last applied command, dt).
2. **Plan**: ``u_nom = controller.act(state6, terrain, goal)`` with ``state6``
   the pose (x, y, z, roll, pitch, yaw) from ``info["state"]`` and ``goal`` the
   env's goal. Which map the planner gets is ``planner_map``
   (:data:`PLANNER_MAPS`):

   * ``"observed"`` (default): ``tobs.heightmap`` — the same local map the
     barriers see, as a real robot plans on its own map. The MPPI planner's
     :class:`~safefilter.dynamics.HeightField` fills unknown cells with the
     lowest known height, so rollouts into unseen terrain look like driving
     into a hole (costly tilt) rather than onto flat ground.
   * ``"full"``: the whole testbed (``env.heightmap``) — privileged; an upper
     bound on what a planner with a perfect map does.
   * ``"none"``: ``None`` (controllers that ignore the terrain, e.g.
     :class:`~safefilter.nominal.GoToGoalController`).

   Controllers that hold a barrier themselves (``GoalStabilityMPC`` in reject
   or penalty mode) need the same observation as the filter: when the
   controller's ``act`` takes an ``obs`` keyword argument (checked once with
   :func:`inspect.signature`; a ``controller.accepts_obs`` attribute, when
   present, overrides the check) it is called as ``act(state6, terrain, goal,
   obs=tobs)``.
3. **Filter** (when ``safety_filter`` is given): ``res =
   safety_filter.filter(u_nom, tobs)``; the command sent is ``res.u``, the
   step counts as an intervention when ``res.status`` is not
   :attr:`~safefilter.filter.FilterStatus.PASSED`. Without a filter the
   command sent is ``u_nom``.
4. **Step**: ``env.step(command)``.

The loop ends when the env terminates or truncates (``info["event"]`` names
why: ``"goal"``, ``"rollover"``, ``"immobilized"``, ``"off_map"``,
``"timeout"``) or after ``max_steps`` steps (then :attr:`EpisodeResult.event`
is ``None``). ``run_episode`` resets the env (``seed``, ``options``), the
observer (``observe.reset()`` when it has one), the controller
(``controller.reset(seed=seed)``) and the filter (``safety_filter.reset()``) first.

What is recorded
----------------
N steps; arrays along the first axis. ``states``/``time`` have N + 1 rows
(the state after ``reset`` first). Per step: nominal and sent commands, the
command the env applied (its action box clips), the filter status, per-barrier
``h_now``, ``h_next`` and margin (at the returned command), the controller's
own barrier diagnostics (rejected samples, margin, fallback) when it reports a
:class:`~safefilter.nominal.PlanInfo`, the reward, the env event, and wall
times of observing, planning, filtering and the env step [s].
:meth:`EpisodeResult.to_dict` gives a JSON-ready record (summary plus, by
default, the arrays as lists) and :meth:`EpisodeResult.from_dict` reads it back.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from time import perf_counter
from typing import Any

import numpy as np

from safefilter.errors import ConfigError, InputError
from safefilter.loop.observe import EnvObserver

__all__ = ["EpisodeResult", "run_episode", "PLANNER_MAPS", "UNSAFE_EVENTS", "accepts_obs"]

UNSAFE_EVENTS: tuple[str, ...] = ("rollover", "immobilized", "off_map")
"""Events that count as an unsafe end of an episode."""

_UNFILTERED = "unfiltered"
"""Status recorded for steps without a safety filter."""


def _map_observed(env: Any, tobs: Any) -> Any:
    hm = getattr(tobs, "heightmap", None)
    if hm is None:
        raise ConfigError(
            "planner_map='observed' needs an observation with a .heightmap (TerrainObservation); "
            "use planner_map='full' or 'none' with this observe callable"
        )
    return hm


def _map_full(env: Any, tobs: Any) -> Any:
    hm = getattr(env.unwrapped, "heightmap", None)
    if hm is None:
        raise ConfigError(f"planner_map='full' needs an env with a .heightmap (TerrainEnv), got {type(env).__name__}")
    return hm


#: Registry of the planner's terrain: name → ``source(env, observation) -> terrain``.
PLANNER_MAPS: dict[str, Callable[[Any, Any], Any]] = {
    "observed": _map_observed,
    "full": _map_full,
    "none": lambda env, tobs: None,
}


def accepts_obs(controller: Any) -> bool:
    """Whether ``controller.act`` takes the barrier observation as ``obs=`` (see the module docstring)."""
    flag = getattr(controller, "accepts_obs", None)
    if flag is not None:
        return bool(flag)
    try:
        params = inspect.signature(controller.act).parameters
    except (TypeError, ValueError):
        return False
    return "obs" in params or any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())


@dataclass
class EpisodeResult:
    """One closed-loop episode, step by step (N steps).

    Attributes
    ----------
    dt : float
        Control period [s].
    goal : ndarray (2,)
        Goal (x, y) [m].
    time : ndarray (N + 1,)
        Simulated time after reset and after each step [s].
    states : ndarray (N + 1, 12)
        (x, y, z, roll, pitch, yaw, vx, vy, vz, wx, wy, wz) after reset and after each
        step [m, rad, body-frame m/s and rad/s].
    nominal : ndarray (N, 2)
        The controller's command (v [m/s], ω [rad/s]).
    command : ndarray (N, 2)
        The command sent to the env (the filter's output, or ``nominal`` unfiltered).
    applied : ndarray (N, 2)
        The command the env applied (``info["command"]``: ``command`` clipped to its action box).
    status : list[str] (N,)
        :class:`~safefilter.filter.FilterStatus` value per step (``"passed"``,
        ``"projected"``, ...) or ``"unfiltered"``.
    barrier_names : list[str]
        The filter's barriers (empty without a filter).
    h_now, h_next, margin : dict[str, ndarray (N,)]
        Per barrier: h at the current state, h_next at the returned command, and
        ``h_next − (1 − γ) h_now``.
    plan_rejected : ndarray of int (N,)
        Samples the controller's own barrier rejected (0 without one).
    plan_margin : ndarray (N,)
        The controller's barrier margin at its command (NaN without a barrier).
    plan_fallback : list[str | None] (N,)
        The controller's fallback, if any (``PlanInfo.fallback``).
    reward : ndarray (N,)
    events : list[str | None] (N,)
        ``info["event"]`` after each step (``None`` while the episode runs).
    event : str or None
        What ended the episode; ``None`` when ``max_steps`` stopped it first.
    observe_s, planner_s, filter_s, env_s : ndarray (N,)
        Wall time of each part of the step [s] (``filter_s`` is 0 without a filter).
    filter_barrier_s, filter_qp_s : ndarray (N,)
        Inside the filter: time in barrier calls and in QP solves [s].
    seed : int or None
        The seed given to ``run_episode``.
    """

    dt: float
    goal: np.ndarray
    time: np.ndarray
    states: np.ndarray
    nominal: np.ndarray
    command: np.ndarray
    applied: np.ndarray
    status: list
    barrier_names: list
    h_now: dict
    h_next: dict
    margin: dict
    plan_rejected: np.ndarray
    plan_margin: np.ndarray
    plan_fallback: list
    reward: np.ndarray
    events: list
    event: str | None
    observe_s: np.ndarray
    planner_s: np.ndarray
    filter_s: np.ndarray
    env_s: np.ndarray
    filter_barrier_s: np.ndarray
    filter_qp_s: np.ndarray
    seed: int | None = None
    meta: dict = field(default_factory=dict)
    """Free-form JSON-compatible labels (e.g. ``{"testbed_seed": 10003}``), kept by to_dict."""

    # ------------------------------------------------------------------ summaries
    @property
    def n_steps(self) -> int:
        return int(self.nominal.shape[0])

    @property
    def filtered(self) -> bool:
        """Whether a safety filter ran."""
        return any(s != _UNFILTERED for s in self.status)

    @property
    def success(self) -> bool:
        """The episode ended at the goal."""
        return self.event == "goal"

    @property
    def unsafe(self) -> bool:
        """The episode ended in an unsafe event (:data:`UNSAFE_EVENTS`)."""
        return self.event in UNSAFE_EVENTS

    @property
    def time_s(self) -> float:
        """Simulated duration of the episode [s]."""
        return float(self.time[-1] - self.time[0])

    @property
    def intervened(self) -> np.ndarray:
        """(N,) bool: the filter changed the command (status other than ``"passed"``)."""
        return np.array([s not in ("passed", _UNFILTERED) for s in self.status], dtype=bool)

    @property
    def n_interventions(self) -> int:
        return int(self.intervened.sum())

    @property
    def intervention_points(self) -> np.ndarray:
        """(k, 2) world (x, y) [m] of the robot at the steps where the filter intervened."""
        return self.states[:-1][self.intervened, :2]

    @property
    def roll(self) -> np.ndarray:
        return self.states[:, 3]

    @property
    def pitch(self) -> np.ndarray:
        return self.states[:, 4]

    @property
    def mean_abs_roll(self) -> float:
        """Mean |roll| over the N + 1 recorded states [rad]."""
        return float(np.mean(np.abs(self.roll)))

    @property
    def max_abs_roll(self) -> float:
        return float(np.max(np.abs(self.roll)))

    @property
    def mean_abs_pitch(self) -> float:
        """Mean |pitch| over the N + 1 recorded states [rad]."""
        return float(np.mean(np.abs(self.pitch)))

    @property
    def max_abs_pitch(self) -> float:
        return float(np.max(np.abs(self.pitch)))

    @property
    def path_length(self) -> float:
        """Planar length of the driven path [m]."""
        d = np.diff(self.states[:, :2], axis=0)
        return float(np.hypot(d[:, 0], d[:, 1]).sum())

    @property
    def final_distance(self) -> float:
        """Planar distance from the last state to the goal [m]."""
        return float(math.hypot(*(self.states[-1, :2] - self.goal)))

    @property
    def total_reward(self) -> float:
        return float(self.reward.sum())

    def summary(self) -> dict[str, Any]:
        """The scalar results as a JSON-compatible dict (no arrays)."""

        def med_ms(a: np.ndarray) -> float | None:
            return float(np.median(a) * 1e3) if a.size else None

        return {
            "event": self.event,
            "success": self.success,
            "unsafe": self.unsafe,
            "n_steps": self.n_steps,
            "time_s": self.time_s,
            "path_length": self.path_length,
            "final_distance": self.final_distance,
            "mean_abs_roll": self.mean_abs_roll,
            "max_abs_roll": self.max_abs_roll,
            "mean_abs_pitch": self.mean_abs_pitch,
            "max_abs_pitch": self.max_abs_pitch,
            "filtered": self.filtered,
            "n_interventions": self.n_interventions,
            "total_reward": self.total_reward,
            "median_planner_ms": med_ms(self.planner_s),
            "median_filter_ms": med_ms(self.filter_s),
            "median_env_ms": med_ms(self.env_s),
        }

    # ------------------------------------------------------------------ serialization
    _ARRAYS = (
        "time",
        "states",
        "nominal",
        "command",
        "applied",
        "plan_rejected",
        "plan_margin",
        "reward",
        "observe_s",
        "planner_s",
        "filter_s",
        "env_s",
        "filter_barrier_s",
        "filter_qp_s",
    )
    _LISTS = ("status", "barrier_names", "plan_fallback", "events")
    _PER_BARRIER = ("h_now", "h_next", "margin")

    def to_dict(self, *, arrays: bool = True) -> dict[str, Any]:
        """A JSON-compatible record: ``{"summary": ..., "dt", "goal", "seed", "meta", ...}``.

        With ``arrays=True`` (default) every per-step array is included as nested
        lists (NaN is written as ``None``), so :meth:`from_dict` restores the result.
        With ``arrays=False`` only the summary, dt, goal, seed and meta.
        """
        d: dict[str, Any] = {
            "summary": self.summary(),
            "dt": float(self.dt),
            "goal": _jsonable(self.goal),
            "seed": self.seed,
            "meta": dict(self.meta),
        }
        if arrays:
            d["event"] = self.event
            for name in self._ARRAYS:
                d[name] = _jsonable(getattr(self, name))
            for name in self._LISTS:
                d[name] = list(getattr(self, name))
            for name in self._PER_BARRIER:
                d[name] = {k: _jsonable(v) for k, v in getattr(self, name).items()}
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EpisodeResult:
        """Inverse of :meth:`to_dict` (needs ``arrays=True``); :class:`InputError` on a malformed record."""
        try:
            n = len(d["nominal"])
            kw: dict[str, Any] = {
                "dt": float(d["dt"]),
                "goal": _array(d["goal"]).reshape(2),
                "seed": d.get("seed"),
                "meta": dict(d.get("meta") or {}),
                "event": d["event"],
            }
            for name in cls._ARRAYS:
                kw[name] = _array(d[name])
            for name in ("nominal", "command", "applied"):
                kw[name] = kw[name].reshape(n, 2)
            kw["states"] = kw["states"].reshape(n + 1, -1)
            kw["plan_rejected"] = kw["plan_rejected"].astype(np.int64)
            for name in cls._LISTS:
                kw[name] = list(d[name])
            for name in cls._PER_BARRIER:
                kw[name] = {k: _array(v) for k, v in d[name].items()}
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(
                f"not an EpisodeResult record (to_dict(arrays=True)): {type(exc).__name__}: {exc}"
            ) from exc
        return cls(**kw)


def _jsonable(a: Any) -> Any:
    """An array as nested lists with NaN → None."""
    arr = np.asarray(a)
    if arr.dtype.kind == "f":
        obj = arr.astype(object)
        obj[np.isnan(arr)] = None
        return obj.tolist()
    return arr.tolist()


def _array(v: Any) -> np.ndarray:
    return np.array(v, dtype=np.float64) if not isinstance(v, np.ndarray) else v.astype(np.float64)


# ---------------------------------------------------------------------- the loop
def run_episode(
    env: Any,
    controller: Any,
    safety_filter: Any = None,
    *,
    seed: int | None = None,
    options: dict | None = None,
    max_steps: int | None = None,
    observe: Callable[[dict, dict], Any] | str | None = None,
    planner_map: str = "observed",
    progress: bool = False,
    meta: dict | None = None,
) -> EpisodeResult:
    """Drive one episode in closed loop (see the module docstring).

    Parameters
    ----------
    env : gymnasium.Env
        A :class:`~safefilter.sim.TerrainEnv` (or a wrapper of one whose
        observation and info keep its layout: ``info["state"]``, ``info["event"]``,
        ``info["command"]``, ``info["map_origin"]`` and a ``goal`` attribute on
        ``env.unwrapped`` or ``obs["goal"]``).
    controller : Controller
        ``act(state (6,), terrain, goal (2,)[, obs=...]) -> (2,)`` and ``reset(seed=...)``.
    safety_filter : SafetyFilter, optional
        Projects every command; ``None`` drives the nominal unfiltered.
    seed : int, optional
        Passed to ``env.reset(seed=...)`` and ``controller.reset(seed=...)``.
    options : dict, optional
        ``env.reset(options=...)`` (``"heightmap"``, ``"start"``, ``"goal"`` for TerrainEnv).
    max_steps : int, optional
        Stop after this many steps even if the env has not ended the episode.
    observe : callable ``(obs, info) -> observation``, ``"local"``, ``"full"`` or None
        Builds what the barriers (filter and controller) read. ``None`` or
        ``"local"``: :class:`~safefilter.loop.observe.EnvObserver` on the local
        map; ``"full"``: on the whole testbed (privileged).
    planner_map : str
        Key of :data:`PLANNER_MAPS`: ``"observed"`` (the observation's map),
        ``"full"`` or ``"none"``.
    progress : bool
        Show a tqdm bar (steps, distance to the goal).
    meta : dict, optional
        Stored in :attr:`EpisodeResult.meta`.

    Returns
    -------
    EpisodeResult

    Raises
    ------
    ConfigError
        On an unknown ``planner_map``/``observe`` name or a bad ``max_steps``.
    SafeFilterError
        Whatever the env, controller or filter raise (the episode is not recorded then).
    """
    if planner_map not in PLANNER_MAPS:
        raise ConfigError(f"unknown planner_map {planner_map!r}; choose one of {sorted(PLANNER_MAPS)}")
    if max_steps is not None and (
        isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) or max_steps < 1
    ):
        raise ConfigError(f"max_steps must be a positive integer or None, got {max_steps!r}")
    if observe is None or isinstance(observe, str):
        observe = EnvObserver(env, map=observe or "local")
    elif not callable(observe):
        raise ConfigError(f"observe must be callable (obs, info) -> observation, a map name or None, got {observe!r}")
    for name in ("act", "reset"):
        if not callable(getattr(controller, name, None)):
            raise ConfigError(f"controller must have act() and reset(), got {type(controller).__name__}")
    if safety_filter is not None and not callable(getattr(safety_filter, "filter", None)):
        raise ConfigError(f"safety_filter must have filter(u_nom, obs), got {type(safety_filter).__name__}")
    terrain_of = PLANNER_MAPS[planner_map]
    pass_obs = accepts_obs(controller)
    base = env.unwrapped
    rate = getattr(base, "control_rate", None)
    dt = float(getattr(observe, "dt", None) or (1.0 / rate if rate else float("nan")))

    obs, info = env.reset(seed=seed, options=options)
    observer_reset = getattr(observe, "reset", None)
    if callable(observer_reset):
        observer_reset()  # a stateful observer (EnvObserver's footprint prior) starts a new episode
    controller.reset(seed=seed)
    if safety_filter is not None:
        safety_filter.reset()
    goal_attr = getattr(base, "goal", None)
    goal = np.asarray(goal_attr if goal_attr is not None else obs["goal"], dtype=np.float64).reshape(2)
    names = [b.name for b in safety_filter.barriers] if safety_filter is not None else []

    rec: dict[str, list] = {
        k: []
        for k in (
            "time",
            "states",
            "nominal",
            "command",
            "applied",
            "status",
            "plan_rejected",
            "plan_margin",
            "plan_fallback",
            "reward",
            "events",
            "observe_s",
            "planner_s",
            "filter_s",
            "env_s",
            "filter_barrier_s",
            "filter_qp_s",
        )
    }
    per_barrier: dict[str, dict[str, list[float]]] = {k: {n: [] for n in names} for k in ("h_now", "h_next", "margin")}
    rec["time"].append(float(info.get("time", 0.0)))
    rec["states"].append(_state_vector(obs, info))

    limit = max_steps
    if limit is None:
        timeout = getattr(base, "timeout", None)
        limit_bar = int(math.ceil(timeout / dt)) if timeout and math.isfinite(dt) else None
    else:
        limit_bar = limit
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=limit_bar, desc="episode", unit="step", leave=False)

    event = None
    k = 0
    try:
        while limit is None or k < limit:
            t0 = perf_counter()
            tobs = observe(obs, info)
            t1 = perf_counter()
            state6 = rec["states"][-1][:6]
            terrain = terrain_of(env, tobs)
            if pass_obs:
                u_nom = controller.act(state6, terrain, goal, obs=tobs)
            else:
                u_nom = controller.act(state6, terrain, goal)
            t2 = perf_counter()
            u_nom = np.asarray(u_nom, dtype=np.float64).reshape(-1)
            if u_nom.shape != (2,) or not np.isfinite(u_nom).all():
                raise InputError(f"the controller returned {u_nom!r}; expected two finite numbers (v, omega)")
            if safety_filter is not None:
                res = safety_filter.filter(u_nom, tobs)
                u = np.asarray(res.u, dtype=np.float64)
                rec["status"].append(res.status.value)
                for n in names:
                    per_barrier["h_now"][n].append(res.h_now[n])
                    per_barrier["h_next"][n].append(res.h_next[n])
                    per_barrier["margin"][n].append(res.margin[n])
                rec["filter_barrier_s"].append(res.timings.barrier_s)
                rec["filter_qp_s"].append(res.timings.qp_s)
            else:
                u = u_nom
                rec["status"].append(_UNFILTERED)
                rec["filter_barrier_s"].append(0.0)
                rec["filter_qp_s"].append(0.0)
            t3 = perf_counter()
            obs, reward, terminated, truncated, info = env.step(u)
            t4 = perf_counter()

            plan = getattr(controller, "last_info", None)
            rec["plan_rejected"].append(int(getattr(plan, "n_rejected", 0) or 0))
            margin = getattr(plan, "barrier_margin", None)
            rec["plan_margin"].append(float("nan") if margin is None else float(margin))
            rec["plan_fallback"].append(getattr(plan, "fallback", None))
            rec["nominal"].append(u_nom)
            rec["command"].append(u.copy())
            rec["applied"].append(np.asarray(info.get("command", u), dtype=np.float64).reshape(2))
            rec["reward"].append(float(reward))
            ev = info.get("event")
            rec["events"].append(ev)
            rec["time"].append(float(info.get("time", rec["time"][-1] + dt)))
            rec["states"].append(_state_vector(obs, info))
            rec["observe_s"].append(t1 - t0)
            rec["planner_s"].append(t2 - t1)
            rec["filter_s"].append(t3 - t2 if safety_filter is not None else 0.0)
            rec["env_s"].append(t4 - t3)
            k += 1
            if bar is not None:
                bar.update(1)
                bar.set_postfix(goal_dist=f"{math.hypot(*(rec['states'][-1][:2] - goal)):.2f} m", refresh=False)
            if terminated or truncated:
                event = ev
                break
    finally:
        if bar is not None:
            bar.close()

    def arr(name: str, shape: tuple[int, ...]) -> np.ndarray:
        return np.array(rec[name], dtype=np.float64).reshape(shape)

    return EpisodeResult(
        dt=dt,
        goal=goal,
        time=arr("time", (k + 1,)),
        states=np.array(rec["states"], dtype=np.float64).reshape(k + 1, -1),
        nominal=arr("nominal", (k, 2)),
        command=arr("command", (k, 2)),
        applied=arr("applied", (k, 2)),
        status=rec["status"],
        barrier_names=list(names),
        h_now={n: np.array(v, dtype=np.float64) for n, v in per_barrier["h_now"].items()},
        h_next={n: np.array(v, dtype=np.float64) for n, v in per_barrier["h_next"].items()},
        margin={n: np.array(v, dtype=np.float64) for n, v in per_barrier["margin"].items()},
        plan_rejected=np.array(rec["plan_rejected"], dtype=np.int64),
        plan_margin=arr("plan_margin", (k,)),
        plan_fallback=rec["plan_fallback"],
        reward=arr("reward", (k,)),
        events=rec["events"],
        event=event,
        observe_s=arr("observe_s", (k,)),
        planner_s=arr("planner_s", (k,)),
        filter_s=arr("filter_s", (k,)),
        env_s=arr("env_s", (k,)),
        filter_barrier_s=arr("filter_barrier_s", (k,)),
        filter_qp_s=arr("filter_qp_s", (k,)),
        seed=seed,
        meta=dict(meta or {}),
    )


def _state_vector(obs: dict, info: dict) -> np.ndarray:
    """The full state (float64) of a step: ``info["state"]`` or ``obs["state"]``."""
    s = info.get("state") if isinstance(info, dict) else None
    if s is None:
        s = obs["state"]
    return np.asarray(s, dtype=np.float64).reshape(-1).copy()
