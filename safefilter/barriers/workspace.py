"""A geofence: keep the robot's centre inside an axis-aligned rectangle.

``h(p) = min(x − x_min, x_max − x, y − y_min, y_max − y)`` [m] — the distance
from the robot's centre p = (x, y) to the nearest edge of the allowed area
(already shrunk by any margin the caller wants). ``h_next`` is ``h`` one Euler
step of the command ahead, ``p' = p + dt·v·(cos ψ, sin ψ)``, so the discrete
condition ``h_next ≥ (1 − γ) h_now`` caps the speed towards the nearest edge
at ``γ·h / dt``: the robot may approach an edge ever more slowly and never
cross it. It constrains v only (the Euler position does not depend on ω).

Why a terrain filter wants it: the learned T-CBF prefers known flat ground,
which is often *behind* the robot, and a filter left alone reverses onto it
(in the benchmark it reversed off the map on 10 of 60 eval testbeds). The
geofence composes with any other barrier in one :class:`~safefilter.SafetyFilter`.

Observations: a :class:`~safefilter.barriers.TerrainObservation` (x, y and
yaw from its ``state``; ``dt`` from it unless given) or a unicycle state
``(x, y, θ)``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from safefilter.barriers.base import Barrier
from safefilter.errors import ConfigError, InputError

__all__ = ["WorkspaceBarrier"]


class WorkspaceBarrier(Barrier):
    """Distance [m] from the robot's centre to the nearest edge of ``bounds`` (≥ 0 inside).

    Parameters
    ----------
    bounds : (x_min, x_max, y_min, y_max)
        The allowed area [m]; x_min < x_max, y_min < y_max.
    dt : float, optional
        Prediction step [s]; default: the observation's ``dt`` (a
        ``TerrainObservation``), required for plain unicycle states.
    gamma : float
        γ ∈ (0, 1].
    name : str
    relaxable : bool
        False by default: the ``"slack"`` policy never relaxes the geofence
        (it relaxes the other barriers, or brakes).
    """

    def __init__(
        self,
        bounds: Any,
        *,
        dt: float | None = None,
        gamma: float = 0.5,
        name: str = "workspace",
        relaxable: bool = False,
    ) -> None:
        super().__init__(name=name, gamma=gamma)
        self.relaxable = bool(relaxable)
        b = np.asarray(bounds, dtype=np.float64)
        if b.shape != (4,) or not np.isfinite(b).all() or not (b[0] < b[1] and b[2] < b[3]):
            raise ConfigError(
                f"barrier {name!r}: bounds must be finite (x_min, x_max, y_min, y_max) with min < max, got {bounds!r}"
            )
        if dt is not None and not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ConfigError(f"barrier {name!r}: dt must be a positive number of seconds, got {dt!r}")
        self.bounds = tuple(float(v) for v in b)
        self.dt = None if dt is None else float(dt)

    def _pose(self, obs: Any) -> tuple[float, float, float, float]:
        """(x, y, yaw, dt) of an observation."""
        state = getattr(obs, "state", None)
        if state is not None:
            s = np.asarray(state, dtype=np.float64).reshape(-1)
            x, y, yaw = float(s[0]), float(s[1]), float(s[5])
            dt = self.dt if self.dt is not None else float(obs.dt)
        else:
            s = np.asarray(obs, dtype=np.float64)
            if s.shape != (3,):
                raise InputError(
                    f"barrier {self.name!r}: expects a TerrainObservation or a state (x, y, theta), got shape {s.shape}"
                )
            x, y, yaw = (float(v) for v in s)
            if self.dt is None:
                raise InputError(f"barrier {self.name!r}: dt is needed for plain unicycle states")
            dt = self.dt
        if not all(math.isfinite(v) for v in (x, y, yaw, dt)):
            raise InputError(f"barrier {self.name!r}: the observation's pose is not finite")
        return x, y, yaw, dt

    def _h(self, x: Any, y: Any) -> Any:
        x_min, x_max, y_min, y_max = self.bounds
        d = torch.stack([x - x_min, x_max - x, y - y_min, y_max - y], dim=-1)
        return d.min(dim=-1).values

    def h_now(self, obs: Any) -> float:
        x, y, _, _ = self._pose(obs)
        x_min, x_max, y_min, y_max = self.bounds
        return min(x - x_min, x_max - x, y - y_min, y_max - y)

    def h_next(self, obs: Any, u: torch.Tensor) -> torch.Tensor:
        x, y, yaw, dt = self._pose(obs)
        v = u[..., 0]
        return self._h(x + dt * v * math.cos(yaw), y + dt * v * math.sin(yaw))
