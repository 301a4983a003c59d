"""``GoToGoalController``: a hand-written, pure-pursuit style go-to-goal controller.

No model, no terrain: a baseline and the kind of controller a user filters
through the safety filter. With d the distance to the goal and α the bearing
of the goal relative to the heading:

* d ≤ tolerance: stop (zero command, done).
* Goal ahead (cos α > 0) and the pure-pursuit arc through it feasible
  (curvature κ = 2 sin α / d within the steering limit of that side): drive
  the arc, v = clip(k_v · d, v_creep, v_max), ω = v · κ. The arc through the
  goal tangent to the heading stays the same arc as the robot drives it, so
  the robot arrives at the goal.
* Otherwise the goal needs a tighter turn than the steering allows. If it lies
  outside the full-lock turning circle on its side, turn at full lock at
  ``turn_speed`` until the arc becomes feasible; if it lies inside that circle
  (unreachable forwards), reverse straight at ``reverse_speed``, which moves
  the goal out of the circle.

Speeds are proportional to the distance, so the robot slows down near the
goal; ``v_creep`` keeps it from creeping asymptotically. The command is
clipped to the box ``u_min ≤ u ≤ u_max``.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from safefilter.dynamics.heightfield import HeightField
from safefilter.errors import ConfigError
from safefilter.nominal.base import PlanInfo, as_goal, as_state
from safefilter.robot import V4W, RobotSpec
from safefilter.terrain.heightmap import HeightMap
from safefilter.validation import check_positive

__all__ = ["GoToGoalController"]


class GoToGoalController:
    """Proportional pure-pursuit controller towards a fixed goal.

    Parameters
    ----------
    robot : RobotSpec
        Steering limits (curvature range tan(steer)/wheelbase).
    k_v : float
        Speed gain [1/s]: v = k_v · distance before the caps.
    v_max : float
        Top speed [m/s].
    v_creep : float
        Lowest forward speed while not done [m/s].
    turn_speed : float
        Speed of full-lock turns towards a goal beside or behind the robot [m/s].
    reverse_speed : float
        Speed of backing up from a goal inside the turning circle [m/s].
    goal_tolerance : float
        Stop within this distance [m].
    u_min, u_max : (float, float)
        Command box (v [m/s], ω [rad/s]).
    """

    def __init__(
        self,
        robot: RobotSpec = V4W,
        *,
        k_v: float = 1.0,
        v_max: float = 1.0,
        v_creep: float = 0.15,
        turn_speed: float = 0.4,
        reverse_speed: float = 0.3,
        goal_tolerance: float = 0.1,
        u_min: tuple[float, float] = (-0.8, -1.5),
        u_max: tuple[float, float] = (1.0, 1.5),
    ) -> None:
        if not isinstance(robot, RobotSpec):
            raise ConfigError(f"robot must be a RobotSpec, got {type(robot).__name__}")
        self.robot = robot
        self.k_v = check_positive(k_v, "k_v")
        self.v_max = check_positive(v_max, "v_max")
        self.v_creep = check_positive(v_creep, "v_creep")
        self.turn_speed = check_positive(turn_speed, "turn_speed")
        self.reverse_speed = check_positive(reverse_speed, "reverse_speed")
        self.goal_tolerance = check_positive(goal_tolerance, "goal_tolerance")
        if self.v_creep > self.v_max:
            raise ConfigError(f"v_creep ({v_creep}) must not exceed v_max ({v_max})")
        self.u_min = np.array(u_min, dtype=np.float64).reshape(-1)
        self.u_max = np.array(u_max, dtype=np.float64).reshape(-1)
        if self.u_min.shape != (2,) or self.u_max.shape != (2,) or not (self.u_min <= self.u_max).all():
            raise ConfigError(f"u_min and u_max must be (v, omega) pairs with u_min <= u_max, got {u_min}, {u_max}")
        L = robot.wheelbase
        # largest curvature to the left (κ > 0) and to the right (κ < 0, as a magnitude) [1/m]
        self._kappa_left = math.tan(robot.steer_max) / L
        self._kappa_right = math.tan(-robot.steer_min) / L
        if not (self._kappa_left > 0 and self._kappa_right > 0):
            raise ConfigError("the robot's steering range must include both left and right turns")
        self.last_info: PlanInfo | None = None

    def reset(self, *, seed: int | None = None) -> None:
        """Nothing to forget (the controller is memoryless); ``seed`` is accepted for the common interface."""
        self.last_info = None

    def act(self, state: Any, terrain: HeightField | HeightMap | None, goal: Any) -> np.ndarray:
        """Command (v [m/s], ω [rad/s]), float64 (2,). ``terrain`` is ignored (may be ``None``)."""
        t0 = time.perf_counter()
        s, g = as_state(state), as_goal(goal)
        dx, dy = g[0] - s[0], g[1] - s[1]
        d = math.hypot(dx, dy)
        if d <= self.goal_tolerance:
            u = np.zeros(2)
        else:
            u = self._command(d, _wrap(math.atan2(dy, dx) - s[5]))
            u = np.clip(u, self.u_min, self.u_max)
        self.last_info = PlanInfo(command=u, done=d <= self.goal_tolerance, distance=d, time_s=time.perf_counter() - t0)
        return u

    def _command(self, d: float, alpha: float) -> np.ndarray:
        """(v, ω) for a goal at distance d [m] and bearing α [rad] (d > tolerance)."""
        side = 1.0 if alpha >= 0 else -1.0
        kappa_lim = self._kappa_left if side > 0 else self._kappa_right
        if math.cos(alpha) > 0:
            kappa = 2.0 * math.sin(alpha) / d
            if abs(kappa) <= kappa_lim:
                v = min(max(self.k_v * d, self.v_creep), self.v_max)
                return np.array([v, v * kappa])
        # too tight for the steering: turn at full lock if the goal lies outside the turning circle
        radius = 1.0 / kappa_lim
        gx, gy = d * math.cos(alpha), d * math.sin(alpha)  # goal in the body frame
        if math.hypot(gx, gy - side * radius) > radius:
            v = min(self.turn_speed, self.v_max)
            return np.array([v, side * v * kappa_lim])
        return np.array([-self.reverse_speed, 0.0])


def _wrap(a: float) -> float:
    """Angle wrapped to [−π, π)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi
