"""Safe / unsafe labels of a logged drive: the paper's criteria, with a look-ahead.

Criteria (the T-CBF paper: pitch ≥ p_thresh, roll ≥ r_thresh, immobilized)
----------------------------------------------------------------------------
The thresholds live in a :class:`~safefilter.criteria.SafetyCriteria`, the
config class the simulator's event detection uses too, but with *label*
values set with a margin below the physical limits measured in the sim
(:mod:`safefilter.criteria`):

===================  ==============  =================  ==========================================
criterion            label value     physical (sim)     why the margin
===================  ==============  =================  ==========================================
|roll|               0.52 rad (30°)  0.70 rad (40°)     the chassis rolls on while a wheel is in
                                                        the air and overshoots at speed; 30° is
                                                        RobotiXX's benchmark penalty angle
|pitch|              0.60 rad (34°)  0.785 rad (45°)    on a 40° face the crawler still climbs,
                                                        from 44° it stalls and slides back
tilt                 0.65 rad (37°)  0.87 rad (50°)     ≈ 75 % of the physical value, as above
immobilized          < 0.05 m in     < 0.05 m in 2.0 s  driving at the 0.1 m/s command floor
                     1.5 s at        at |v| ≥ 0.1 m/s   covers 0.15 m in 1.5 s, 3× the threshold;
                     |v| ≥ 0.1 m/s                      the shorter window flags a stall sooner
===================  ==============  =================  ==========================================

(:data:`LABEL_CRITERIA`). An instant meets the immobilized criterion when it
lies inside a stuck window: if the robot is found immobilized at instant m
(the :class:`~safefilter.sim.events.EventDetector` rule: every position since
the reference instant j — the last one at or before ``t_m − stuck_window`` —
within ``stuck_distance`` of position j, every command since j with
``|v| ≥ stuck_speed``), the instants j … m all meet it: the robot was stuck
from j on, not only when the window closed.

Look-ahead
----------
A barrier must warn *before* the event, so an instant k is **unsafe** when a
criterion is met at some instant m ≥ k of the same drive with

    t_m − t_k ≤ lookahead_s        and        s_m − s_k ≤ lookahead_m,

where s is the distance driven (horizontal path length). The time bound
(default 0.8 s = 8 control steps) keeps the warning short-term; the distance
bound (default 0.4 m) keeps it within what the patch of instant k shows: the
patch reaches 0.54 m ahead of the robot's centre, the front wheels sit
0.156 m ahead of it, so an obstacle the front wheels reach within 0.4 m of
driving is in view. (At 2 m/s, 0.8 s is 1.6 m: a pure time look-ahead would
label flat patches unsafe because of a rock beyond their edge — labels the
network could not learn from its input.) ``unsafe_reason`` ORs the
:data:`~safefilter.data.dataset.REASON_FLAGS` of every criterion met inside
the window.

Censoring
---------
A drive that stops (step limit, leaving the map, reaching its goal, the
collection's stop after an event) does not show what would have happened
next. An instant whose look-ahead window runs past the end of the record,
or which could still belong to a stuck window that had not yet lasted
``stuck_window`` when the record ended, is **uncertain** unless it is already
unsafe; :attr:`DriveLabels.certain` marks the others. Collection keeps only
samples (t, t+1) with both instants certain.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from safefilter.criteria import DEFAULT_CRITERIA, SafetyCriteria
from safefilter.data.dataset import REASON_FLAGS
from safefilter.errors import ConfigError, InputError
from safefilter.sim.events import tilt_angle

__all__ = [
    "LABEL_CRITERIA",
    "LabelConfig",
    "DriveLabels",
    "criteria_reasons",
    "label_drive",
]

LABEL_CRITERIA = SafetyCriteria(
    roll_thresh=0.52,
    pitch_thresh=0.60,
    tilt_thresh=0.65,
    stuck_distance=0.05,
    stuck_window=1.5,
    stuck_speed=0.1,
    goal_tolerance=DEFAULT_CRITERIA.goal_tolerance,
)
"""Label thresholds: below the physical limits of :data:`~safefilter.criteria.DEFAULT_CRITERIA` (module docstring)."""

_EPS = 1e-9


@dataclass(frozen=True)
class LabelConfig:
    """How instants are labelled.

    Attributes
    ----------
    criteria : SafetyCriteria
        Thresholds of the unsafe criteria (default :data:`LABEL_CRITERIA`).
    lookahead_s : float
        Time look-ahead [s] (≥ 0): an instant is unsafe when a criterion is met
        within this time after it ...
    lookahead_m : float or None
        ... and within this distance driven [m] (None: no distance bound).
    """

    criteria: SafetyCriteria = LABEL_CRITERIA
    lookahead_s: float = 0.8
    lookahead_m: float | None = 0.4

    def __post_init__(self) -> None:
        if not isinstance(self.criteria, SafetyCriteria):
            raise ConfigError(f"LabelConfig.criteria must be a SafetyCriteria, got {type(self.criteria).__name__}")
        if not (
            isinstance(self.lookahead_s, (int, float)) and math.isfinite(self.lookahead_s) and self.lookahead_s >= 0
        ):
            raise ConfigError(f"LabelConfig.lookahead_s must be a non-negative time [s], got {self.lookahead_s!r}")
        if self.lookahead_m is not None and not (
            isinstance(self.lookahead_m, (int, float)) and math.isfinite(self.lookahead_m) and self.lookahead_m >= 0
        ):
            raise ConfigError(
                f"LabelConfig.lookahead_m must be None or a non-negative distance [m], got {self.lookahead_m!r}"
            )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: the criteria's fields plus ``lookahead_s`` and ``lookahead_m`` (the dataset's ``criteria``)."""
        out: dict[str, Any] = dict(asdict(self.criteria))
        out["lookahead_s"] = float(self.lookahead_s)
        out["lookahead_m"] = None if self.lookahead_m is None else float(self.lookahead_m)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LabelConfig:
        """Inverse of :meth:`to_dict`."""
        if not isinstance(data, dict):
            raise ConfigError(f"a LabelConfig must be a dict, got {type(data).__name__}")
        d = dict(data)
        try:
            lookahead_s = d.pop("lookahead_s")
            lookahead_m = d.pop("lookahead_m")
            criteria = SafetyCriteria(**d)
        except (KeyError, TypeError) as exc:
            raise ConfigError(f"invalid LabelConfig dict {data!r}: {exc}") from exc
        return cls(criteria=criteria, lookahead_s=lookahead_s, lookahead_m=lookahead_m)


@dataclass(frozen=True)
class DriveLabels:
    """Labels of the instants of one drive.

    Attributes
    ----------
    met : ndarray of uint8, shape (T,)
        Reason bits of the criteria met *at* each instant (no look-ahead).
    unsafe : ndarray of bool, shape (T,)
        Unsafe with the look-ahead.
    reason : ndarray of uint8, shape (T,)
        Reason bits of the criteria met in each instant's window; non-zero exactly where ``unsafe``.
    certain : ndarray of bool, shape (T,)
        The label does not depend on what happened after the record ended.
    first_event : int or None
        First instant at which a criterion is met (None: none).
    """

    met: np.ndarray
    unsafe: np.ndarray
    reason: np.ndarray
    certain: np.ndarray
    first_event: int | None


def _check_drive(times, states, commands) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.asarray(times, dtype=np.float64).reshape(-1)
    s = np.asarray(states, dtype=np.float64)
    u = np.asarray(commands, dtype=np.float64)
    T = t.size
    if s.ndim != 2 or s.shape[0] != T or s.shape[1] < 6:
        raise InputError(f"states must have shape ({T}, ≥6) = (x, y, z, roll, pitch, yaw, ...), got {s.shape}")
    if u.ndim != 2 or u.shape != (T, 2):
        raise InputError(f"commands must have shape ({T}, 2) = (v, omega), got {u.shape}")
    if not (np.isfinite(t).all() and np.isfinite(s[:, :6]).all() and np.isfinite(u).all()):
        raise InputError("times, states and commands must be finite")
    if T > 1 and not np.all(np.diff(t) > 0):
        raise InputError("times must increase strictly")
    return t, s, u


def _stuck_runs(t: np.ndarray, xy: np.ndarray, moving_cmd: np.ndarray, distance: float) -> np.ndarray:
    """end[j] = last index m ≥ j such that the instants j … m all have a command ≥ stuck_speed
    and positions within ``distance`` of position j (−1 where instant j itself fails the command test)."""
    T = t.size
    end = np.full(T, -1, dtype=np.int64)
    for j in range(T):
        if not moving_cmd[j]:
            continue
        m = j
        while m + 1 < T and moving_cmd[m + 1]:
            d = xy[m + 1] - xy[j]
            if d[0] * d[0] + d[1] * d[1] >= distance * distance:
                break
            m += 1
        end[j] = m
    return end


def criteria_reasons(
    times, states, commands, criteria: SafetyCriteria = LABEL_CRITERIA
) -> tuple[np.ndarray, np.ndarray]:
    """Reason bits of the criteria met at each instant, and the open stuck runs at the end.

    Parameters
    ----------
    times : array_like, shape (T,)
        Increasing instants [s].
    states : array_like, shape (T, ≥6)
        (x, y, z, roll, pitch, yaw, ...) [m, rad].
    commands : array_like, shape (T, 2)
        Command in effect at each instant (executed over the step that ended there) (v, ω).
    criteria : SafetyCriteria

    Returns
    -------
    met : ndarray of uint8, shape (T,)
        ``pitch``, ``roll``, ``tilt`` bits where the angle criterion holds at the
        instant; ``immobilized`` on every instant of a stuck window (module docstring).
    open_stuck : ndarray of bool, shape (T,)
        Instant j starts a run that reaches the last instant with the robot
        still within ``stuck_distance`` of position j and commanding
        ``|v| ≥ stuck_speed``, but shorter than ``stuck_window``: it might have
        become a stuck window had the record gone on.
    """
    if not isinstance(criteria, SafetyCriteria):
        raise ConfigError(f"criteria must be a SafetyCriteria, got {type(criteria).__name__}")
    t, s, u = _check_drive(times, states, commands)
    T = t.size
    c = criteria
    roll, pitch = s[:, 3], s[:, 4]
    met = np.zeros(T, dtype=np.uint8)
    met[np.abs(pitch) >= c.pitch_thresh] |= REASON_FLAGS["pitch"]
    met[np.abs(roll) >= c.roll_thresh] |= REASON_FLAGS["roll"]
    met[tilt_angle(roll, pitch) >= c.tilt_thresh] |= REASON_FLAGS["tilt"]
    open_stuck = np.zeros(T, dtype=bool)
    if T == 0:
        return met, open_stuck
    moving_cmd = np.abs(u[:, 0]) >= c.stuck_speed
    end = _stuck_runs(t, s[:, :2], moving_cmd, c.stuck_distance)
    stuck = np.zeros(T, dtype=bool)
    for m in range(T):
        # the EventDetector's reference instant: the last j with t_j ≤ t_m − window
        j = int(np.searchsorted(t, t[m] - c.stuck_window + _EPS, side="right")) - 1
        if j < 0 or t[m] - t[j] < c.stuck_window - _EPS:
            continue
        if end[j] >= m:
            stuck[j : m + 1] = True
    for j in range(T):
        if end[j] == T - 1 and t[T - 1] - t[j] < c.stuck_window - _EPS:
            open_stuck[j] = True
    met[stuck] |= REASON_FLAGS["immobilized"]
    return met, open_stuck


def label_drive(times, states, commands, config: LabelConfig | None = None) -> DriveLabels:
    """Label every instant of one drive (criteria, look-ahead, censoring: module docstring).

    Parameters
    ----------
    times, states, commands : array_like
        The drive, as in :func:`criteria_reasons`: instants (T,) [s], states
        (T, ≥6) [m, rad], commands in effect (T, 2) (v [m/s], ω [rad/s]).
    config : LabelConfig, optional

    Returns
    -------
    DriveLabels
    """
    config = LabelConfig() if config is None else config
    if not isinstance(config, LabelConfig):
        raise ConfigError(f"config must be a LabelConfig, got {type(config).__name__}")
    t, s, u = _check_drive(times, states, commands)
    met, open_stuck = criteria_reasons(t, s, u, config.criteria)
    T = t.size
    step = np.hypot(np.diff(s[:, 0]), np.diff(s[:, 1])) if T > 1 else np.zeros(0)
    path = np.concatenate([[0.0], np.cumsum(step)])
    L_t = float(config.lookahead_s)
    L_d = math.inf if config.lookahead_m is None else float(config.lookahead_m)
    reason = np.zeros(T, dtype=np.uint8)
    certain = np.zeros(T, dtype=bool)
    for k in range(T):
        # the window: instants m ≥ k within L_t seconds and L_d metres (t and s increase with m)
        e = k
        while e + 1 < T and t[e + 1] - t[k] <= L_t + _EPS and path[e + 1] - path[k] <= L_d + _EPS:
            e += 1
        r = np.bitwise_or.reduce(met[k : e + 1]) if e >= k else np.uint8(0)
        reason[k] = r
        closed = e + 1 < T or t[T - 1] - t[k] >= L_t - _EPS or path[T - 1] - path[k] >= L_d - _EPS
        # an open stuck run starting inside the window could still have become a stuck window
        maybe_stuck = bool(open_stuck[k : e + 1].any())
        certain[k] = bool(r) or (closed and not maybe_stuck)
    unsafe = reason != 0
    hits = np.flatnonzero(met)
    return DriveLabels(
        met=met,
        unsafe=unsafe,
        reason=reason,
        certain=certain,
        first_event=int(hits[0]) if hits.size else None,
    )
