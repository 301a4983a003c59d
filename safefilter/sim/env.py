"""``TerrainEnv``: a gymnasium environment of the crawler on rocky terrain.

Spaces
------
* Action: ``Box([v_min, ω_min], [v_max, ω_max])`` float32, (v [m/s], ω [rad/s]);
  actions outside it are clipped. Defaults: the V4W's speed range and
  ``±v_max · tan(steer_max) / wheelbase`` (the yaw rate full lock gives at top speed).
* Observation ``Dict``:

  - ``"state"``: float32 (12,) = (x, y, z, roll, pitch, yaw, vx, vy, vz, wx, wy, wz),
    position of the chassis origin [m] (midway between the axles, at wheel-centre
    height), ZYX angles [rad] (positive pitch = nose down), body-frame linear [m/s]
    and angular [rad/s] velocities (see :data:`~safefilter.sim.world.STATE_FIELDS`);
  - ``"goal"``: float32 (2,) goal (x, y) [m];
  - ``"elevation"``: float32 (n, n) local elevation map [m], 0 where unknown;
  - ``"known"``: uint8 (n, n), 1 where the camera has seen the cell;
  - ``"map_origin"``: float32 (2,) world (x, y) of cell [0, 0] [m].

  See :mod:`safefilter.sim.localmap` for the camera and memory model and
  :func:`~safefilter.sim.localmap.local_heightmap` to get a HeightMap (NaN = unknown).

Reward (per control step, weights in :class:`RewardWeights`)
------------------------------------------------------------
``progress · (d_before − d_after) − tilt · (|roll| + |pitch|) · Δt − time · Δt``
with ``d`` the horizontal distance to the goal, plus ``goal_bonus`` on ``"goal"``
and ``− failure_penalty`` on ``"rollover"``, ``"immobilized"`` and ``"off_map"``.

Episode end
-----------
``info["event"]`` is ``None`` while the episode runs, else one of
``"goal"``, ``"rollover"``, ``"immobilized"``, ``"off_map"`` (``terminated``)
or ``"timeout"`` (``truncated``, after ``timeout`` seconds of simulated time).
Events are checked once per control step (:class:`~safefilter.sim.events.EventDetector`
with :class:`~safefilter.criteria.SafetyCriteria`). The hfield extends
``border`` beyond the map, farther than the robot reaches in one control step
at top speed, so the episode ends with ``"off_map"`` before it can fall off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from safefilter.criteria import DEFAULT_CRITERIA, SafetyCriteria
from safefilter.errors import ConfigError, InputError, SimulationError, TerrainError
from safefilter.sim._deps import require
from safefilter.sim.events import TERMINAL_EVENTS, EventDetector
from safefilter.sim.localmap import LocalMapConfig, LocalMapper
from safefilter.sim.model import CrawlerParams
from safefilter.sim.world import World
from safefilter.terrain.heightmap import HeightMap

if TYPE_CHECKING:
    import gymnasium as gym
else:
    gym = require("gymnasium")
spaces = gym.spaces

__all__ = ["RewardWeights", "TerrainEnv"]

_OPTION_KEYS = frozenset({"heightmap", "start", "goal"})


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward terms (see the module docstring).

    Attributes
    ----------
    progress : float
        Per metre of progress towards the goal [1/m].
    tilt : float
        Per radian-second of |roll| + |pitch| [1/(rad·s)].
    time : float
        Per second [1/s].
    goal_bonus, failure_penalty : float
        Added / subtracted once at the end of the episode.
    """

    progress: float = 1.0
    tilt: float = 0.1
    time: float = 0.0
    goal_bonus: float = 10.0
    failure_penalty: float = 10.0


def _pose(value, n: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise InputError(f"{name} must be {n} finite numbers, got {value!r}")
    return arr


class TerrainEnv(gym.Env):
    """The crawler on a heightfield; one episode = one drive from a start pose to a goal.

    Parameters
    ----------
    difficulty : str
        Terrain kind for :func:`safefilter.terrain.generate` (the rock difficulties ``"low"``,
        ``"medium"``, ``"high"`` or a natural family ``"hills"``, ``"side_slope"``, ``"ridges"``),
        used when no height map is given.
    heightmap : HeightMap, optional
        A fixed terrain for every episode (``reset`` options still override it). With it,
        ``start`` defaults to 0.4 m inside the map's low-x edge facing +x, mid-y, and
        ``goal`` to 0.4 m inside the high-x edge.
    start : (x, y, yaw), optional
    goal : (x, y), optional
    control_rate : float
        Steps per second [Hz]; the control period must be a whole number of physics steps.
    timeout : float
        Episode length limit [s] of simulated time.
    criteria : SafetyCriteria
    params : CrawlerParams
    local_map : LocalMapConfig
    reward : RewardWeights
    v_range, omega_range : (float, float), optional
        Action bounds [m/s], [rad/s].
    settle_time : float
        Seconds of physics at reset for the robot to come to rest (not counted in the clock).
    border : float, optional
        Width of the hfield's padding around the map [m]; default
        ``max(0.75, v_max / control_rate + 0.4)``. It must exceed the distance driven in one
        control step at top speed plus half the robot's length, so that ``"off_map"`` ends
        the episode while the robot is still on the padded ground.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        difficulty: str = "medium",
        *,
        heightmap: HeightMap | None = None,
        start=None,
        goal=None,
        control_rate: float = 10.0,
        timeout: float = 60.0,
        criteria: SafetyCriteria = DEFAULT_CRITERIA,
        params: CrawlerParams = CrawlerParams(),
        local_map: LocalMapConfig = LocalMapConfig(),
        reward: RewardWeights = RewardWeights(),
        v_range: tuple[float, float] | None = None,
        omega_range: tuple[float, float] | None = None,
        settle_time: float = 0.3,
        border: float | None = None,
    ):
        super().__init__()
        if heightmap is not None and not isinstance(heightmap, HeightMap):
            raise ConfigError(f"heightmap must be a HeightMap, got {type(heightmap).__name__}")
        if not isinstance(criteria, SafetyCriteria):
            raise ConfigError(f"criteria must be SafetyCriteria, got {type(criteria).__name__}")
        if not isinstance(local_map, LocalMapConfig):
            raise ConfigError(f"local_map must be LocalMapConfig, got {type(local_map).__name__}")
        if not isinstance(reward, RewardWeights):
            raise ConfigError(f"reward must be RewardWeights, got {type(reward).__name__}")
        if not (math.isfinite(control_rate) and control_rate > 0):
            raise ConfigError(f"control_rate must be a positive frequency [Hz], got {control_rate!r}")
        n_sub = 1.0 / (control_rate * params.timestep)
        if abs(n_sub - round(n_sub)) > 1e-6 or round(n_sub) < 1:
            raise ConfigError(
                f"the control period 1/{control_rate:g} s must be a whole number of physics steps of "
                f"{params.timestep:g} s"
            )
        if not (math.isfinite(timeout) and timeout > 0):
            raise ConfigError(f"timeout must be a positive time [s], got {timeout!r}")
        robot = params.robot
        if v_range is None:
            v_range = (robot.v_min, robot.v_max)
        if omega_range is None:
            w = robot.v_max * math.tan(robot.steer_max) / robot.wheelbase
            omega_range = (-w, w)
        lo = np.array([v_range[0], omega_range[0]], dtype=np.float32)
        hi = np.array([v_range[1], omega_range[1]], dtype=np.float32)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
            raise ConfigError(f"action bounds need min < max: v {v_range!r}, omega {omega_range!r}")

        self.difficulty = difficulty
        self.control_rate = float(control_rate)
        self.n_substeps = int(round(n_sub))
        self.timeout = float(timeout)
        self.criteria = criteria
        self.params = params
        self.local_map_config = local_map
        self.reward_weights = reward
        self.settle_time = float(settle_time)
        reach = float(max(abs(hi[0]), abs(lo[0]))) / self.control_rate + 0.5 * robot.length
        if border is None:
            border = max(0.75, reach + 0.15)
        if not (math.isfinite(border) and border > reach):
            raise ConfigError(
                f"border {border!r} m is too narrow: at top speed the robot reaches {reach:.2f} m beyond the map "
                "(a control step plus half its length) before off_map is detected"
            )
        self.border = float(border)
        self._fixed_heightmap = heightmap
        self._fixed_start = None if start is None else _pose(start, 3, "start")
        self._fixed_goal = None if goal is None else _pose(goal, 2, "goal")

        n = local_map.n_cells
        inf = np.float32(np.inf)
        self.action_space = spaces.Box(lo, hi, dtype=np.float32)
        self.observation_space = spaces.Dict(
            {
                "state": spaces.Box(-inf, inf, shape=(12,), dtype=np.float32),
                "goal": spaces.Box(-inf, inf, shape=(2,), dtype=np.float32),
                "elevation": spaces.Box(-inf, inf, shape=(n, n), dtype=np.float32),
                "known": spaces.Box(0, 1, shape=(n, n), dtype=np.uint8),
                "map_origin": spaces.Box(-inf, inf, shape=(2,), dtype=np.float32),
            }
        )
        self._world: World | None = None
        self._episode_over = True

    # ------------------------------------------------------------------ accessors
    @property
    def world(self) -> World:
        """The physics world (exists after the first reset)."""
        if self._world is None:
            raise SimulationError("the environment has no world yet: call reset() first")
        return self._world

    @property
    def heightmap(self) -> HeightMap:
        """The current episode's terrain."""
        return self.world.heightmap

    @property
    def goal(self) -> np.ndarray:
        """The current goal (x, y) [m]."""
        return self._goal.copy()

    @property
    def mapper(self) -> LocalMapper:
        """The current episode's local-map builder."""
        return self._mapper

    # ------------------------------------------------------------------ episode
    def _scenario(self, options: dict) -> tuple[HeightMap, np.ndarray, np.ndarray]:
        unknown = set(options) - _OPTION_KEYS
        if unknown:
            raise InputError(f"unknown reset options {sorted(unknown)}; allowed: {sorted(_OPTION_KEYS)}")
        hm = options.get("heightmap", self._fixed_heightmap)
        start = options.get("start", self._fixed_start)
        goal = options.get("goal", self._fixed_goal)
        if hm is None:
            try:
                from safefilter.terrain import generate
            except ImportError as exc:
                raise SimulationError(
                    "no height map given and safefilter.terrain.generate is not available; pass "
                    "heightmap= to TerrainEnv or reset(options={'heightmap': ...})"
                ) from exc
            testbed = generate(self.difficulty, seed=int(self.np_random.integers(2**31 - 1)))
            hm = testbed.heightmap
            start = testbed.start if start is None else start
            goal = testbed.goal if goal is None else goal
        if not isinstance(hm, HeightMap):
            raise InputError(f"options['heightmap'] must be a HeightMap, got {type(hm).__name__}")
        x0, x1, y0, y1 = hm.extent
        if start is None:
            start = (x0 + 0.4, 0.5 * (y0 + y1), 0.0)
        if goal is None:
            goal = (x1 - 0.4, 0.5 * (y0 + y1))
        start = _pose(start, 3, "start")
        goal = _pose(goal, 2, "goal")
        if not bool(hm.contains(start[0], start[1])) or not bool(hm.contains(goal[0], goal[1])):
            raise TerrainError(f"start {start[:2]} and goal {goal} must lie on the map {hm.extent}")
        return hm, start, goal

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode.

        Parameters
        ----------
        seed : int, optional
            Seeds ``self.np_random``, which draws the generated testbed's seed.
        options : dict, optional
            ``"heightmap"`` (HeightMap), ``"start"`` (x, y, yaw), ``"goal"`` (x, y); each
            overrides the constructor's. Without any height map a testbed is generated with
            :func:`safefilter.terrain.generate` (its start and goal unless given).

        Returns
        -------
        observation : dict
        info : dict
            ``event`` (None), ``time`` [s], ``state`` (float64 true state), ``command``,
            ``distance_to_goal`` [m], ``map_origin`` (float64 (x, y) of the local map's cell [0, 0]).
        """
        super().reset(seed=seed)
        hm, start, goal = self._scenario(dict(options or {}))
        if self._world is None:
            self._world = World(hm, params=self.params, border=self.border)
        else:
            self._world.set_terrain(hm)
        state = self._world.reset(start, settle=self.settle_time)
        self._goal = goal
        self._mapper = LocalMapper(self.local_map_config, hm)
        self._detector = EventDetector(self.criteria, bounds=hm.extent, goal=goal)
        vec = state.as_vector()
        self._detector.update(0.0, vec, (0.0, 0.0))
        self._distance = float(np.hypot(vec[0] - goal[0], vec[1] - goal[1]))
        self._episode_over = False
        self._look(vec)
        return self._observation(vec), self._info(vec, None, np.zeros(2))

    def step(self, action):
        """Apply ``action`` = (v [m/s], ω [rad/s]) (clipped to the action box) for one control period.

        Returns ``(observation, reward, terminated, truncated, info)``; ``info["event"]``
        names what ended the episode. Raises :class:`SimulationError` if MuJoCo goes unstable
        or the episode is over (call :meth:`reset`), :class:`InputError` on a malformed action.
        """
        if self._episode_over:
            raise SimulationError("the episode is over (or was never started): call reset()")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (2,) or not np.all(np.isfinite(a)):
            raise InputError(f"action must be two finite numbers (v [m/s], omega [rad/s]), got {action!r}")
        a = np.clip(a, self.action_space.low, self.action_space.high)
        world = self.world
        world.set_command(a[0], a[1])
        world.step(self.n_substeps)
        vec = world.state().as_vector()
        t = world.time
        event = self._detector.update(t, vec, a)
        if event is None and t >= self.timeout - 1e-9:
            event = "timeout"
        terminated = event in TERMINAL_EVENTS
        truncated = event == "timeout"
        self._episode_over = terminated or truncated

        w = self.reward_weights
        dt = 1.0 / self.control_rate
        d = float(np.hypot(vec[0] - self._goal[0], vec[1] - self._goal[1]))
        reward = w.progress * (self._distance - d) - w.tilt * (abs(vec[3]) + abs(vec[4])) * dt - w.time * dt
        if event == "goal":
            reward += w.goal_bonus
        elif terminated:
            reward -= w.failure_penalty
        self._distance = d
        self._look(vec)
        return self._observation(vec), float(reward), bool(terminated), bool(truncated), self._info(vec, event, a)

    # ------------------------------------------------------------------ helpers
    def camera_position(self, state_vector: np.ndarray) -> np.ndarray:
        """World position of the depth camera [m] for the robot's current pose ``state_vector``."""
        c = self.local_map_config
        R = self.world.rotation()
        offset = np.array([c.camera_forward, 0.0, c.camera_height - self.params.robot.wheel_radius])
        return np.asarray(state_vector[:3]) + R @ offset

    def _look(self, vec: np.ndarray) -> None:
        self._mapper.observe(self.camera_position(vec), yaw=float(vec[5]), pitch=float(vec[4]))

    def _observation(self, vec: np.ndarray) -> dict[str, np.ndarray]:
        elev, known, origin = self._mapper.window(float(vec[0]), float(vec[1]))
        return {
            "state": vec.astype(np.float32),
            "goal": self._goal.astype(np.float32),
            "elevation": elev,
            "known": known,
            "map_origin": origin.astype(np.float32),
        }

    def _info(self, vec: np.ndarray, event: str | None, action: np.ndarray) -> dict[str, Any]:
        return {
            "event": event,
            "time": self.world.time,
            "state": vec.copy(),
            "command": np.array(action, dtype=np.float64),
            "distance_to_goal": self._distance,
            "map_origin": self._mapper.window_origin(float(vec[0]), float(vec[1])),
        }
