"""Scripted tele-operation: the "manually driven runs" of the T-CBF paper, as command generators.

A driver picks where a drive starts and, every control step, the command
(v [m/s], ω [rad/s]) from the robot's state — as an operator with a joystick
would. Two kinds (:data:`DRIVERS`, a registry name → class):

* ``"random"`` — **smooth random commands**: Ornstein–Uhlenbeck processes on
  v and ω (mean speed drawn per drive, some drives mostly in reverse), from a
  random start pose anywhere on the bed. Within ``edge_margin`` of the map's
  edge the operator steers back towards the middle (the world ends there).
* ``"hazard"`` — **drives aimed at a hazard** of the testbed
  (:attr:`~safefilter.terrain.Testbed.hazards`: ledges, rock piles / side
  slopes, gaps, the big rocks on the start–goal line): start 0.7–1.6 m away,
  steer at it with a proportional heading controller plus OU noise at a speed
  drawn for the drive. Rock piles are approached either at their top (pitch)
  or along a flank (side slope: roll), ledges and gaps squarely or at an
  angle (one wheel first). Once past the aim point the operator keeps going
  with random commands. A testbed without hazards falls back to "random".

Drivers are deterministic functions of their ``numpy.random.Generator``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from safefilter.errors import ConfigError
from safefilter.robot import V4W, RobotSpec
from safefilter.terrain.generate import Testbed

__all__ = ["DriverConfig", "Driver", "RandomDriver", "HazardDriver", "DRIVERS", "make_driver"]


@dataclass(frozen=True)
class DriverConfig:
    """Parameters of the scripted operators.

    Attributes
    ----------
    speed : (float, float)
        Range of a drive's mean forward speed [m/s] (uniform).
    reverse_share : float
        Share of random drives driven mostly in reverse.
    reverse_speed : (float, float)
        Range of the mean speed of those [m/s] (negative).
    v_sigma, v_theta : float
        OU noise [m/s/√s] and mean reversion rate [1/s] of v.
    omega_sigma, omega_theta : float
        The same for ω [rad/s/√s], [1/s].
    heading_gain : float
        Proportional gain of the hazard driver's heading controller [1/s].
    edge_margin : float
        The operator turns back when the point ``edge_lookahead`` [m] ahead (in the
        direction of travel) comes within this distance [m] of the map's edge ...
    edge_lookahead : float
    edge_speed : float
        ... at full steering lock and at most this speed [m/s].
    start_tilt_max : float
        Largest roll / pitch of the analytic model at a start pose [rad] (steeper poses are redrawn).
    approach_distance : (float, float)
        Start distance from a hazard's aim point [m].
    """

    speed: tuple[float, float] = (0.25, 1.6)
    reverse_share: float = 0.1
    reverse_speed: tuple[float, float] = (-0.7, -0.25)
    v_sigma: float = 0.35
    v_theta: float = 0.8
    omega_sigma: float = 1.2
    omega_theta: float = 1.5
    heading_gain: float = 2.0
    edge_margin: float = 0.35
    edge_lookahead: float = 1.0
    edge_speed: float = 0.6
    start_tilt_max: float = 0.3
    approach_distance: tuple[float, float] = (0.7, 1.6)

    def __post_init__(self) -> None:
        for name in ("speed", "reverse_speed", "approach_distance"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise ConfigError(f"DriverConfig.{name} must be a range (lo ≤ hi), got {getattr(self, name)!r}")
        if not 0.0 <= self.reverse_share <= 1.0:
            raise ConfigError(f"DriverConfig.reverse_share must be in [0, 1], got {self.reverse_share!r}")
        for name in (
            "v_sigma",
            "v_theta",
            "omega_sigma",
            "omega_theta",
            "heading_gain",
            "edge_margin",
            "edge_lookahead",
            "edge_speed",
            "start_tilt_max",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"DriverConfig.{name} must be ≥ 0, got {v!r}")


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class _OU:
    """One Ornstein–Uhlenbeck process x' = θ(μ − x) + σ ξ, exact discretization."""

    def __init__(self, rng: np.random.Generator, x0: float, theta: float, sigma: float) -> None:
        self.rng, self.x, self.theta, self.sigma = rng, float(x0), float(theta), float(sigma)

    def step(self, mean: float, dt: float) -> float:
        a = math.exp(-self.theta * dt)
        sd = (
            self.sigma * math.sqrt((1.0 - a * a) / (2.0 * self.theta)) if self.theta > 0 else self.sigma * math.sqrt(dt)
        )
        self.x = mean + a * (self.x - mean) + sd * float(self.rng.standard_normal())
        return self.x


class Driver:
    """Base class: a start pose and a command per step.

    Parameters
    ----------
    testbed : Testbed
    rng : numpy.random.Generator
    config : DriverConfig
    dt : float
        Control period [s].
    robot : RobotSpec
    """

    kind = "base"

    def __init__(
        self, testbed: Testbed, rng: np.random.Generator, config: DriverConfig, dt: float, robot: RobotSpec = V4W
    ) -> None:
        self.testbed = testbed
        self.rng = rng
        self.config = config
        self.dt = float(dt)
        self.robot = robot
        self.omega_max = robot.v_max * math.tan(robot.steer_max) / robot.wheelbase

    # ---------------------------------------------------------------- start poses
    def _tilt_ok(self, x: float, y: float, yaw: float) -> bool:
        """The analytic model's roll and pitch at (x, y, yaw) stay below ``start_tilt_max``."""
        hm = self.testbed.heightmap
        r = self.robot
        c, s = math.cos(yaw), math.sin(yaw)
        pts = [(r.wheelbase / 2 * sx, r.track / 2 * sy) for sx in (1, -1) for sy in (1, -1)]
        z = [float(hm.height_at(x + c * a - s * b, y + s * a + c * b)) for a, b in pts]
        pitch = math.atan2((z[2] + z[3]) / 2 - (z[0] + z[1]) / 2, r.wheelbase)
        roll = math.atan((((z[0] + z[2]) / 2 - (z[1] + z[3]) / 2) / r.track) * math.cos(pitch))
        return max(abs(roll), abs(pitch)) <= self.config.start_tilt_max

    def _inside(self, x: float, y: float, margin: float) -> bool:
        x0, x1, y0, y1 = self.testbed.heightmap.extent
        return x0 + margin <= x <= x1 - margin and y0 + margin <= y <= y1 - margin

    def _random_pose(self) -> tuple[float, float, float]:
        x0, x1, y0, y1 = self.testbed.heightmap.extent
        m = self.config.edge_margin + 0.4
        for _ in range(50):
            x, y = self.rng.uniform(x0 + m, x1 - m), self.rng.uniform(y0 + m, y1 - m)
            yaw = self.rng.uniform(-math.pi, math.pi)
            if self._tilt_ok(x, y, yaw):
                return float(x), float(y), float(yaw)
        sx, sy, syaw = self.testbed.start
        return float(sx), float(sy), float(syaw)

    def start_pose(self) -> tuple[float, float, float]:
        """(x [m], y [m], yaw [rad]) to start the drive from."""
        raise NotImplementedError

    def command(self, state: np.ndarray, t: float) -> tuple[float, float]:
        """(v [m/s], ω [rad/s]) for the robot in ``state`` (x, y, z, roll, pitch, yaw, ...) at time ``t`` [s]."""
        raise NotImplementedError

    # ---------------------------------------------------------------- helpers
    def _edge_turn(self, state: np.ndarray, v: float) -> tuple[float, float] | None:
        """A command (v, ω) back towards the map's middle when the robot heads out of it (else None).

        "Heading out": the point ``edge_lookahead`` ahead in the direction of travel lies
        within ``edge_margin`` of the map's edge, and the middle is more than 45° off that
        direction. The operator then turns at full lock, at most at ``edge_speed``.
        """
        c = self.config
        x, y, yaw = float(state[0]), float(state[1]), float(state[5])
        heading = yaw if v >= 0 else yaw + math.pi  # the direction of travel
        ahead = (x + c.edge_lookahead * math.cos(heading), y + c.edge_lookahead * math.sin(heading))
        if self._inside(ahead[0], ahead[1], c.edge_margin):
            return None
        x0, x1, y0, y1 = self.testbed.heightmap.extent
        err = _wrap(math.atan2(0.5 * (y0 + y1) - y, 0.5 * (x0 + x1) - x) - heading)
        if abs(err) < 0.25 * math.pi:  # already heading inwards
            return None
        v = math.copysign(min(abs(v), c.edge_speed), v)
        return v, math.copysign(self.omega_max, err if v >= 0 else -err)

    def _clip(self, v: float, w: float) -> tuple[float, float]:
        r = self.robot
        return float(np.clip(v, r.v_min, r.v_max)), float(np.clip(w, -self.omega_max, self.omega_max))


class RandomDriver(Driver):
    """Smooth random commands (OU on v and ω) from a random start pose."""

    kind = "random"

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        c = self.config
        if self.rng.random() < c.reverse_share:
            self.v_mean = float(self.rng.uniform(*c.reverse_speed))
        else:
            self.v_mean = float(self.rng.uniform(*c.speed))
        self.w_mean = float(self.rng.normal(0.0, 0.3))
        self._v = _OU(self.rng, 0.0, c.v_theta, c.v_sigma)
        self._w = _OU(self.rng, 0.0, c.omega_theta, c.omega_sigma)

    def start_pose(self) -> tuple[float, float, float]:
        return self._random_pose()

    def command(self, state: np.ndarray, t: float) -> tuple[float, float]:
        v = self._v.step(self.v_mean, self.dt)
        w = self._w.step(self.w_mean, self.dt)
        turn = self._edge_turn(state, v)
        return self._clip(*((v, w) if turn is None else turn))


class HazardDriver(RandomDriver):
    """Aim at a hazard of the testbed, then keep driving with random commands."""

    kind = "hazard"

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        c = self.config
        hazards = list(self.testbed.hazards)
        self.hazard = hazards[int(self.rng.integers(len(hazards)))] if hazards else None
        self.v_mean = float(self.rng.uniform(*c.speed))
        self.aim: tuple[float, float] | None = None
        self.passed = False

    def _aim_and_start(self) -> tuple[tuple[float, float], tuple[float, float, float]] | None:
        hz, rng, c = self.hazard, self.rng, self.config
        assert hz is not None
        for _ in range(40):
            bearing = rng.uniform(-math.pi, math.pi)  # from the hazard to the start
            aim = (hz.x, hz.y)
            if hz.kind == "mound" and rng.random() < 0.5:
                # along a flank: aim beside the top, the approach passes the pile sideways
                side = rng.choice([-1.0, 1.0]) * rng.uniform(0.4, 0.9) * max(hz.size, 0.2)
                aim = (hz.x - math.sin(bearing) * side, hz.y + math.cos(bearing) * side)
            d = rng.uniform(*c.approach_distance)
            x, y = aim[0] + d * math.cos(bearing), aim[1] + d * math.sin(bearing)
            yaw = _wrap(bearing + math.pi + rng.uniform(-0.35, 0.35))
            if self._inside(x, y, c.edge_margin + 0.3) and self._tilt_ok(x, y, yaw):
                return aim, (float(x), float(y), float(yaw))
        return None

    def start_pose(self) -> tuple[float, float, float]:
        if self.hazard is not None:
            found = self._aim_and_start()
            if found is not None:
                self.aim, pose = found
                return pose
        self.aim = None
        return self._random_pose()

    def command(self, state: np.ndarray, t: float) -> tuple[float, float]:
        if self.aim is None or self.passed:
            return super().command(state, t)
        x, y, yaw = float(state[0]), float(state[1]), float(state[5])
        dx, dy = self.aim[0] - x, self.aim[1] - y
        err = _wrap(math.atan2(dy, dx) - yaw)
        if math.hypot(dx, dy) < 0.15 or abs(err) > 0.6 * math.pi:
            self.passed = True  # at or beside the aim point: drive on at random
            return super().command(state, t)
        v = max(self._v.step(self.v_mean, self.dt), 0.1)
        w = self.config.heading_gain * err + 0.3 * self._w.step(0.0, self.dt)
        turn = self._edge_turn(state, v)
        return self._clip(*((v, w) if turn is None else turn))


DRIVERS: dict[str, type[Driver]] = {"random": RandomDriver, "hazard": HazardDriver}
"""Driver kinds by name."""


def make_driver(
    kind: str, testbed: Testbed, rng: np.random.Generator, config: DriverConfig, dt: float, robot: RobotSpec = V4W
) -> Driver:
    """A driver of the kind named (a key of :data:`DRIVERS`)."""
    try:
        cls = DRIVERS[kind]
    except KeyError:
        raise ConfigError(f"unknown driver kind {kind!r}; choose one of {sorted(DRIVERS)}") from None
    return cls(testbed, rng, config, dt, robot)
