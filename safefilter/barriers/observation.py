"""What terrain barriers read: the robot's state, its elevation map, its last command.

Every terrain-aware barrier (analytic roll/pitch, the learned T-CBF) takes a
:class:`TerrainObservation` as ``obs``, so they can be stacked in one
:class:`~safefilter.filter.SafetyFilter` and fed from a real robot or from
:class:`safefilter.sim.TerrainEnv` alike (:meth:`TerrainObservation.from_env`).

Conventions
-----------
* ``state`` — (x, y, z, roll, pitch, yaw) [m, m, m, rad, rad, rad] in the world
  frame (pitch positive = nose down, see :mod:`safefilter.dynamics.frames`):
  the *measured* pose; a barrier's ``h_now`` reads it, its ``h_next`` predicts
  from it.
* ``heightmap`` — the elevation map in the world frame (the robot's local map
  or a whole testbed); NaN cells are unknown, which is normal input.
* ``last_command`` — the command (v [m/s], ω [rad/s]) applied over the previous step.
* ``dt`` — the control period [s]: a barrier's "next state" is ``dt`` ahead
  unless the barrier was built with its own ``dt``.

The arrays are copied to float64 and made read-only. ``cache`` is scratch space
for barriers (per observation). Barriers turn the map into the torch view they
predict on with a :class:`HeightFieldCache` of their own, so a closed loop that
builds a new observation every step around the same map does not rebuild it.
"""

from __future__ import annotations

import math
from collections.abc import Hashable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from safefilter.dynamics.heightfield import HeightField
from safefilter.errors import InputError, SafeFilterError
from safefilter.terrain.heightmap import HeightMap

__all__ = ["TerrainObservation", "HeightFieldCache"]


def _frozen_vector(value: Any, n: int, what: str) -> np.ndarray:
    """``value`` as a read-only finite float64 array of shape (n,), else InputError."""
    try:
        raw = np.asarray(value)
        a = np.array(raw, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError, RuntimeError) as exc:
        raise InputError(f"{what} must be {n} finite numbers: {exc}") from None
    if raw.dtype.kind not in "iuf":
        raise InputError(f"{what} must be {n} real numbers, got dtype {raw.dtype}")
    if a.shape != (n,) or not np.isfinite(a).all():
        raise InputError(f"{what} must be {n} finite numbers, got {value!r}")
    a.flags.writeable = False
    return a


class HeightFieldCache:
    """The :class:`HeightField` of a map, built once and reused while the same map comes back.

    Holds the fields of the ``size`` most recently used maps (by identity; a
    HeightMap never changes). The cache lives in the barrier, not on the map:
    a HeightField refers to its map, so storing it on the map (e.g. with
    :meth:`HeightMap.derived`) makes a reference cycle that only the cyclic
    garbage collector frees — in a long run with a new map per episode the
    resident memory then grew by ≈ 40 MiB per 1,000 steps
    (``benchmarks/soak.py``) before a full collection came.

    Parameters
    ----------
    dtype : torch.dtype
        Dtype of the fields built here.
    size : int
        Maps kept (≥ 1).
    error : type
        The library exception raised for a terrain that is neither a HeightMap
        nor a HeightField (default :class:`~safefilter.errors.InputError`; the
        nominal planners, which share this cache, raise :class:`~safefilter.errors.TerrainError`).

    Notes
    -----
    Unknown (NaN) cells are filled with the lowest known height (the
    conservative default of :mod:`safefilter.dynamics.heightfield`). A
    :class:`HeightField` passed in is returned as it is.
    """

    def __init__(
        self, dtype: torch.dtype = torch.float64, size: int = 2, *, error: type[SafeFilterError] = InputError
    ) -> None:
        if isinstance(size, bool) or not isinstance(size, int) or size < 1:
            raise InputError(f"HeightFieldCache size must be a positive integer, got {size!r}")
        self.dtype = dtype
        self.size = size
        self.error = error
        self._entries: list[tuple[HeightMap, HeightField]] = []

    def __call__(self, terrain: HeightMap | HeightField) -> HeightField:
        if isinstance(terrain, HeightField):
            return terrain
        if not isinstance(terrain, HeightMap):
            raise self.error(f"expected a HeightMap or HeightField, got {type(terrain).__name__}")
        entries = self._entries
        for i, (hm, hf) in enumerate(entries):
            if hm is terrain:
                if i:
                    entries.insert(0, entries.pop(i))
                return hf
        hf = HeightField(terrain, dtype=self.dtype)
        entries.insert(0, (terrain, hf))
        del entries[self.size :]
        return hf


def _non_negative(value: Any, what: str) -> float:
    """``value`` as a finite float ≥ 0, or the library's error saying ``what`` it must be."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{what}, got {value!r}") from None
    if isinstance(value, bool) or not (math.isfinite(v) and v >= 0):
        raise InputError(f"{what}, got {value!r}")
    return v


@dataclass(frozen=True, eq=False)
class TerrainObservation:
    """One control step's view of the world (see the module docstring).

    Attributes
    ----------
    state : ndarray, shape (6,)
        Robot pose (x [m], y [m], z [m], roll [rad], pitch [rad], yaw [rad]).
    heightmap : HeightMap
        Elevation map in the world frame; NaN cells are unknown.
    last_command : ndarray, shape (2,)
        The command (v [m/s], ω [rad/s]) applied over the previous step (default zeros).
    dt : float
        Control period [s].
    map_age : float
        [s] How old the map is: the time since it was last updated (0 for a map of this
        instant, the default). An input guard (:class:`~safefilter.barriers.tcbf.guard.PatchGuard`
        ``max_map_age``) calls every command unsafe on a map older than it allows.
    pose_jump : float
        [m] How far localization moved the robot's pose at this step beyond what odometry
        predicted (a relocalization or loop closure: 0 for a smooth estimate, the default).
        A map placed by a pose that just jumped may lie shifted under the robot; an input
        guard (:class:`~safefilter.barriers.tcbf.guard.PatchGuard` ``max_pose_jump``) calls
        every command unsafe after a jump larger than it allows.
    cache : dict
        Scratch space for barriers to memoize per-observation work; never read by the filter.

    Raises
    ------
    InputError
        On a wrongly shaped, non-numeric or non-finite state or command, a
        non-positive ``dt``, or a map that is not a HeightMap.
    """

    state: np.ndarray
    heightmap: HeightMap
    last_command: np.ndarray = field(default_factory=lambda: np.zeros(2))
    dt: float = 0.1
    map_age: float = 0.0
    pose_jump: float = 0.0
    cache: dict[Hashable, Any] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        state = _frozen_vector(self.state, 6, "state (x, y, z, roll, pitch, yaw)")
        cmd = _frozen_vector(self.last_command, 2, "last_command (v, omega)")
        if not isinstance(self.heightmap, HeightMap):
            raise InputError(f"heightmap must be a safefilter.terrain.HeightMap, got {type(self.heightmap).__name__}")
        try:
            dt = float(self.dt)
        except (TypeError, ValueError):
            raise InputError(f"dt must be a positive number of seconds, got {self.dt!r}") from None
        if isinstance(self.dt, bool) or not (math.isfinite(dt) and dt > 0):
            raise InputError(f"dt must be a positive number of seconds, got {self.dt!r}")
        age = _non_negative(self.map_age, "map_age must be a number of seconds ≥ 0")
        jump = _non_negative(self.pose_jump, "pose_jump must be a distance ≥ 0 [m]")
        object.__setattr__(self, "state", state)
        object.__setattr__(self, "last_command", cmd)
        object.__setattr__(self, "dt", dt)
        object.__setattr__(self, "map_age", age)
        object.__setattr__(self, "pose_jump", jump)

    @classmethod
    def from_env(
        cls, obs: dict, resolution: float, *, last_command: Any = (0.0, 0.0), dt: float = 0.1
    ) -> TerrainObservation:
        """From an observation of :class:`safefilter.sim.env.TerrainEnv`.

        Parameters
        ----------
        obs : dict
            With ``"state"`` (12,) = pose (6) then velocities (6), and the local
            map (``"elevation"``, ``"known"``, ``"map_origin"``).
        resolution : float
            The local map's cell size [m] (``LocalMapConfig.resolution``).
        last_command : array_like (2,)
        dt : float
            Control period [s].
        """
        from safefilter.sim.localmap import local_heightmap  # pure numpy, no MuJoCo

        try:
            state = np.asarray(obs["state"], dtype=np.float64).reshape(-1)[:6]
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"obs must hold a numeric 'state': {exc}") from exc
        return cls(state=state, heightmap=local_heightmap(obs, resolution), last_command=last_command, dt=dt)
