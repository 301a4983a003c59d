"""Analytic terrain barriers: roll and pitch limits at the pose a kinodynamic model predicts.

:class:`RollPitchBarrier` keeps the robot's tilt inside a box. With the
normalized margins

    a_r = 1 − (roll / roll_max)²,     a_p = 1 − (pitch / pitch_max)²

(1 on level ground, 0 at a limit, negative beyond it) the barrier is their
smooth minimum

    h = softmin_k(a_r, a_p) = −log(exp(−k·a_r) + exp(−k·a_p)) / k

(dimensionless; ``k`` = ``sharpness``). The soft minimum never exceeds the
true minimum and is at most ``log(2)/k`` below it, so ``h ≥ 0`` implies both
|roll| ≤ roll_max and |pitch| ≤ pitch_max: the smoothing only makes the barrier
more conservative, and it keeps ∇h continuous where the two margins cross
(which the filter's linearization relies on). ``sharpness=None`` uses the exact
minimum.

* ``h_now`` uses the roll and pitch of the observed state (what the robot
  measures).
* ``h_next(u)`` uses the roll and pitch of
  :meth:`KinodynamicModel.step` (state, u, terrain, dt): the robot driven
  with u for dt and set on the terrain under its four wheels. Differentiable in
  u by autograd (float64 by default; ``gradcheck`` holds away from the
  model's saturations and the map's cell edges, where the bilinear terrain's
  gradient jumps).

What it cannot see (the model's limits, see :mod:`safefilter.dynamics.kinodynamic`):
getting stuck, high-centring, dynamics (tip-over from speed), slip. It is an
analytic baseline and a test fixture, not a replacement for T-CBF.

Unknown cells
-------------
Predictions use the map through a :class:`~safefilter.barriers.observation.HeightFieldCache`,
whose :class:`~safefilter.dynamics.HeightField` fills unknown (NaN) cells with the **lowest known height**: a wheel over
unknown terrain drops into a hole at the lowest level, so the predicted tilt
can only grow and the barrier is never more optimistic about unknown terrain
than about the same terrain known to be level with its surroundings (tested).

Observation
-----------
A :class:`~safefilter.barriers.observation.TerrainObservation` (state, map,
dt). A barrier built with a fixed ``terrain`` and ``dt`` also takes a bare
state array of shape (6,).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from safefilter.barriers.base import Barrier
from safefilter.barriers.observation import HeightFieldCache, TerrainObservation
from safefilter.dynamics.heightfield import HeightField
from safefilter.dynamics.kinodynamic import KinodynamicModel
from safefilter.errors import ConfigError, InputError
from safefilter.terrain.heightmap import HeightMap
from safefilter.validation import check_positive

__all__ = ["RollPitchBarrier", "tilt_margin"]

Terrain = HeightMap | HeightField


def tilt_margin(roll: Any, pitch: Any, roll_max: float, pitch_max: float, sharpness: float | None) -> Any:
    """``softmin_k(1 − (roll/roll_max)², 1 − (pitch/pitch_max)²)`` (see the module docstring).

    Works on floats, numpy arrays and torch tensors alike (torch keeps the graph).
    """
    a_r = 1.0 - (roll / roll_max) ** 2
    a_p = 1.0 - (pitch / pitch_max) ** 2
    if isinstance(a_r, torch.Tensor) or isinstance(a_p, torch.Tensor):
        a_r, a_p = torch.broadcast_tensors(torch.as_tensor(a_r), torch.as_tensor(a_p))
        if sharpness is None:
            return torch.minimum(a_r, a_p)
        return -torch.logaddexp(-sharpness * a_r, -sharpness * a_p) / sharpness
    if sharpness is None:
        return np.minimum(a_r, a_p) if isinstance(a_r, np.ndarray) else min(a_r, a_p)
    return -np.logaddexp(-sharpness * a_r, -sharpness * a_p) / sharpness


def _positive(name: str, barrier: str, value: Any, upper: float = math.inf) -> float:
    """A configuration number in ``(0, upper)``: a real number, not a string or a bool."""
    if not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigError(f"barrier {barrier!r}: {name} must be a number, got {value!r}")
    return check_positive(value, f"barrier {barrier!r}: {name}", upper=upper, allow_bool=False)


class RollPitchBarrier(Barrier):
    """Roll and pitch limits at the predicted next pose (see the module docstring).

    Parameters
    ----------
    terrain : HeightMap, HeightField or callable ``obs -> HeightMap | HeightField``, optional
        Where to predict. Default: the observation's ``heightmap``.
    model : KinodynamicModel, optional
        The prediction model (default ``KinodynamicModel()``: the V4W robot,
        exact speed and steering clamps).
    roll_max, pitch_max : float
        Limits [rad], in (0, π/2).
    dt : float, optional
        Prediction horizon [s]; default the observation's ``dt``.
    gamma : float
        γ ∈ (0, 1] of ``h_next ≥ (1 − γ) h_now``.
    sharpness : float or None
        k of the soft minimum (default 20: at most log(2)/20 ≈ 0.035 below the
        true minimum); None for the exact minimum.
    name : str
    dtype : torch.dtype
        Dtype of the prediction (float64 default).
    """

    def __init__(
        self,
        terrain: Terrain | Callable[[Any], Terrain] | None = None,
        model: KinodynamicModel | None = None,
        *,
        roll_max: float,
        pitch_max: float,
        dt: float | None = None,
        gamma: float = 0.3,
        sharpness: float | None = 20.0,
        name: str = "roll_pitch",
        dtype: torch.dtype = torch.float64,
    ) -> None:
        super().__init__(name=name, gamma=gamma, dtype=dtype)
        if terrain is not None and not (isinstance(terrain, (HeightMap, HeightField)) or callable(terrain)):
            raise ConfigError(
                f"barrier {name!r}: terrain must be a HeightMap, a HeightField, a callable or None, "
                f"got {type(terrain).__name__}"
            )
        model = KinodynamicModel() if model is None else model
        if not isinstance(model, KinodynamicModel):
            raise ConfigError(f"barrier {name!r}: model must be a KinodynamicModel, got {type(model).__name__}")
        self.terrain = terrain
        self.model = model
        self.roll_max = _positive("roll_max", name, roll_max, math.pi / 2)
        self.pitch_max = _positive("pitch_max", name, pitch_max, math.pi / 2)
        self.dt = None if dt is None else _positive("dt", name, dt)
        self.sharpness = None if sharpness is None else _positive("sharpness", name, sharpness)
        self._fields = HeightFieldCache(dtype)

    # -- observation --------------------------------------------------------------------
    def _state(self, obs: Any) -> np.ndarray:
        if isinstance(obs, TerrainObservation):
            return obs.state
        if self.terrain is None or self.dt is None:
            raise InputError(
                f"barrier {self.name!r}: obs must be a TerrainObservation (a bare state needs the barrier "
                f"built with terrain and dt), got {type(obs).__name__}"
            )
        try:
            state = np.asarray(obs, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise InputError(f"barrier {self.name!r}: a state must be 6 numbers: {exc}") from None
        if state.shape != (6,) or not np.isfinite(state).all():
            raise InputError(f"barrier {self.name!r}: a state must be 6 finite numbers, got shape {state.shape}")
        return state

    def _terrain(self, obs: Any) -> HeightField:
        terrain = self.terrain
        if terrain is None:
            terrain = obs.heightmap
        elif not isinstance(terrain, (HeightMap, HeightField)):
            terrain = terrain(obs)
        return self._fields(terrain)

    def _dt(self, obs: Any) -> float:
        return self.dt if self.dt is not None else obs.dt

    # -- the protocol --------------------------------------------------------------------
    def margin(self, roll: Any, pitch: Any) -> Any:
        """The barrier value for a roll and pitch [rad] (floats, arrays or tensors)."""
        return tilt_margin(roll, pitch, self.roll_max, self.pitch_max, self.sharpness)

    def h_now(self, obs: Any) -> float:
        """h at the observed roll and pitch (no prediction)."""
        state = self._state(obs)
        return float(self.margin(float(state[3]), float(state[4])))

    def predict(self, obs: Any, u: torch.Tensor) -> torch.Tensor:
        """The pose (..., 6) that the model predicts for commands ``u`` (..., 2)."""
        state = self._state(obs)
        s = torch.from_numpy(np.array(state)).to(u.dtype)
        return self.model.step(s, u, self._terrain(obs), self._dt(obs))

    def h_next(self, obs: Any, u: torch.Tensor) -> torch.Tensor:
        """h at the predicted pose, shape ``u.shape[:-1]``."""
        pose = self.predict(obs, u)
        return self.margin(pose[..., 3], pose[..., 4])
