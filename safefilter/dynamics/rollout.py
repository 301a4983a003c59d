"""Vectorized rollouts of many command sequences through a :class:`KinodynamicModel`.

A sampling planner evaluates K ≈ 800 sequences of T = 10 commands per control
step: the K sequences advance together as one batch, so the only Python loop
is over the T steps.
"""

from __future__ import annotations

import contextlib

import torch

from safefilter.dynamics.heightfield import HeightField, as_heightfield
from safefilter.dynamics.kinodynamic import KinodynamicModel, _check_dt
from safefilter.errors import InputError
from safefilter.terrain.heightmap import HeightMap

__all__ = ["rollout"]


def rollout(
    model: KinodynamicModel,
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
    model : KinodynamicModel
    state0 : torch.Tensor, shape (6,) or (K, 6)
        Start state(s) (x, y, z, roll, pitch, yaw) [m, rad]; returned unchanged as
        ``states[:, 0]`` (it is not re-placed on the terrain). More generally any
        batch shape that broadcasts with ``U``'s.
    U : torch.Tensor, shape (K, T, 2)
        Command sequences (v [m/s], ω [rad/s]); more generally (..., T, 2).
    heightfield : HeightField or HeightMap
        Build a :class:`HeightField` once per map and reuse it.
    dt : float
        Step length [s].
    grad : bool
        ``False`` runs under ``torch.no_grad()`` (the planner's path: faster, no graph).

    Returns
    -------
    states : torch.Tensor, shape (K, T + 1, 6)
        ``states[:, t]`` is the state after t commands; same dtype as ``U``
        (``state0`` is cast to it).
    """
    if not isinstance(model, KinodynamicModel):
        raise InputError(f"model must be a KinodynamicModel, got {type(model).__name__}")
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
