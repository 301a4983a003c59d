"""Ackermann steering: from a body command (v, ω) to steering angles and wheel speeds.

Pure NumPy (no MuJoCo), so the kinodynamic model and tests can use the same
mapping as the physics world.

Convention
----------
``v`` [m/s] is the forward speed of the robot's longitudinal axis (every
point on the body x axis has the same forward velocity component in planar
motion) and ``ω`` [rad/s] the yaw rate. The instantaneous centre of rotation
lies on the rear-axle line, so the virtual (bicycle) front wheel angle is

    δ = atan(L ω / v),   clipped to [steer_min, steer_max],

and the yaw rate actually commanded is ``v · tan(δ) / L`` — a command with
more curvature than the steering allows is turned as tightly as possible.
At ``v = 0`` the robot cannot yaw; the wheels are steered towards the sign of
ω (full lock) and do not spin.

Each front wheel points at the centre of rotation, ``δ_i = atan2(κ L, 1 − κ y_i)``
with the curvature ``κ = tan(δ)/L`` and the wheel's lateral offset ``y_i``
(+ left). Each wheel spins at the speed of its own path (no scrub):
``v_i = v · sqrt((1 − κ y_i)² + (κ x_i)²)`` with ``x_i`` its distance ahead of the
rear axle. Driving straight, every wheel turns at ``v / r``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from safefilter.robot import V4W, RobotSpec

__all__ = ["AckermannTargets", "ackermann_targets"]


@dataclass(frozen=True)
class AckermannTargets:
    """Actuator targets for one command.

    Attributes
    ----------
    steer : float
        Virtual front-wheel angle δ after clipping [rad] (+ = left).
    steer_left, steer_right : float
        Front-left / front-right wheel angles [rad].
    wheel_speeds : ndarray, shape (4,)
        Spin rates [rad/s] of the front-left, front-right, rear-left, rear-right wheels.
    yaw_rate : float
        The yaw rate the targets realize, v·tan(δ)/L [rad/s].
    """

    steer: float
    steer_left: float
    steer_right: float
    wheel_speeds: np.ndarray
    yaw_rate: float


def ackermann_targets(v: float, omega: float, robot: RobotSpec = V4W) -> AckermannTargets:
    """Steering angles and wheel spin rates for the command (v [m/s], ω [rad/s])."""
    v = float(v)
    omega = float(omega)
    L = robot.wheelbase
    sign = 1.0 if v >= 0.0 else -1.0
    if v == 0.0 and omega == 0.0:
        delta = 0.0
    else:
        delta = math.atan2(L * omega * sign, abs(v))
    delta = min(max(delta, robot.steer_min), robot.steer_max)
    kappa = math.tan(delta) / L
    half_t = 0.5 * robot.track
    # wheels: (x ahead of the rear axle, y left)
    xs = (L, L, 0.0, 0.0)
    ys = (half_t, -half_t, half_t, -half_t)
    speeds = np.array([v * math.hypot(1.0 - kappa * y, kappa * x) for x, y in zip(xs, ys)]) / robot.wheel_radius
    steer_left = math.atan2(kappa * L, 1.0 - kappa * half_t)
    steer_right = math.atan2(kappa * L, 1.0 + kappa * half_t)
    return AckermannTargets(
        steer=delta,
        steer_left=steer_left,
        steer_right=steer_right,
        wheel_speeds=speeds,
        yaw_rate=v * kappa,
    )
