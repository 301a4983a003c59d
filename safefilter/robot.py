"""The robot this library targets by default: the V4W 1/10-scale crawler.

Numbers from the T-CBF paper and RobotiXX's public code (see DESIGN.md).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["RobotSpec", "V4W"]


@dataclass(frozen=True)
class RobotSpec:
    """Geometry and limits of an Ackermann-steered wheeled robot.

    Attributes
    ----------
    length, width, height : float
        Chassis size [m].
    wheelbase : float
        Front-to-rear axle distance [m].
    track : float
        Left-to-right wheel centre distance [m].
    wheel_radius : float
        [m].
    mass : float
        Total mass [kg].
    com_height : float
        Centre of mass above the ground on flat terrain [m].
    v_min, v_max : float
        Speed range [m/s].
    steer_min, steer_max : float
        Front steering angle range [rad] (positive = left).
    """

    length: float = 0.523
    width: float = 0.249
    height: float = 0.2
    wheelbase: float = 0.312
    track: float = 0.24
    wheel_radius: float = 0.06
    mass: float = 3.6
    com_height: float = 0.12
    v_min: float = -0.8
    v_max: float = 2.1
    steer_min: float = -0.43
    steer_max: float = 0.38

    @property
    def max_curvature(self) -> float:
        """Largest |curvature| reachable by steering [1/m] (tan(steer)/wheelbase)."""
        import math

        return math.tan(max(abs(self.steer_min), abs(self.steer_max))) / self.wheelbase


V4W = RobotSpec()
