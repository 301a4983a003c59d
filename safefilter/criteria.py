"""``SafetyCriteria``: what counts as a rollover, being immobilized, or reaching the goal.

One frozen config object shared by the physics environment's event detector
(:mod:`safefilter.sim.events`) and the T-CBF labels, so that "unsafe" means the
same thing when data is labelled and when a benchmark episode is judged.

Chosen defaults and the measurements behind them
------------------------------------------------
Measured in the MuJoCo crawler (:mod:`safefilter.sim`, default
:class:`~safefilter.sim.model.CrawlerParams`, friction 1.0), static tests on
planar slopes:

* Side slope, heading along the contour: stable up to a 42° slope (chassis
  roll 46.3° at rest: the axle articulation and springs add ≈ 3–4° to the
  slope), tips over from 43°. Driving along a 20° slope: roll ≤ 22.5°.
  → ``roll_thresh = 0.70 rad`` (40.1°), ≈ 6° below the largest stable roll.
* Uphill: it climbs a 40° slope, stalls and slides back at ≈ 44–45° (μ = 1
  limits any slope to 45°) and flips over backwards on 48°; geometric pitch
  tip-over angle atan(0.156 m / 0.12 m) ≈ 52°.
  → ``pitch_thresh = 0.785 rad`` (45°), the steepest pitch it can hold.
* Diagonal headings (30–60° to the fall line) slide and yaw before tipping;
  total tilt stayed stable up to ≈ 54–58° and tipped from 47° slopes.
  → ``tilt_thresh = 0.87 rad`` (49.8°) for combined roll and pitch.
* Ledges, approached squarely at 0.3–0.5 m/s: it climbs 0.075 m (1.25 wheel
  radii) and is stranded from 0.09 m (1.5 radii) up; at the ledge the chassis
  stays within 1 cm while the wheels spin. Approached at an angle (one wheel
  at a time) or faster than ≈ 0.6 m/s (momentum) it sometimes gets up 0.09 to
  0.12 m: with friction 1 a wheel can climb a face, and the front axle hops.
  → ``stuck_distance = 0.05 m`` over ``stuck_window = 2.0 s`` while
  ``|v_cmd| ≥ stuck_speed = 0.1 m/s`` (driving at 0.1 m/s covers 0.2 m in
  the window, four times the distance threshold).
* ``goal_tolerance = 0.1 m`` as in the T-CBF paper's planner.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from safefilter.errors import ConfigError

__all__ = ["SafetyCriteria", "DEFAULT_CRITERIA"]


@dataclass(frozen=True)
class SafetyCriteria:
    """Thresholds of the unsafe events.

    Attributes
    ----------
    roll_thresh : float
        |roll| at or beyond which the robot counts as rolled over [rad].
    pitch_thresh : float
        |pitch| at or beyond which the robot counts as rolled over [rad].
    tilt_thresh : float
        Angle between the body z axis and world up (acos(cos roll · cos pitch)) at or
        beyond which the robot counts as rolled over [rad]. Catches combined roll and
        pitch where neither alone crosses its threshold.
    stuck_distance : float
        The robot is immobilized when it stayed within this distance [m] (horizontal)
        of where it was ``stuck_window`` ago ...
    stuck_window : float
        ... over this time window [s] ...
    stuck_speed : float
        ... while every command in the window asked for ``|v| ≥ stuck_speed`` [m/s].
    goal_tolerance : float
        The goal is reached within this horizontal distance [m].
    """

    roll_thresh: float = 0.70
    pitch_thresh: float = 0.785
    tilt_thresh: float = 0.87
    stuck_distance: float = 0.05
    stuck_window: float = 2.0
    stuck_speed: float = 0.1
    goal_tolerance: float = 0.1

    def __post_init__(self) -> None:
        for name in ("roll_thresh", "pitch_thresh", "tilt_thresh"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 < value <= math.pi):
                raise ConfigError(f"SafetyCriteria.{name} must be an angle in (0, π] rad, got {value!r}")
        for name in ("stuck_distance", "stuck_window", "stuck_speed", "goal_tolerance"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise ConfigError(f"SafetyCriteria.{name} must be a positive finite number, got {value!r}")


#: The defaults measured above.
DEFAULT_CRITERIA = SafetyCriteria()
