"""What every nominal controller offers, and the small helpers they share.

A nominal controller proposes the command u = (v [m/s], ω [rad/s]) that the
safety filter then projects. It sees the robot state (x, y, z, roll, pitch,
yaw) [m, rad], the terrain (a :class:`~safefilter.dynamics.HeightField` or a
:class:`~safefilter.terrain.HeightMap`) and the goal (x_g, y_g) [m]; it
returns the zero command once the robot is within its goal tolerance.

Controllers here also keep the diagnostics of their last call in
``last_info`` (a :class:`PlanInfo`), so a closed loop can record them without
a second call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch

from safefilter.barriers.observation import HeightFieldCache
from safefilter.dynamics.heightfield import HeightField
from safefilter.errors import InputError, TerrainError
from safefilter.terrain.heightmap import HeightMap
from safefilter.validation import check_positive

__all__ = [
    "Controller",
    "PlanInfo",
    "ALL_REJECTED_FALLBACKS",
    "goal_distance",
    "as_state",
    "as_goal",
    "terrain_fields",
    "check_positive",
]


ALL_REJECTED_FALLBACKS: frozenset[str] = frozenset({"safest", "brake"})
"""The :attr:`PlanInfo.fallback` values that mean "the barrier rejected every checked sample"
(:class:`~safefilter.nominal.GoalStabilityMPC`'s ``on_all_rejected`` policies); what the
benchmark's ``plan_rejected_steps`` counts (:mod:`safefilter.eval.runner`)."""


@runtime_checkable
class Controller(Protocol):
    """A nominal controller: the interface the closed loop relies on."""

    def reset(self, *, seed: int | None = None) -> None:
        """Forget any internal plan (start of an episode); reseed if ``seed`` is given."""

    def act(self, state: Any, terrain: HeightField | HeightMap, goal: Any) -> np.ndarray:
        """Command (v [m/s], ω [rad/s]) as a float64 array of shape (2,)."""


@dataclass
class PlanInfo:
    """What a controller decided in one call and why.

    Attributes
    ----------
    command : ndarray, shape (2,)
        The returned command (v [m/s], ω [rad/s]).
    done : bool
        The robot was within the goal tolerance; ``command`` is zero.
    distance : float
        Distance from the robot to the goal [m].
    time_s : float
        Wall time of the call [s].
    plan : ndarray (T, 2) or None
        The planned command sequence after this call (its first row is ``command``
        unless a fallback replaced it).
    nominal : ndarray (T, 2) or None
        The sequence this call sampled around (the warm start).
    best_states, mean_states : ndarray (T + 1, 6) or None
        Predicted states of the lowest-cost sample and of ``plan``.
    best_cost, mean_cost : float or None
        Total cost of the lowest-cost sample and the mean cost of the accepted samples.
    cost_terms : dict[str, float]
        The best sample's cost split by term (weighted, summed over the horizon).
    rollout_time_s : float or None
        Time spent in the kinodynamic rollout [s].
    n_samples : int
        Sampled sequences.
    n_checked : int
        Samples whose first command the planner's barrier evaluated (0 without a barrier;
        all of them unless the planner checks only its best few, e.g.
        ``GoalStabilityMPC(barrier_samples=...)``, whose unchecked samples get no weight).
    n_rejected : int
        Checked samples the barrier rejected (their condition failed, or was not finite);
        unchecked samples are not counted. 0 where the barrier only penalizes.
    barrier_margin : float or None
        ``h_next(u) − (1 − γ) h_now`` at the returned command (≥ 0: condition holds).
    fallback : str or None
        ``None`` when the planner's own answer was returned; otherwise which
        fallback produced ``command``: ``"safest"`` or ``"brake"`` (the barrier rejected
        every checked sample, :data:`ALL_REJECTED_FALLBACKS`), ``"best_sample"``.
    """

    command: np.ndarray
    done: bool
    distance: float
    time_s: float
    plan: np.ndarray | None = None
    nominal: np.ndarray | None = None
    best_states: np.ndarray | None = None
    mean_states: np.ndarray | None = None
    best_cost: float | None = None
    mean_cost: float | None = None
    cost_terms: dict[str, float] = field(default_factory=dict)
    rollout_time_s: float | None = None
    n_samples: int = 0
    n_checked: int = 0
    n_rejected: int = 0
    barrier_margin: float | None = None
    fallback: str | None = None

    @property
    def all_rejected(self) -> bool:
        """Whether the barrier checked samples and rejected every one of them."""
        return self.n_checked > 0 and self.n_rejected >= self.n_checked


def as_state(state: Any) -> np.ndarray:
    """``state`` as a finite float64 array (6,) = (x, y, z, roll, pitch, yaw), else :class:`InputError`."""
    if isinstance(state, torch.Tensor):
        state = state.detach().cpu().numpy()
    try:
        s = np.array(state, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise InputError(f"state must be 6 numbers (x, y, z, roll, pitch, yaw): {exc}") from None
    if s.shape != (6,):
        raise InputError(f"state must have shape (6,) = (x, y, z, roll, pitch, yaw), got {np.shape(state)}")
    if not np.isfinite(s).all():
        raise InputError(f"state must be finite, got {s.tolist()}")
    return s


def as_goal(goal: Any) -> np.ndarray:
    """``goal`` as a finite float64 array (2,) = (x_g, y_g) [m], else :class:`InputError`."""
    if isinstance(goal, torch.Tensor):
        goal = goal.detach().cpu().numpy()
    try:
        g = np.array(goal, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise InputError(f"goal must be two numbers (x, y) [m]: {exc}") from None
    if g.shape != (2,):
        raise InputError(f"goal must have shape (2,) = (x, y), got {np.shape(goal)}")
    if not np.isfinite(g).all():
        raise InputError(f"goal must be finite, got {g.tolist()}")
    return g


def goal_distance(state: np.ndarray, goal: np.ndarray) -> float:
    """Planar distance [m] from the state's (x, y) to the goal."""
    return math.hypot(float(goal[0] - state[0]), float(goal[1] - state[1]))


def terrain_fields(dtype: torch.dtype) -> HeightFieldCache:
    """The planners' terrain cache: the :class:`HeightField` of the last map, rebuilt when a new map comes.

    A :class:`HeightField` is used as given; anything but a HeightMap or a
    HeightField raises :class:`~safefilter.errors.TerrainError`.
    """
    return HeightFieldCache(dtype, size=1, error=TerrainError)
