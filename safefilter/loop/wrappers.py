"""``SafetyFilterWrapper``: filter any policy's actions through a :class:`~safefilter.filter.SafetyFilter`.

For safe-RL users: wrap the environment once, and every action of the policy
(learning or not) is projected onto the commands the barriers allow before the
physics sees it::

    env = SafetyFilterWrapper(TerrainEnv("medium"), SafetyFilter([barrier], u_min, u_max))
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(policy(obs))
    info["safety_filter"]["intervened"]   # did the filter change the action?

How it gets the observation
---------------------------
:meth:`gymnasium.ActionWrapper.action` receives only the action, but barriers
need the current observation. The wrapper therefore overrides :meth:`reset`
and :meth:`step`: after each it turns the ``(obs, info)`` just returned into
the barriers' observation with ``make_obs(obs, info)`` and keeps it;
:meth:`action` filters against that kept observation (the one the policy
acted on). The default ``make_obs`` is
:class:`~safefilter.loop.observe.EnvObserver` (a
:class:`~safefilter.barriers.observation.TerrainObservation` on the local map
of a :class:`~safefilter.sim.TerrainEnv`); for other environments pass a
callable that builds whatever your barriers read (e.g. ``lambda obs, info: obs``).

What ``info`` gets
------------------
``info[info_key]`` (default ``"safety_filter"``), a dict:
``status`` (the :class:`~safefilter.filter.FilterStatus` value), ``intervened``
(status other than ``"passed"``), ``nominal`` (the policy's action, float64),
``command`` (the filtered action sent on), ``h_now``, ``h_next``, ``margin``
(per barrier name), ``min_margin``, ``clipped`` and ``message`` — all
deterministic for a given seed and action, as gymnasium's checker requires, so
no wall times: the full :class:`~safefilter.filter.FilterResult` of the last
step, timings included, is :attr:`SafetyFilterWrapper.last_result`.

The spaces are the wrapped env's: the policy acts in the same action box, and
the filtered action is sent as float64 (the filter's own box should lie inside
the env's action box; a TerrainEnv clips what lies outside).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from safefilter.errors import ConfigError, SimulationError
from safefilter.loop.observe import EnvObserver
from safefilter.sim._deps import require

if TYPE_CHECKING:
    import gymnasium as gym
else:
    gym = require("gymnasium")

__all__ = ["SafetyFilterWrapper", "filter_summary"]


def filter_summary(result: Any, nominal: Any) -> dict[str, Any]:
    """The ``info`` entry for one :class:`~safefilter.filter.FilterResult` (see the module docstring)."""
    status = result.status.value
    return {
        "status": status,
        "intervened": status != "passed",
        "nominal": np.array(nominal, dtype=np.float64).reshape(-1),
        "command": np.array(result.u, dtype=np.float64),
        "h_now": dict(result.h_now),
        "h_next": dict(result.h_next),
        "margin": dict(result.margin),
        "min_margin": float(result.min_margin),
        "clipped": bool(result.clipped),
        "message": result.message,
    }


class SafetyFilterWrapper(gym.ActionWrapper):
    """A gymnasium ActionWrapper that passes every action through a safety filter.

    Parameters
    ----------
    env : gymnasium.Env
    safety_filter : SafetyFilter
        Anything with ``filter(u_nom, obs) -> FilterResult`` and ``reset()``.
    make_obs : callable ``(obs, info) -> barrier observation``, optional
        Default: :class:`~safefilter.loop.observe.EnvObserver` ``(env)`` (TerrainEnv layout).
    info_key : str
        Key of the filter summary in ``info``.

    Raises
    ------
    ConfigError
        When ``safety_filter`` has no ``filter`` method or ``make_obs`` is not callable.
    """

    def __init__(
        self,
        env: Any,
        safety_filter: Any,
        make_obs: Callable[[Any, dict], Any] | None = None,
        *,
        info_key: str = "safety_filter",
    ) -> None:
        super().__init__(env)
        if not callable(getattr(safety_filter, "filter", None)):
            raise ConfigError(f"safety_filter must have filter(u_nom, obs), got {type(safety_filter).__name__}")
        if make_obs is None:
            make_obs = EnvObserver(env)
        elif not callable(make_obs):
            raise ConfigError(f"make_obs must be callable (obs, info) -> observation, got {make_obs!r}")
        self.safety_filter = safety_filter
        self.make_obs = make_obs
        self.info_key = str(info_key)
        self.last_result: Any = None  # what safety_filter.filter returned last (a FilterResult)
        self._barrier_obs: Any = None
        self._nominal: np.ndarray | None = None

    @property
    def barrier_observation(self) -> Any:
        """What the barriers read at the next :meth:`step` (built from the last reset/step)."""
        return self._barrier_obs

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        reset = getattr(self.safety_filter, "reset", None)
        if callable(reset):
            reset()
        observer_reset = getattr(self.make_obs, "reset", None)
        if callable(observer_reset):
            observer_reset()  # a stateful observer (EnvObserver's footprint prior) starts a new episode
        self.last_result = None
        self._barrier_obs = self.make_obs(obs, info)
        return obs, info

    def step(self, action: Any):
        if self._barrier_obs is None:
            raise SimulationError("SafetyFilterWrapper: the episode is over or was never started: call reset()")
        obs, reward, terminated, truncated, info = super().step(action)  # calls self.action(action)
        info = dict(info)
        info[self.info_key] = filter_summary(self.last_result, self._nominal)
        self._barrier_obs = None if (terminated or truncated) else self.make_obs(obs, info)
        return obs, reward, terminated, truncated, info

    def action(self, action: Any) -> np.ndarray:
        """The filtered action (float64) for the kept observation; the result goes to :attr:`last_result`."""
        if self._barrier_obs is None:
            raise SimulationError("SafetyFilterWrapper: no observation to filter against: call reset()")
        self._nominal = np.array(action, dtype=np.float64).reshape(-1)
        self.last_result = self.safety_filter.filter(self._nominal, self._barrier_obs)
        return np.array(self.last_result.u, dtype=np.float64)
