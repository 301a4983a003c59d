"""Vectorized rollouts of many command sequences through a kinodynamic model.

A sampling planner evaluates K ≈ 800 sequences of T = 10 commands per control
step: the K sequences advance together as one batch, so the only Python loop
is over the T steps.

Two kinds of model
------------------
* :class:`KinodynamicModel` (the analytic model): its unchecked ``_step`` on a
  :class:`HeightField`, any ``dt``.
* Any other model with the batched interface ``step(state (K, 6), u (K, 2),
  terrain, dt) -> (K, 6)`` (:class:`StepModel`) — the learned
  :class:`~safefilter.dynamics.LearnedKinodynamicModel`: one ``step`` call per
  horizon step for all K sequences, given the terrain as the caller passed it
  (a HeightField or HeightMap). A model that predicts one fixed period
  (``config.dt`` or ``dt``, see :func:`model_period`) must be rolled out with
  that ``dt`` (else :class:`~safefilter.errors.ConfigError` naming both). The
  first step gets the single start state unexpanded when ``state0`` is one
  state, so a model that extracts terrain patches (the learned one) reads
  one patch there instead of K identical ones.
"""

from __future__ import annotations

import contextlib
import math
from typing import Any, Protocol, runtime_checkable

import torch

from safefilter.dynamics.heightfield import HeightField, as_heightfield
from safefilter.dynamics.kinodynamic import KinodynamicModel, _check_dt
from safefilter.errors import ConfigError, InputError
from safefilter.terrain.heightmap import HeightMap

__all__ = ["rollout", "StepModel", "model_period", "check_model_period"]


@runtime_checkable
class StepModel(Protocol):
    """A batched one-step model: ``step(state (..., 6), u (..., 2), terrain, dt) -> (..., 6)``."""

    def step(self, state: torch.Tensor, u: torch.Tensor, terrain: Any, dt: float, /) -> torch.Tensor: ...


def model_period(model: Any) -> float | None:
    """The one control period [s] a model predicts (``model.config.dt`` or ``model.dt``), None for any ``dt``.

    The analytic :class:`KinodynamicModel` integrates any ``dt`` (None); a
    :class:`~safefilter.dynamics.LearnedKinodynamicModel` predicts its training period ``config.dt``.
    """
    if isinstance(model, KinodynamicModel):
        return None
    for owner in (getattr(model, "config", None), model):
        dt = getattr(owner, "dt", None)
        if isinstance(dt, (int, float)) and not isinstance(dt, bool):
            return float(dt)
    return None


def check_model_period(model: Any, dt: float, who: str = "the rollout") -> None:
    """ConfigError naming both periods when ``model`` predicts a fixed period other than ``dt``."""
    period = model_period(model)
    if period is not None and abs(period - float(dt)) > 1e-9:
        raise ConfigError(
            f"{type(model).__name__} predicts steps of {period:g} s (the period it was trained for) but {who} uses "
            f"dt = {float(dt):g} s; use dt = {period:g} or a model trained for {float(dt):g} s"
        )


def rollout(
    model: KinodynamicModel | StepModel,
    state0: torch.Tensor,
    U: torch.Tensor,
    heightfield: HeightField | HeightMap,
    dt: float,
    *,
    grad: bool = True,
) -> torch.Tensor:
    """States visited by driving each command sequence from ``state0``.

    Parameters
    ----------
    model : KinodynamicModel or StepModel
        The analytic model, or any batched ``step`` model such as
        :class:`~safefilter.dynamics.LearnedKinodynamicModel` (module docstring).
    state0 : torch.Tensor, shape (6,) or (K, 6)
        Start state(s) (x, y, z, roll, pitch, yaw) [m, rad]; returned unchanged as
        ``states[:, 0]`` (it is not re-placed on the terrain). More generally any
        batch shape that broadcasts with ``U``'s.
    U : torch.Tensor, shape (K, T, 2)
        Command sequences (v [m/s], ω [rad/s]); more generally (..., T, 2).
    heightfield : HeightField or HeightMap
        Build a :class:`HeightField` once per map and reuse it.
    dt : float
        Step length [s] (a fixed-period model's period, see :func:`check_model_period`).
    grad : bool
        ``False`` runs under ``torch.no_grad()`` (the planner's path: faster, no graph).

    Returns
    -------
    states : torch.Tensor, shape (K, T + 1, 6)
        ``states[:, t]`` is the state after t commands; same dtype as ``U``
        (``state0`` is cast to it; a step model's output too).
    """
    if not isinstance(model, KinodynamicModel) and not callable(getattr(model, "step", None)):
        raise InputError(
            f"model must be a KinodynamicModel or have a batched step(state, u, terrain, dt), got {type(model).__name__}"
        )
    if not isinstance(U, torch.Tensor) or not U.dtype.is_floating_point:
        raise InputError("U must be a floating torch tensor of shape (K, T, 2)")
    if U.ndim < 2 or U.shape[-1] != 2:
        raise InputError(f"U must have shape (K, T, 2), got {tuple(U.shape)}")
    if not isinstance(state0, torch.Tensor):
        raise InputError("state0 must be a torch tensor of shape (6,) or (K, 6)")
    if state0.ndim < 1 or state0.shape[-1] != 6:
        raise InputError(f"state0 must have shape (6,) or (K, 6), got {tuple(state0.shape)}")
    try:
        batch = torch.broadcast_shapes(state0.shape[:-1], U.shape[:-2])
    except RuntimeError as exc:
        raise InputError(
            f"state0 batch {tuple(state0.shape[:-1])} does not broadcast with U batch {tuple(U.shape[:-2])}"
        ) from exc
    if not bool(torch.isfinite(state0).all()):
        raise InputError("state0 contains NaN or inf")
    if not bool(torch.isfinite(U).all()):
        raise InputError("U contains NaN or inf")
    _check_dt(dt)
    if not isinstance(model, KinodynamicModel):
        check_model_period(model, dt)
        return _rollout_steps(model, state0, U, heightfield, float(dt), batch, grad)
    hf = as_heightfield(heightfield, dtype=U.dtype)
    dt = float(dt)

    ctx = contextlib.nullcontext() if grad else torch.no_grad()
    with ctx:
        s = state0.to(dtype=U.dtype, device=U.device).expand(*batch, 6)
        states = [s]
        for t in range(U.shape[-2]):
            s = model._step(s, U[..., t, :], hf, dt)
            states.append(s)
        return torch.stack(states, dim=-2)


def _rollout_steps(
    model: Any,
    state0: torch.Tensor,
    U: torch.Tensor,
    terrain: HeightField | HeightMap,
    dt: float,
    batch: torch.Size,
    grad: bool,
) -> torch.Tensor:
    """:func:`rollout` through a batched ``step`` model: one call per horizon step for the whole batch."""
    ctx = contextlib.nullcontext() if grad else torch.no_grad()
    with ctx:
        s0 = state0.to(dtype=U.dtype, device=U.device)
        states = [s0.expand(*batch, 6)]
        # one start state: the first step reads its terrain once (the model broadcasts it over the commands)
        s = s0.reshape(6) if math.prod(s0.shape[:-1]) == 1 else states[0]
        for t in range(U.shape[-2]):
            u = U[..., t, :]
            nxt = model.step(s, u, terrain, dt)
            if not isinstance(nxt, torch.Tensor) or nxt.shape[-1:] != (6,):
                raise InputError(f"{type(model).__name__}.step must return a (..., 6) tensor")
            s = nxt.to(dtype=U.dtype).expand(*batch, 6)
            states.append(s)
        return torch.stack(states, dim=-2)
