"""What terrain barriers read: the robot's state, its elevation map, its last command.

Every terrain-aware barrier (analytic roll/pitch, the learned T-CBF) takes a
:class:`TerrainObservation` as ``obs``, so they can be stacked in one
:class:`~safefilter.filter.SafetyFilter` and fed from a real robot or from
:class:`safefilter.sim.TerrainEnv` alike.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from safefilter.errors import InputError
from safefilter.terrain.heightmap import HeightMap

__all__ = ["TerrainObservation"]


@dataclass(frozen=True, eq=False)
class TerrainObservation:
    """One control step's view of the world.

    Attributes
    ----------
    state : ndarray, shape (6,)
        Robot pose (x [m], y [m], z [m], roll [rad], pitch [rad], yaw [rad]) in
        the world frame (pitch positive = nose down, see :mod:`safefilter.dynamics.frames`).
    heightmap : HeightMap
        Elevation map in the world frame (robot-centred local map or a global
        one); NaN cells are unknown.
    last_command : ndarray, shape (2,)
        The command (v [m/s], ω [rad/s]) applied over the previous step.
    dt : float
        Control period [s]: the barrier's "next state" is ``dt`` ahead.
    cache : dict
        Scratch space for barriers to memoize per-observation work (e.g. the
        torch copy of the map); never read by the filter.
    """

    state: np.ndarray
    heightmap: HeightMap
    last_command: np.ndarray = field(default_factory=lambda: np.zeros(2))
    dt: float = 0.1
    cache: dict[str, Any] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        state = np.asarray(self.state, dtype=np.float64).reshape(-1)
        if state.shape != (6,) or not np.all(np.isfinite(state)):
            raise InputError(f"state must be 6 finite numbers (x, y, z, roll, pitch, yaw), got {self.state!r}")
        cmd = np.asarray(self.last_command, dtype=np.float64).reshape(-1)
        if cmd.shape != (2,) or not np.all(np.isfinite(cmd)):
            raise InputError(f"last_command must be 2 finite numbers (v, omega), got {self.last_command!r}")
        if not isinstance(self.heightmap, HeightMap):
            raise InputError(f"heightmap must be a safefilter.terrain.HeightMap, got {type(self.heightmap).__name__}")
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise InputError(f"dt must be a positive number of seconds, got {self.dt!r}")
        object.__setattr__(self, "state", state)
        object.__setattr__(self, "last_command", cmd)
        object.__setattr__(self, "dt", float(self.dt))
