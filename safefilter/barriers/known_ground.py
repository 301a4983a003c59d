"""Known ground behind the robot: reverse only onto mapped terrain, stopping is always allowed.

A terrain barrier that looks ahead (T-CBF, roll/pitch) may find its highest value *behind* the
robot, on ground it barely sees, and a filter left alone then reverses onto it: in the benchmark
the T-CBF filter reversed off the map's rear edge on 4 of its 8 failures in Table I
(``benchmarks/results/table1/diagnosis.md``). :class:`KnownGroundBarrier` stands beside such a
barrier in one :class:`~safefilter.SafetyFilter` and allows reversing only as far as the map
knows the ground behind the robot's footprint.

The value
---------
The **reverse clearance** ``c`` [m] is measured on the observation's map at the observed pose:
the swath behind the footprint's rear edge (the body's rectangle, ``robot.length`` ×
``robot.width``, centred on the chassis origin and aligned with the yaw; ``side_margin`` wider
on each side) is sampled every map cell along and across the heading, out to ``margin +
lookbehind`` behind the rear edge, in rows at most one cell apart. ``d`` [m] is the distance
behind the rear edge of the last row before the first row with an unknown (NaN) or off-map
sample: ``margin + lookbehind`` when the whole swath is known, minus one row spacing when the
rear edge's own row is not. Then

    c = d − margin,        h_now = max(c, 0),        h_next(u) = h_now + dt · v   [m]

with v = u[0] the commanded speed [m/s]. So

* ``h_next(0) = h_now ≥ 0`` and, for γ ∈ (0, 1], the condition ``h_next ≥ (1 − γ) h_now``
  always holds at v ≥ 0: **stopping and driving forward are always allowed** (what lies ahead is
  the other barriers' job);
* it caps the reverse speed at ``γ · h_now / dt``: the robot may back up ever more slowly
  towards the first unknown row, and not within ``margin`` of it; with ``c ≤ 0`` (unknown
  ground within ``margin`` of the rear edge, or under it) it refuses every ``v < 0``:
  ``h_next < 0`` for every reversing command there;
* a point is known when it lies inside the map (between its outer cell centres, the closed
  loop's off-map test) and its nearest cell is not NaN, so the map's edge and unknown cells are
  the same thing to this barrier.

``h_next`` is affine in u with the exact gradient ``(dt, 0)``: the barrier brings its own
(:class:`~safefilter.barriers.GradientBarrier`); the swath is sampled once per observation
(memoized in :attr:`TerrainObservation.cache`). ``c`` is the clearance along the current
heading: a reversing arc moves the rear corners sideways by ``dt · |ω| ·`` (half the width) per
step at most, which the next step measures again; ``side_margin`` buys room for it.

Hard by default
---------------
Like :class:`~safefilter.barriers.WorkspaceBarrier`, ``relaxable`` is False: the ``"slack"``
policy never relaxes its row, and the filter verifies its true condition at whatever a policy
returns (braking where it fails; braking always meets it). When the other barrier asks for
reversing onto unknown ground, the filter's answer is therefore no faster backwards than this
barrier allows, and the slack answer sits at that limit (standing still when ``c ≤ 0``).

What it is not
--------------
"Known" is not "safe": whether the known ground behind is traversable is the other barriers'
question (the T-CBF barrier stays in the filter beside this one). It reads only the map's known
mask, not heights; it ignores the robot's roll and pitch (the swath is the body's rectangle
projected on the ground plane).

Example
-------
>>> import numpy as np
>>> from safefilter.barriers import KnownGroundBarrier, TerrainObservation
>>> from safefilter.terrain import HeightMap
>>> heights = np.zeros((31, 11))            # x from 0 to 3 m, 0.1-m cells
>>> heights[:5] = np.nan                    # unknown for x ≤ 0.4 m
>>> obs = TerrainObservation([1.5, 0.5, 0.06, 0.0, 0.0, 0.0], HeightMap(heights, 0.1), dt=0.1)
>>> bar = KnownGroundBarrier(margin=0.1, lookbehind=2.0)
>>> round(bar.h_now(obs), 4)  # rear edge at x = 1.2385; last known row x = 0.5385: 0.7 − 0.1
0.6
>>> round(float(bar.evaluate_next(obs, np.array([-0.8, 0.0]))), 4)
0.52
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from safefilter.barriers.base import GradientBarrier
from safefilter.barriers.linearization import Linearization
from safefilter.barriers.observation import TerrainObservation
from safefilter.errors import ConfigError, InputError
from safefilter.robot import V4W, RobotSpec

__all__ = ["KnownGroundBarrier"]


def _length(value: Any, what: str, barrier: str, *, positive: bool) -> float:
    """A configuration length [m]: a finite real number, > 0 (``positive``) or ≥ 0."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigError(f"barrier {barrier!r}: {what} must be a number of metres, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or v < 0 or (positive and v == 0):
        bound = "> 0" if positive else "≥ 0"
        raise ConfigError(f"barrier {barrier!r}: {what} must be a finite number {bound} [m], got {value!r}")
    return v


class KnownGroundBarrier(GradientBarrier):
    """Reverse clearance [m] on known ground behind the footprint (see the module docstring).

    Parameters
    ----------
    robot : RobotSpec
        Body size (``length``, ``width`` [m]) of the footprint; default the V4W.
    margin : float
        [m] How far behind the footprint's rear edge the ground must be known before any
        reversing is allowed; the robot never backs up within ``margin`` of an unknown row.
    side_margin : float
        [m] Added to the swath's width on each side (≥ 0).
    lookbehind : float
        [m] How far beyond ``margin`` the swath is sampled (> 0); the clearance saturates there.
    dt : float, optional
        Prediction step [s]; default the observation's ``dt``.
    gamma : float
        γ ∈ (0, 1]: the reverse speed is capped at ``γ · h_now / dt``.
    name : str
    relaxable : bool
        False by default: a hard barrier (the ``"slack"`` policy never relaxes it).
    """

    def __init__(
        self,
        *,
        robot: RobotSpec = V4W,
        margin: float = 0.05,
        side_margin: float = 0.0,
        lookbehind: float = 0.5,
        dt: float | None = None,
        gamma: float = 0.5,
        name: str = "known_ground",
        relaxable: bool = False,
    ) -> None:
        super().__init__(name=name, gamma=gamma)
        if not isinstance(robot, RobotSpec):
            raise ConfigError(f"barrier {name!r}: robot must be a RobotSpec, got {type(robot).__name__}")
        if not isinstance(relaxable, bool):
            raise ConfigError(f"barrier {name!r}: relaxable must be True or False, got {relaxable!r}")
        self.robot = robot
        self.margin = _length(margin, "margin", name, positive=False)
        self.side_margin = _length(side_margin, "side_margin", name, positive=False)
        self.lookbehind = _length(lookbehind, "lookbehind", name, positive=True)
        self.dt = None if dt is None else _length(dt, "dt [s]", name, positive=True)
        self.relaxable = relaxable
        self._half_length = 0.5 * _length(robot.length, "robot.length", name, positive=True)
        self._half_width = 0.5 * _length(robot.width, "robot.width", name, positive=True) + self.side_margin

    def __repr__(self) -> str:
        return (
            f"KnownGroundBarrier(name={self.name!r}, gamma={self.gamma}, margin={self.margin}, "
            f"lookbehind={self.lookbehind}, relaxable={self.relaxable})"
        )

    # -- the clearance ------------------------------------------------------------------
    def _obs(self, obs: Any) -> TerrainObservation:
        if not isinstance(obs, TerrainObservation):
            raise InputError(f"barrier {self.name!r}: obs must be a TerrainObservation, got {type(obs).__name__}")
        return obs

    def clearance(self, obs: TerrainObservation) -> float:
        """The reverse clearance ``c = d − margin`` [m] at the observed pose (may be negative).

        ``c ∈ [−margin − one row, lookbehind]``; see the module docstring. Memoized in ``obs.cache``
        (shared by barriers of the same footprint, margin and lookbehind).
        """
        obs = self._obs(obs)
        # keyed by what the value depends on (not id(self): a freed barrier's id is reused)
        key = ("known_ground_clearance", self._half_length, self._half_width, self.margin, self.lookbehind)
        cached = obs.cache.get(key)
        if cached is not None:
            return float(cached)
        c = self._clearance(obs)
        obs.cache[key] = c
        return c

    def _clearance(self, obs: TerrainObservation) -> float:
        hm = obs.heightmap
        res = hm.resolution
        reach = self.margin + self.lookbehind
        n_rows = max(1, math.ceil(reach / res - 1e-9))
        s = np.linspace(0.0, reach, n_rows + 1)  # distance behind the rear edge, spacing ≤ one cell
        n_cols = max(1, math.ceil(2.0 * self._half_width / res - 1e-9))
        lat = np.linspace(-self._half_width, self._half_width, n_cols + 1)
        x, y, yaw = (float(v) for v in obs.state[[0, 1, 5]])
        c, sn = math.cos(yaw), math.sin(yaw)
        back = -self._half_length - s[:, None]  # body-frame x of each row (rows × 1)
        px = x + c * back - sn * lat[None, :]
        py = y + sn * back + c * lat[None, :]
        known = hm.contains(px, py)
        i = np.rint((px - hm.origin[0]) / res).astype(np.intp)
        j = np.rint((py - hm.origin[1]) / res).astype(np.intp)
        nx, ny = hm.shape
        np.clip(i, 0, nx - 1, out=i)
        np.clip(j, 0, ny - 1, out=j)
        known &= hm.known[i, j]
        clear = known.all(axis=1)
        if clear.all():
            d = reach
        else:
            first = int(np.argmin(clear))  # the first row with an unknown or off-map sample
            d = float(s[first - 1]) if first > 0 else -float(s[1])
        return d - self.margin

    def _dt(self, obs: TerrainObservation) -> float:
        return self.dt if self.dt is not None else float(obs.dt)

    # -- the protocol --------------------------------------------------------------------
    def h_now(self, obs: Any) -> float:
        """``max(c, 0)`` [m]: the reverse travel left on known ground (0: no reversing)."""
        return max(self.clearance(obs), 0.0)

    def h_next(self, obs: Any, u: torch.Tensor) -> torch.Tensor:
        """Torch reference: ``h_now + dt · v`` for commands ``u`` (..., 2)."""
        return self.h_now(obs) + self._dt(self._obs(obs)) * u[..., 0]

    def evaluate_next(self, obs: Any, u: np.ndarray) -> float | np.ndarray:
        u = np.asarray(u, dtype=np.float64)
        h0, dt = self.h_now(obs), self._dt(self._obs(obs))
        if u.ndim == 2:
            return h0 + dt * u[:, 0]
        return h0 + dt * float(u[0])

    def linearize(self, obs: Any, u0: np.ndarray) -> Linearization:
        u0 = np.asarray(u0, dtype=np.float64)
        h0, dt = self.h_now(obs), self._dt(self._obs(obs))
        grad = np.zeros(u0.shape[0])
        grad[0] = dt
        return Linearization(h0 + dt * float(u0[0]), grad)

    def linearize_batch(self, obs: Any, U0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        U0 = np.asarray(U0, dtype=np.float64)
        h0, dt = self.h_now(obs), self._dt(self._obs(obs))
        grads = np.zeros(U0.shape)
        grads[:, 0] = dt
        return h0 + dt * U0[:, 0], grads
