"""Event detection on a stream of robot states: rollover, immobilized, off the map, goal.

Pure NumPy (no MuJoCo): the data-labelling code reuses it on logged drives.

States are arrays whose first six entries are (x, y, z, roll, pitch, yaw) [m, rad]
(the layout of :meth:`safefilter.sim.world.RobotState.as_vector`); commands are
(v [m/s], ω [rad/s]).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from safefilter.criteria import DEFAULT_CRITERIA, SafetyCriteria
from safefilter.errors import ConfigError, InputError

__all__ = ["EVENTS", "TERMINAL_EVENTS", "EventDetector", "EventRecord", "tilt_angle", "first_event"]

#: Every value ``info["event"]`` can take besides ``None``.
EVENTS: tuple[str, ...] = ("goal", "rollover", "immobilized", "off_map", "timeout")
#: Events that terminate an episode (``"timeout"`` truncates it instead).
TERMINAL_EVENTS: tuple[str, ...] = ("goal", "rollover", "immobilized", "off_map")


def tilt_angle(roll, pitch) -> np.ndarray:
    """Angle between the body z axis and world up [rad]: acos(cos(roll)·cos(pitch)).

    Same as :func:`safefilter.dynamics.frames.tilt_from_rpy` for NumPy input, repeated here
    so that this module needs NumPy only.
    """
    c = np.cos(np.asarray(roll, dtype=np.float64)) * np.cos(np.asarray(pitch, dtype=np.float64))
    return np.arccos(np.clip(c, -1.0, 1.0))


@dataclass(frozen=True)
class EventRecord:
    """An event found in a logged sequence: its name, the sample index and time [s]."""

    event: str
    index: int
    time: float


class EventDetector:
    """Detects the first unsafe (or goal) event in a stream of states.

    Parameters
    ----------
    criteria : SafetyCriteria
        Thresholds.
    bounds : (x_min, x_max, y_min, y_max) or None
        The map's extent [m]; the robot is ``"off_map"`` once its (x, y) leaves it
        (shrunk by ``off_map_margin``). ``None`` disables the check.
    goal : (x, y) or None
        ``"goal"`` once the robot is within ``criteria.goal_tolerance`` of it. ``None`` disables it.
    off_map_margin : float
        [m], ≥ 0.

    Notes
    -----
    Checked in this order, the first that holds is returned: ``"rollover"``
    (|roll| ≥ roll_thresh, |pitch| ≥ pitch_thresh, or tilt ≥ tilt_thresh),
    ``"immobilized"`` (see :class:`SafetyCriteria`; needs at least ``stuck_window``
    of history, all commands in it with |v| ≥ stuck_speed, and every position in it
    within stuck_distance of the oldest), ``"off_map"``, ``"goal"``. A failure that
    coincides with reaching the goal is reported as the failure.
    """

    def __init__(
        self,
        criteria: SafetyCriteria = DEFAULT_CRITERIA,
        *,
        bounds: Sequence[float] | None = None,
        goal: Sequence[float] | np.ndarray | None = None,
        off_map_margin: float = 0.0,
    ):
        if not isinstance(criteria, SafetyCriteria):
            raise ConfigError(f"criteria must be a SafetyCriteria, got {type(criteria).__name__}")
        self.criteria = criteria
        self.bounds = None if bounds is None else self._vector(bounds, 4, "bounds")
        if self.bounds is not None and (self.bounds[0] >= self.bounds[1] or self.bounds[2] >= self.bounds[3]):
            raise ConfigError(f"bounds must be (x_min, x_max, y_min, y_max) with min < max, got {bounds!r}")
        self.goal = None if goal is None else self._vector(goal, 2, "goal")
        if not np.isfinite(off_map_margin) or off_map_margin < 0:
            raise ConfigError(f"off_map_margin must be a non-negative distance [m], got {off_map_margin!r}")
        self.off_map_margin = float(off_map_margin)
        self._history: deque[tuple[float, float, float, bool]] = deque()
        self._last_t = -np.inf

    @staticmethod
    def _vector(value, n: int, name: str) -> np.ndarray:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
        if arr.shape != (n,) or not np.all(np.isfinite(arr)):
            raise ConfigError(f"{name} must be {n} finite numbers, got {value!r}")
        return arr

    def reset(self) -> None:
        """Forget the history (start of a new episode)."""
        self._history.clear()
        self._last_t = -np.inf

    # ------------------------------------------------------------------ checks
    def is_rolled_over(self, roll: float, pitch: float) -> bool:
        """Whether (roll, pitch) [rad] is beyond a rollover threshold."""
        c = self.criteria
        return bool(
            abs(roll) >= c.roll_thresh or abs(pitch) >= c.pitch_thresh or tilt_angle(roll, pitch) >= c.tilt_thresh
        )

    def is_off_map(self, x: float, y: float) -> bool:
        """Whether (x, y) lies outside the bounds (less the margin); ``False`` without bounds."""
        if self.bounds is None:
            return False
        m = self.off_map_margin
        x0, x1, y0, y1 = self.bounds
        return not (x0 + m <= x <= x1 - m and y0 + m <= y <= y1 - m)

    def _immobilized(self, t: float) -> bool:
        c = self.criteria
        h = self._history
        t0, x0, y0, _ = h[0]
        if t - t0 < c.stuck_window - 1e-9:
            return False
        arr = np.asarray(h, dtype=np.float64)
        if not np.all(arr[:, 3] > 0.5):
            return False
        d2 = (arr[:, 1] - x0) ** 2 + (arr[:, 2] - y0) ** 2
        return bool(np.all(d2 < c.stuck_distance**2))

    def update(self, t: float, state, command) -> str | None:
        """Add the sample at time ``t`` [s] and return the event it triggers, or ``None``.

        Parameters
        ----------
        t : float
            Time [s], strictly increasing between calls (until :meth:`reset`).
        state : array_like, at least (x, y, z, roll, pitch, yaw)
        command : array_like, (v, ω)
            The command being executed at ``t``.
        """
        t = float(t)
        s = np.asarray(state, dtype=np.float64).reshape(-1)
        u = np.asarray(command, dtype=np.float64).reshape(-1)
        if s.size < 6 or not np.all(np.isfinite(s[:6])):
            raise InputError(f"state must start with 6 finite numbers (x, y, z, roll, pitch, yaw), got {state!r}")
        if u.size < 1 or not np.all(np.isfinite(u)):
            raise InputError(f"command must be finite (v, ω), got {command!r}")
        if not np.isfinite(t) or t <= self._last_t:
            raise InputError(f"time must increase between updates: got {t!r} after {self._last_t!r}")
        self._last_t = t
        x, y, roll, pitch = s[0], s[1], s[3], s[4]
        c = self.criteria
        h = self._history
        h.append((t, x, y, abs(u[0]) >= c.stuck_speed))
        # keep exactly one sample at or before t − window (the reference position)
        while len(h) >= 2 and h[1][0] <= t - c.stuck_window + 1e-9:
            h.popleft()

        if self.is_rolled_over(roll, pitch):
            return "rollover"
        if self._immobilized(t):
            return "immobilized"
        if self.is_off_map(x, y):
            return "off_map"
        if self.goal is not None and np.hypot(x - self.goal[0], y - self.goal[1]) <= c.goal_tolerance:
            return "goal"
        return None


def first_event(
    times,
    states,
    commands,
    criteria: SafetyCriteria = DEFAULT_CRITERIA,
    *,
    bounds: Sequence[float] | None = None,
    goal: Sequence[float] | None = None,
    off_map_margin: float = 0.0,
) -> EventRecord | None:
    """The first event in a logged drive, or ``None``.

    Parameters
    ----------
    times : array_like, shape (T,)
        Increasing sample times [s].
    states : array_like, shape (T, ≥6)
        (x, y, z, roll, pitch, yaw, ...) per sample.
    commands : array_like, shape (T, 2)
        (v, ω) executed at each sample.
    criteria, bounds, goal, off_map_margin
        As for :class:`EventDetector`.
    """
    times = np.asarray(times, dtype=np.float64).reshape(-1)
    states = np.asarray(states, dtype=np.float64)
    commands = np.asarray(commands, dtype=np.float64)
    if states.ndim != 2 or states.shape[0] != times.size or commands.ndim != 2 or commands.shape[0] != times.size:
        raise InputError(
            f"times (T,), states (T, ≥6) and commands (T, 2) must agree: got {times.shape}, {states.shape}, "
            f"{commands.shape}"
        )
    det = EventDetector(criteria, bounds=bounds, goal=goal, off_map_margin=off_map_margin)
    for k in range(times.size):
        ev = det.update(times[k], states[k], commands[k])
        if ev is not None:
            return EventRecord(ev, k, float(times[k]))
    return None
