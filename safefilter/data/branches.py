"""Counterfactual branches: what holding a command from a logged state would have done.

The question a barrier answers
------------------------------
The filter asks T-CBF one question at every step: *is this command safe from
here?* A label that answers it must be a function of what the network sees —
the patch, the robot's state and the command — not of what a logged drive
happened to do next. So from states along the scripted drives the simulator is
**branched**: the full MuJoCo state is saved (:meth:`~safefilter.sim.World.snapshot`),
a command u is *held* from instant t on, and the branch is labelled by the
same criteria and look-ahead as the drives (:func:`~safefilter.data.labels.label_drive`
on the drive's recent history followed by the branch). Then the state is restored
and the next command is tried; the drive itself goes on exactly as it would have
without branches (a restored snapshot reproduces the continuation bit for bit).

Under this definition

    h(o_k, u) ≥ 0   ⇔   holding u from instant k for the look-ahead
                        (0.8 s and 0.4 m of driving; the immobilized window
                        may reach past it) meets no unsafe criterion,

where o_k is the patch of instant k. A branch gives two samples of this
question: instant t (the branch's start, the robot still moving as the drive
left it) and instant t+1 (after one step of u: exactly the pair
``(patch at the pose u leads to, u)`` the filter evaluates as ``h_next(u)``).
The discrete-time condition the filter enforces, ``h_next(u) ≥ (1 − γ) h_now``
with ``h_now = h(o_t, u_{t−1})``, then reads: *choose a command whose
continuation is safe, and do not let that safety margin fall faster than γ
per step.* Stopping is in every state's branch set, so the network sees, at
every branched state, whether standing still is safe there.

Commands per state (:data:`BRANCH_KINDS`)
-----------------------------------------
``"stop"`` (0, 0); ``"drive"`` — the command the drive took at t; ``"reverse"``
— a slow reverse (v drawn in :attr:`BranchConfig.reverse_speed`, ω small);
``"random"`` — :attr:`BranchConfig.n_random` commands uniform over the box
(:attr:`BranchConfig.v_range` × :attr:`BranchConfig.omega_range`).

Branch length
-------------
A branch runs until the labels of t and t+1 are *certain*
(:attr:`~safefilter.data.labels.DriveLabels.certain`: the look-ahead window
has closed and no stuck run is still open) or at most
:attr:`BranchConfig.max_steps` control steps; it also stops when the robot
leaves the map or the physics fails (labels left open are censored, and the
collection drops such samples).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from safefilter.data.labels import LabelConfig, label_drive
from safefilter.errors import ConfigError, SimulationError
from safefilter.sim.events import tilt_angle

__all__ = ["BRANCH_KINDS", "BranchConfig", "BranchOutcome", "branch_commands", "run_branch"]

BRANCH_KINDS: tuple[str, ...] = ("stop", "drive", "reverse", "random")
"""Kinds of branch command; a log stores the index into this tuple."""


def _pair(value: Any, name: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"BranchConfig.{name} must be two numbers (low, high), got {value!r}") from exc
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise ConfigError(f"BranchConfig.{name} must be finite with low ≤ high, got {value!r}")
    return lo, hi


@dataclass(frozen=True)
class BranchConfig:
    """Where drives are branched and which commands are held.

    Attributes
    ----------
    every : int
        Branch at every ``every``-th control instant of a drive ...
    first : int
        ... from this instant on (≥ 0).
    n_random : int
        Commands drawn uniformly over the box per branched state (≥ 0).
    v_range, omega_range : (float, float)
        The box of the random commands [m/s], [rad/s].
    reverse_speed : (float, float)
        Range of the reverse command's v [m/s] (negative).
    reverse_omega : float
        The reverse command's |ω| is drawn below this [rad/s].
    max_steps : int
        Longest branch [control steps] while a label is still open.
    """

    every: int = 4
    first: int = 1
    n_random: int = 3
    v_range: tuple[float, float] = (-0.8, 1.2)
    omega_range: tuple[float, float] = (-1.5, 1.5)
    reverse_speed: tuple[float, float] = (-0.6, -0.2)
    reverse_omega: float = 0.5
    max_steps: int = 25

    def __post_init__(self) -> None:
        for name, low in (("every", 1), ("first", 0), ("n_random", 0), ("max_steps", 2)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise ConfigError(f"BranchConfig.{name} must be an integer ≥ {low}, got {v!r}")
        for name in ("v_range", "omega_range", "reverse_speed"):
            object.__setattr__(self, name, _pair(getattr(self, name), name))
        if self.reverse_speed[1] >= 0:
            raise ConfigError(f"BranchConfig.reverse_speed must be negative, got {self.reverse_speed!r}")
        if not (math.isfinite(self.reverse_omega) and self.reverse_omega >= 0):
            raise ConfigError(f"BranchConfig.reverse_omega must be ≥ 0 [rad/s], got {self.reverse_omega!r}")

    @property
    def commands_per_state(self) -> int:
        """Branches per branched state."""
        return 3 + self.n_random

    def branched(self, step: int) -> bool:
        """Whether instant ``step`` of a drive is branched."""
        return step >= self.first and (step - self.first) % self.every == 0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: Any) -> BranchConfig:
        """Inverse of :meth:`to_dict`; unknown keys are a :class:`ConfigError`."""
        if not isinstance(data, dict):
            raise ConfigError(f"a BranchConfig must be a JSON object, got {type(data).__name__}")
        known = set(cls.__dataclass_fields__)
        extra = sorted(set(data) - known)
        if extra:
            raise ConfigError(f"unknown BranchConfig fields: {extra}")
        values: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
        return cls(**values)


def branch_commands(rng: np.random.Generator, u_drive, config: BranchConfig) -> tuple[np.ndarray, np.ndarray]:
    """The commands held from one branched state, and their kinds.

    Parameters
    ----------
    rng : numpy.random.Generator
    u_drive : (float, float)
        The command the drive took at this instant (v [m/s], ω [rad/s]).
    config : BranchConfig

    Returns
    -------
    commands : ndarray, shape (B, 2)
        Rows (v [m/s], ω [rad/s]): stop, the drive's command, a reverse, then the random ones.
    kinds : ndarray of int8, shape (B,)
        Index into :data:`BRANCH_KINDS` per row.
    """
    v_rev = rng.uniform(*config.reverse_speed)
    w_rev = rng.uniform(-config.reverse_omega, config.reverse_omega)
    rows = [(0.0, 0.0), (float(u_drive[0]), float(u_drive[1])), (v_rev, w_rev)]
    kinds = [0, 1, 2]
    for _ in range(config.n_random):
        rows.append((rng.uniform(*config.v_range), rng.uniform(*config.omega_range)))
        kinds.append(3)
    return np.array(rows, dtype=np.float64), np.array(kinds, dtype=np.int8)


@dataclass(frozen=True)
class BranchOutcome:
    """What one held command did.

    Attributes
    ----------
    state_next : ndarray, shape (12,)
        The robot's state one control step into the branch (NaN when the first step failed).
    unsafe, certain : (bool, bool)
        Labels of instants t and t+1, and whether each is certain.
    reason : (int, int)
        Reason bits (:data:`~safefilter.data.dataset.REASON_FLAGS`) of t and t+1.
    steps : int
        Control steps simulated.
    end : str
        ``"certain"``, ``"max_steps"``, ``"off_map"`` or ``"sim_error"``.
    """

    state_next: np.ndarray
    unsafe: tuple[bool, bool]
    certain: tuple[bool, bool]
    reason: tuple[int, int]
    steps: int
    end: str


_SLACK = 1e-6


def _may_close(t_list: list, s_list: list, path: float, elapsed: float, labels: LabelConfig) -> bool:
    """A necessary condition for the labels of t and t+1 to have become certain at the latest instant.

    Labelling costs milliseconds, a control step of physics about ten; this cheap test skips
    the labelling where it cannot close anything, so a branch ends at exactly the instant it
    would end if every instant were labelled: instant t's window has closed in time or
    distance (from then on every instant is labelled), or an angle criterion is met now, or
    the robot has stayed within the stuck distance over the stuck window (a stuck window may
    end now).
    """
    c = labels.criteria
    lookahead_m = math.inf if labels.lookahead_m is None else labels.lookahead_m
    if elapsed >= labels.lookahead_s - _SLACK or path >= lookahead_m - _SLACK:
        return True
    roll, pitch = float(s_list[-1][3]), float(s_list[-1][4])
    if abs(roll) >= c.roll_thresh - _SLACK or abs(pitch) >= c.pitch_thresh - _SLACK:
        return True
    if float(tilt_angle(roll, pitch)) >= c.tilt_thresh - _SLACK:
        return True
    t_now = t_list[-1]
    j = int(np.searchsorted(np.asarray(t_list), t_now - c.stuck_window + _SLACK, side="right")) - 1
    if j >= 0:
        d = math.hypot(float(s_list[-1][0]) - float(s_list[j][0]), float(s_list[-1][1]) - float(s_list[j][1]))
        if d < c.stuck_distance + _SLACK:
            return True
    return False


def run_branch(
    env: Any,
    times: np.ndarray,
    states: np.ndarray,
    commands: np.ndarray,
    u,
    *,
    labels: LabelConfig,
    config: BranchConfig,
) -> BranchOutcome:
    """Hold ``u`` from the world's current state and label instants t and t+1.

    The world is left wherever the branch ended: the caller restores its snapshot.

    Parameters
    ----------
    env : TerrainEnv
        Its world is stepped directly (the environment's own clock, events and map are untouched).
    times, states, commands : ndarray
        The drive's record up to and including instant t (times (H,) [s], states (H, ≥6),
        commands in effect (H, 2)); a few seconds of history are enough (the stuck window
        plus the look-ahead).
    u : (float, float)
        The held command (clipped to the environment's action box like :meth:`TerrainEnv.step`).
    labels : LabelConfig
    config : BranchConfig
    """
    world = env.world
    a = np.clip(np.asarray(u, dtype=np.float64), env.action_space.low, env.action_space.high)
    dt = 1.0 / env.control_rate
    extent = env.heightmap.extent
    H = times.shape[0]
    t_list = list(times)
    s_list = [row[:6] for row in states]
    u_list = list(commands)
    state_next = np.full(12, np.nan)
    end = "max_steps"
    lab = None
    steps = 0
    path = 0.0  # driven since t [m]
    for k in range(config.max_steps):
        world.set_command(a[0], a[1])
        try:
            world.step(env.n_substeps)
        except SimulationError:
            end = "sim_error"
            break
        vec = world.state().as_vector()
        steps = k + 1
        if k == 0:
            state_next = vec.copy()
        t_list.append(float(times[-1]) + steps * dt)
        s_list.append(vec[:6])
        u_list.append(a)
        x, y = float(vec[0]), float(vec[1])
        if not (extent[0] <= x <= extent[1] and extent[2] <= y <= extent[3]):
            end = "off_map"
            break
        path += math.hypot(x - float(s_list[-2][0]), y - float(s_list[-2][1]))
        if steps >= 2 and _may_close(t_list, s_list, path, steps * dt, labels):
            lab = label_drive(np.array(t_list), np.array(s_list), np.array(u_list), labels)
            if lab.certain[H - 1] and lab.certain[H]:
                end = "certain"
                break
    if steps == 0:
        return BranchOutcome(state_next, (False, False), (False, False), (0, 0), 0, end)
    if lab is None or end != "certain":
        lab = label_drive(np.array(t_list), np.array(s_list), np.array(u_list), labels)
    return BranchOutcome(
        state_next=state_next,
        unsafe=(bool(lab.unsafe[H - 1]), bool(lab.unsafe[H])),
        certain=(bool(lab.certain[H - 1]), bool(lab.certain[H])),
        reason=(int(lab.reason[H - 1]), int(lab.reason[H])),
        steps=steps,
        end=end,
    )
