"""``VectorSafetyFilterWrapper``: one safety filter call per step for every sub-environment of a vector env.

The vector counterpart of :class:`~safefilter.loop.wrappers.SafetyFilterWrapper`
for a :class:`gymnasium.vector.VectorEnv` of N sub-environments::

    envs = gymnasium.vector.SyncVectorEnv([lambda: TerrainEnv("medium")] * 3)
    envs = VectorSafetyFilterWrapper(envs, SafetyFilter([barrier], u_min, u_max))
    obs, infos = envs.reset(seed=0)
    obs, rewards, terminations, truncations, infos = envs.step(policy(obs))   # actions (N, n)
    infos["safety_filter"]["status"]          # (N,) one status per sub-environment

Each step makes **one** :meth:`~safefilter.filter.SafetyFilter.filter_batch` call
for the N actions, with ``obs_per_row=True``: row ``i`` is filtered against the
barrier observation of sub-environment ``i`` (its own terrain, its own state),
so the commands are those :class:`SafetyFilterWrapper` gives on each
sub-environment alone (same seeds, same actions), and the infeasibility policy
acts per row: one infeasible sub-environment gets the policy's command, the
others keep theirs.

The barrier observations
------------------------
After every reset and step the wrapper turns ``(obs_i, info_i)`` of each
sub-environment (unbatched from the vector observation and the vector
``infos``) into that sub-environment's barrier observation with
``make_obs`` and keeps it for the next step. ``make_obs`` is

* ``None`` (default): one :class:`~safefilter.loop.observe.EnvObserver` per
  sub-environment (a :class:`~safefilter.barriers.TerrainObservation` of a
  :class:`~safefilter.sim.TerrainEnv`'s local map). It is built from the
  sub-environment objects, which only a vector env that holds them in this
  process has (``env.unwrapped.envs``: :class:`gymnasium.vector.SyncVectorEnv`);
  with any other (:class:`gymnasium.vector.AsyncVectorEnv`, whose
  sub-environments live in other processes) a :class:`~safefilter.errors.ConfigError`
  says to pass ``make_obs``;
* one callable ``(obs_i, info_i) -> observation`` shared by every
  sub-environment (it must not keep per-episode state: its ``reset()``, if it
  has one, is called at a full :meth:`reset` only), e.g. ``lambda obs, info: obs``;
* a sequence of N callables, one per sub-environment, for stateful observers;
  a callable's ``reset()`` (if any) is called whenever its sub-environment
  starts an episode (reset or autoreset), e.g.
  ``[EnvObserver(resolution=0.02, dt=0.1) for _ in range(N)]`` for
  TerrainEnvs in an AsyncVectorEnv.

A ``make_obs`` that reads only ``obs`` and ``info`` works with every vector env,
AsyncVectorEnv included.

Autoreset
---------
The wrapper reads the mode from ``env.metadata["autoreset_mode"]`` (gymnasium's
default, ``NEXT_STEP``, when absent):

* ``NEXT_STEP`` (default): after sub-environment ``i`` terminates or truncates,
  the next :meth:`step` ignores its action and resets it. Row ``i`` of that
  step's ``filter_batch`` call is filtered against the observation its
  ending action was filtered against (the barriers have already read it; the
  command is thrown away), its entries in ``info`` are masked out
  (``infos["_safety_filter"][i]`` is False), and the observation the reset
  returns becomes its barrier observation (its observer reset first).
* ``SAME_STEP``: the sub-environment resets inside the step that ended it; the
  action of that step was filtered and applied (masked in), and the reset
  observation (the step's ``obs_i``, ``info_i``) becomes the barrier observation.
* ``DISABLED``: after an end, reset the ended sub-environments with
  ``reset(options={"reset_mask": mask})`` before the next step (else
  :class:`~safefilter.errors.SimulationError`); only the masked rows get new
  barrier observations. A reset without a mask restarts every row and the filter.

What ``info`` gets
------------------
``infos[info_key]`` (default ``"safety_filter"``) in gymnasium's vector layout: a
dict of arrays over the N sub-environments with a ``_key`` boolean mask beside
every key (and ``infos["_safety_filter"]``), True where the sub-environment's
action was filtered and applied this step. The keys are the single-env
wrapper's (:func:`~safefilter.loop.wrappers.filter_summary`): ``status`` (object
(N,) of :class:`~safefilter.filter.FilterStatus` values), ``intervened`` (bool
(N,)), ``nominal`` and ``command`` (float64 (N, n)), ``h_now``, ``h_next``,
``margin`` (dicts of (N,) arrays per barrier row, with masks), ``min_margin``
(float (N,)), ``clipped`` (bool (N,)) and ``message`` (object (N,): the
batch's account, shared by all rows; row numbers in it are sub-environment
indices). Masked-out entries hold gymnasium's blanks (0, False, None). The full
:class:`~safefilter.filter.BatchFilterResult` of the last step, timings
included, is :attr:`VectorSafetyFilterWrapper.last_result`.

Differences from N single-env wrappers
---------------------------------------
The batch path always linearizes first at the clipped nominal (``linearize_at``
applies to :meth:`~safefilter.filter.SafetyFilter.filter` only), and the
``"hold"`` policy holds each row's previous command: across an autoreset that
is the command of the step before the new episode (where a single-env wrapper,
whose ``reset()`` resets the filter, holds nothing and brakes). A barrier that
fails with ``on_barrier_error="brake"`` brakes every row, and a
``time_budget`` counts for the whole batch.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from safefilter.errors import ConfigError, InputError, SimulationError
from safefilter.loop.observe import EnvObserver
from safefilter.sim._deps import require

if TYPE_CHECKING:
    import gymnasium as gym
else:
    gym = require("gymnasium")

__all__ = ["VectorSafetyFilterWrapper", "row_summary", "env_info"]


def row_summary(result: Any, i: int, nominal: Any) -> dict[str, Any]:
    """The :func:`~safefilter.loop.wrappers.filter_summary` of row ``i`` of a
    :class:`~safefilter.filter.BatchFilterResult` (``message`` is the batch's)."""
    status = result.status[i].value
    margin = {k: float(v[i]) for k, v in result.margin.items()}
    return {
        "status": status,
        "intervened": status != "passed",
        "nominal": np.array(nominal, dtype=np.float64).reshape(-1),
        "command": np.array(result.u[i], dtype=np.float64),
        "h_now": {k: float(v[i]) for k, v in result.h_now.items()},
        "h_next": {k: float(v[i]) for k, v in result.h_next.items()},
        "margin": margin,
        "min_margin": float(min(margin.values(), default=np.inf)),
        "clipped": bool(result.clipped[i]),
        "message": result.message,
    }


def env_info(infos: dict[str, Any], i: int) -> dict[str, Any]:
    """Sub-environment ``i``'s ``info`` from vector ``infos`` (the keys its mask marks; nested dicts too)."""
    out: dict[str, Any] = {}
    for key, value in infos.items():
        if key.startswith("_") and key[1:] in infos:
            continue  # a mask
        mask = infos.get(f"_{key}")
        if mask is not None and not mask[i]:
            continue
        if isinstance(value, dict):
            out[key] = env_info(value, i)
        else:
            v = value[i]
            out[key] = v.copy() if isinstance(v, np.ndarray) else v
    return out


def _blank(info: dict[str, Any], keep: np.ndarray) -> None:
    """Masked-out entries of a vector info dict to gymnasium's blanks, masks set to ``keep``."""
    for key in [k for k in info if not (k.startswith("_") and k[1:] in info)]:
        value = info[key]
        if isinstance(value, dict):
            _blank(value, keep)
        else:
            value[~keep] = None if value.dtype == object else 0
        info[f"_{key}"] = keep.copy()


def _autoreset_mode(env: Any) -> Any:
    mode = getattr(env, "metadata", {}).get("autoreset_mode", gym.vector.AutoresetMode.NEXT_STEP)
    try:
        return gym.vector.AutoresetMode(mode)
    except ValueError:
        raise ConfigError(f"unknown autoreset mode {mode!r} in env.metadata['autoreset_mode']") from None


class VectorSafetyFilterWrapper(gym.vector.VectorActionWrapper):
    """A gymnasium vector wrapper that filters the N actions of every step in one batch (module notes).

    Parameters
    ----------
    env : gymnasium.vector.VectorEnv
        N sub-environments with (n,) actions (e.g. a SyncVectorEnv of TerrainEnvs:
        (v [m/s], ω [rad/s])).
    safety_filter : SafetyFilter
        Anything with ``filter_batch(u_nom, obs, obs_per_row=True) -> BatchFilterResult``
        (and optionally ``reset()``), shared by all sub-environments.
    make_obs : None, callable ``(obs_i, info_i) -> observation``, or sequence of N callables
        How each sub-environment's ``(obs, info)`` becomes its barrier observation (module notes;
        default one :class:`~safefilter.loop.observe.EnvObserver` per sub-environment, which
        needs a vector env holding them: SyncVectorEnv).
    info_key : str
        Key of the per-environment filter summaries in ``infos``.

    Raises
    ------
    ConfigError
        ``env`` is not a VectorEnv, ``safety_filter`` has no ``filter_batch``, ``make_obs``
        is neither callable nor N callables, the default observer is asked for a vector env
        without local sub-environments, or the autoreset mode is unknown.
    """

    def __init__(
        self,
        env: Any,
        safety_filter: Any,
        make_obs: Callable[[Any, dict], Any] | Sequence[Callable[[Any, dict], Any]] | None = None,
        *,
        info_key: str = "safety_filter",
    ) -> None:
        if not isinstance(env, gym.vector.VectorEnv):
            raise ConfigError(f"env must be a gymnasium.vector.VectorEnv, got {type(env).__name__}")
        super().__init__(env)
        if not callable(getattr(safety_filter, "filter_batch", None)):
            raise ConfigError(
                f"safety_filter must have filter_batch(u_nom, obs, obs_per_row=True), got {type(safety_filter).__name__}"
            )
        n_envs = int(env.num_envs)
        self._shared: Callable[[Any, dict], Any] | None = None
        if make_obs is None:
            subs = getattr(env.unwrapped, "envs", None)
            if subs is None or len(subs) != n_envs:
                raise ConfigError(
                    f"the default make_obs (an EnvObserver per TerrainEnv) needs the sub-environments in this "
                    f"process (a SyncVectorEnv); {type(env.unwrapped).__name__} has none here: pass make_obs, a "
                    "callable (obs, info) -> barrier observation or one per sub-environment, e.g. "
                    "[EnvObserver(resolution=..., dt=...) for _ in range(num_envs)]"
                )
            observers: tuple[Callable[[Any, dict], Any], ...] = tuple(EnvObserver(sub) for sub in subs)
        elif callable(make_obs):
            self._shared = make_obs
            observers = (make_obs,) * n_envs
        elif isinstance(make_obs, Sequence) and len(make_obs) == n_envs and all(callable(f) for f in make_obs):
            observers = tuple(make_obs)
        else:
            raise ConfigError(
                f"make_obs must be callable (obs, info) -> observation or a sequence of {n_envs} such callables, "
                f"got {make_obs!r}"
            )
        self.safety_filter = safety_filter
        self.make_obs = observers
        self.info_key = str(info_key)
        self.autoreset_mode = _autoreset_mode(env)
        self.last_result: Any = None  # what filter_batch returned last (a BatchFilterResult)
        self._n = getattr(safety_filter, "n", None)
        self._kept: list[Any] | None = None
        self._nominal: np.ndarray | None = None
        self._resetting = np.zeros(n_envs, dtype=bool)  # NEXT_STEP: ignored action, reset in the next step
        self._ended = np.zeros(n_envs, dtype=bool)  # DISABLED: ended, not yet reset

    @property
    def barrier_observations(self) -> tuple[Any, ...] | None:
        """What the barriers read at the next :meth:`step`, one per sub-environment (None before reset)."""
        return None if self._kept is None else tuple(self._kept)

    def _observe(self, i: int, obs_i: Any, info_i: dict, *, start: bool) -> None:
        assert self._kept is not None
        f = self.make_obs[i]
        if start and self._shared is None:
            observer_reset = getattr(f, "reset", None)
            if callable(observer_reset):
                observer_reset()  # a stateful observer (EnvObserver's footprint prior) starts an episode
        self._kept[i] = f(obs_i, info_i)

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        """Reset the sub-environments (all, or those of ``options["reset_mask"]``) and their barrier observations.

        A reset of all also resets the filter (``safety_filter.reset()``) and a shared ``make_obs``;
        a masked reset only the masked rows' observers.
        """
        mask = None
        if options is not None and "reset_mask" in options:  # (the vector env pops it from options)
            mask = np.array(options["reset_mask"], dtype=bool).reshape(-1)
            if self._kept is None:
                raise SimulationError("VectorSafetyFilterWrapper: reset every sub-environment (no reset_mask) first")
        inner: Any = self.env  # (VectorEnv.reset is typed for an int seed; SyncVectorEnv takes a list too)
        obs, infos = inner.reset(seed=seed, options=options)
        if mask is None:
            for f in (getattr(self.safety_filter, "reset", None), getattr(self._shared, "reset", None)):
                if callable(f):
                    f()
            self.last_result = None
            self._kept = [None] * self.num_envs
            rows = np.arange(self.num_envs)
        else:
            rows = np.flatnonzero(mask)
        per_env = list(gym.vector.utils.iterate(self.observation_space, obs))
        for i in rows.tolist():
            self._observe(i, per_env[i], env_info(infos, i), start=True)
        self._resetting[rows] = False
        self._ended[rows] = False
        return obs, infos

    def step(self, actions: Any):
        if self._kept is None:
            raise SimulationError("VectorSafetyFilterWrapper: the vector env was never reset: call reset()")
        if self._ended.any():
            raise SimulationError(
                f"VectorSafetyFilterWrapper: sub-environment(s) {np.flatnonzero(self._ended).tolist()} ended and "
                "autoreset is disabled: reset them with reset(options={'reset_mask': mask}) first"
            )
        applied = ~self._resetting  # NEXT_STEP: the actions of envs being reset are ignored
        obs, rewards, terminations, truncations, infos = super().step(actions)  # calls self.actions(actions)
        infos = dict(infos)
        nominal = self._nominal
        assert nominal is not None  # set by self.actions
        summary: dict[str, Any] = {}
        for i in range(self.num_envs):
            summary = self._add_info(summary, row_summary(self.last_result, i, nominal[i]), i)
        _blank(summary, applied)
        infos[self.info_key], infos[f"_{self.info_key}"] = summary, applied.copy()

        ended = np.logical_or(terminations, truncations)
        per_env = list(gym.vector.utils.iterate(self.observation_space, obs))
        mode = gym.vector.AutoresetMode
        for i in range(self.num_envs):
            if self.autoreset_mode is mode.NEXT_STEP and self._resetting[i]:
                self._observe(i, per_env[i], env_info(infos, i), start=True)  # env i was reset in this step
            elif ended[i]:
                if self.autoreset_mode is mode.SAME_STEP:  # obs_i, info_i are the reset's
                    self._observe(i, per_env[i], env_info(infos, i), start=True)
                elif self.autoreset_mode is mode.DISABLED:
                    self._ended[i] = True
                # NEXT_STEP: keep the observation the ending action was filtered against (see the notes)
            else:
                self._observe(i, per_env[i], env_info(infos, i), start=False)
        if self.autoreset_mode is mode.NEXT_STEP:
            self._resetting = ended.astype(bool)
        return obs, rewards, terminations, truncations, infos

    def actions(self, actions: Any) -> np.ndarray:
        """The filtered actions (N, n) float64 of one ``filter_batch`` call; the result goes to :attr:`last_result`.

        Raises
        ------
        InputError
            Actions that are not numbers of shape (N, n), or not finite.
        SimulationError
            Before :meth:`reset`.
        """
        if self._kept is None:
            raise SimulationError("VectorSafetyFilterWrapper: no observations to filter against: call reset()")
        try:
            U = np.array(actions, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise InputError(f"actions must be numbers of shape (num_envs, n): {exc}") from None
        N = self.num_envs
        if U.ndim != 2 or U.shape[0] != N or (self._n is not None and U.shape[1] != self._n):
            n = "n" if self._n is None else self._n
            raise InputError(f"actions must have shape (num_envs, n) = ({N}, {n}), got {U.shape}")
        bad = ~np.isfinite(U).all(axis=1)
        if bad.any():
            raise InputError(f"actions must be finite; sub-environment(s) {np.flatnonzero(bad).tolist()} are not")
        self._nominal = U
        self.last_result = self.safety_filter.filter_batch(U, tuple(self._kept), obs_per_row=True)
        return np.array(self.last_result.u, dtype=np.float64)
