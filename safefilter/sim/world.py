"""``World``: the MuJoCo model and data of the crawler on a heightfield.

One compiled model per heightfield layout (map shape, resolution, elevation
span). A new terrain of the same shape is written into ``model.hfield_data``
in place (no recompilation); a map of another shape or resolution, or with
more relief than the layout can express, makes the world rebuild its model
(logged at INFO level, and :meth:`World.set_terrain` returns ``True``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from safefilter.dynamics.frames import rotation_matrix_from_rpy, rpy_from_quaternion
from safefilter.errors import ConfigError, InputError, SimulationError, TerrainError
from safefilter.sim._deps import require
from safefilter.sim.ackermann import AckermannTargets, ackermann_targets
from safefilter.sim.model import (
    WHEEL_NAMES,
    CrawlerParams,
    HFieldLayout,
    build_mjcf,
    hfield_data_from_heights,
    hfield_layout_for,
)
from safefilter.terrain.heightmap import HeightMap

if TYPE_CHECKING:
    import mujoco
else:
    mujoco = require("mujoco")

__all__ = ["RobotState", "World", "STATE_FIELDS"]

logger = logging.getLogger(__name__)

#: Names of the entries of :meth:`RobotState.as_vector`.
STATE_FIELDS: tuple[str, ...] = ("x", "y", "z", "roll", "pitch", "yaw", "vx", "vy", "vz", "wx", "wy", "wz")


@dataclass(frozen=True)
class RobotState:
    """The crawler's true state.

    Attributes
    ----------
    time : float
        Simulation time [s].
    position : ndarray, shape (3,)
        Chassis frame origin in the world (midway between the axles, at wheel-centre height) [m].
    rpy : ndarray, shape (3,)
        Roll, pitch, yaw [rad], ZYX convention of :mod:`safefilter.dynamics.frames`
        (positive pitch = nose down).
    lin_vel : ndarray, shape (3,)
        Linear velocity of the chassis origin in the body frame [m/s].
    ang_vel : ndarray, shape (3,)
        Angular velocity in the body frame [rad/s].
    """

    time: float
    position: np.ndarray
    rpy: np.ndarray
    lin_vel: np.ndarray
    ang_vel: np.ndarray

    def as_vector(self) -> np.ndarray:
        """(x, y, z, roll, pitch, yaw, vx, vy, vz, wx, wy, wz), float64, see :data:`STATE_FIELDS`."""
        return np.concatenate([self.position, self.rpy, self.lin_vel, self.ang_vel])


def _quat_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    R = np.asarray(rotation_matrix_from_rpy(roll, pitch, yaw), dtype=np.float64)
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, R.reshape(-1))
    return q


def _check_terrain(heightmap: HeightMap) -> None:
    if not isinstance(heightmap, HeightMap):
        raise TerrainError(f"the world needs a safefilter.terrain.HeightMap, got {type(heightmap).__name__}")
    if np.isnan(heightmap.heights).any():
        raise TerrainError(
            "the physics world needs the true terrain: its HeightMap has unknown (NaN) cells; fill them first "
            "(HeightMap.filled())"
        )


class World:
    """The crawler on a heightfield, stepped by MuJoCo.

    Parameters
    ----------
    heightmap : HeightMap
        The terrain (finite heights); the hfield is built for its shape and resolution.
    params : CrawlerParams
        Robot model parameters and the physics step.
    border : float
        Width of the padding around the map [m]: edge heights repeated, so the robot
        does not fall off the world before an episode is ended as ``"off_map"``.

    Notes
    -----
    Commands go through :meth:`set_command` (Ackermann, see :mod:`safefilter.sim.ackermann`)
    and are held until changed; :meth:`step` advances the physics.
    """

    def __init__(self, heightmap: HeightMap, *, params: CrawlerParams = CrawlerParams(), border: float = 0.75):
        if not isinstance(params, CrawlerParams):
            raise ConfigError(f"params must be CrawlerParams, got {type(params).__name__}")
        if not np.isfinite(border) or border < 0.3:
            raise ConfigError(f"border must be at least 0.3 m (the robot must not fall off the world), got {border!r}")
        self.params = params
        self.border = float(border)
        self._model = None
        self._layout: HFieldLayout | None = None
        self._heightmap: HeightMap  # set by set_terrain
        self.set_terrain(heightmap)

    # ------------------------------------------------------------------ building
    def _build(self, heightmap: HeightMap) -> None:
        h = heightmap.heights
        layout = hfield_layout_for(
            heightmap.shape, heightmap.resolution, float(h.max() - h.min()), border_m=self.border
        )
        center = self._center(heightmap)
        try:
            model = mujoco.MjModel.from_xml_string(build_mjcf(layout, center, self.params))
        except Exception as exc:  # mujoco raises ValueError on compile errors
            raise SimulationError(f"MuJoCo could not compile the crawler model: {exc}") from exc
        self._model = model
        self._data = mujoco.MjData(model)
        self._layout = layout
        name = mujoco.mjtObj
        self._terrain_geom = mujoco.mj_name2id(model, name.mjOBJ_GEOM, "terrain")
        self._chassis = mujoco.mj_name2id(model, name.mjOBJ_BODY, "chassis")
        self._drive = np.array([mujoco.mj_name2id(model, name.mjOBJ_ACTUATOR, f"{w}_drive") for w in WHEEL_NAMES])
        self._steer = np.array([mujoco.mj_name2id(model, name.mjOBJ_ACTUATOR, f"{w}_steer") for w in ("fl", "fr")])

    @staticmethod
    def _center(heightmap: HeightMap) -> tuple[float, float]:
        x0, x1, y0, y1 = heightmap.extent
        return (0.5 * (x0 + x1), 0.5 * (y0 + y1))

    def set_terrain(self, heightmap: HeightMap) -> bool:
        """Use ``heightmap`` as the terrain; returns ``True`` if the model had to be rebuilt.

        Same shape and resolution, relief within the layout's span: the heights are written
        into ``model.hfield_data`` and the terrain geom moved (origin and base height), without
        recompiling. Otherwise the model is rebuilt for the new map (logged). The robot's state
        is not reset: call :meth:`reset` next.
        """
        _check_terrain(heightmap)
        h = heightmap.heights
        z_range = float(h.max() - h.min())
        rebuilt = self._layout is None or not self._layout.fits(heightmap.shape, heightmap.resolution, z_range)
        if rebuilt:
            if self._layout is not None:
                logger.info(
                    "rebuilding the MuJoCo model: the hfield was built for %s cells at %g m with %.2f m of relief; "
                    "the new map has %s cells at %g m and %.2f m of relief",
                    self._layout.map_shape,
                    self._layout.resolution,
                    self._layout.z_span,
                    heightmap.shape,
                    heightmap.resolution,
                    z_range,
                )
            self._build(heightmap)
        assert self._layout is not None and self._model is not None
        data, z0 = hfield_data_from_heights(h, self._layout)
        self._model.hfield_data[:] = data
        cx, cy = self._center(heightmap)
        self._model.geom_pos[self._terrain_geom] = (cx, cy, z0)
        self._heightmap = heightmap
        mujoco.mj_forward(self._model, self._data)
        return rebuilt

    # ------------------------------------------------------------------ accessors
    @property
    def model(self) -> mujoco.MjModel:
        """The compiled MuJoCo model."""
        assert self._model is not None
        return self._model

    @property
    def data(self) -> mujoco.MjData:
        """The MuJoCo data."""
        return self._data

    @property
    def heightmap(self) -> HeightMap:
        """The terrain currently in the model."""
        return self._heightmap

    @property
    def layout(self) -> HFieldLayout:
        """The heightfield layout the model was compiled for."""
        assert self._layout is not None
        return self._layout

    @property
    def time(self) -> float:
        """Simulation time [s]."""
        return float(self._data.time)

    @property
    def timestep(self) -> float:
        """Physics step [s]."""
        return float(self.model.opt.timestep)

    # ------------------------------------------------------------------ terrain queries
    def _terrain_z(self, x, y) -> np.ndarray:
        """Terrain height [m], clamped to the map's edge values outside it (as the padded hfield is)."""
        hm = self._heightmap
        x0, x1, y0, y1 = hm.extent
        return hm.height_at(np.clip(x, x0, x1), np.clip(y, y0, y1))

    def mujoco_height_at(self, x: float, y: float) -> float:
        """Height of the terrain geom at (x, y) as MuJoCo sees it (a ray cast straight down) [m].

        NaN if the ray misses the heightfield.
        """
        m, d = self.model, self._data
        top = float(m.geom_pos[self._terrain_geom][2]) + self.layout.z_span + 1.0
        dist = mujoco.mj_rayHfield(
            m, d, self._terrain_geom, np.array([float(x), float(y), top]), np.array([0.0, 0.0, -1.0])
        )
        if dist < 0:
            return float("nan")
        return top - dist

    # ------------------------------------------------------------------ reset
    def resting_pose(self, x: float, y: float, yaw: float) -> tuple[np.ndarray, np.ndarray]:
        """Chassis position [m] and (roll, pitch, yaw) [rad] with all wheels just clear of the terrain.

        The wheel centres are lifted until no wheel (radius r, half width w) intersects the
        terrain under it, a plane is fitted through them (roll and pitch), and the chassis is
        raised until every wheel clears (plus 3 mm).
        """
        p = self.params
        r = p.robot.wheel_radius
        offsets = p.wheel_offsets()
        dx = np.linspace(-r, r, 9)
        dy = np.linspace(-p.wheel_half_width, p.wheel_half_width, 3)
        DX, DY = np.meshgrid(dx, dy, indexing="ij")
        lift = np.sqrt(np.maximum(r * r - DX * DX, 0.0))
        c, s = np.cos(yaw), np.sin(yaw)
        roll = pitch = 0.0
        for _ in range(2):
            R = np.asarray(rotation_matrix_from_rpy(roll, pitch, yaw))
            centers = np.array([x, y, 0.0]) + offsets @ R.T
            z_req = np.empty(4)
            for k in range(4):
                px = centers[k, 0] + c * DX - s * DY
                py = centers[k, 1] + s * DX + c * DY
                z_req[k] = np.max(self._terrain_z(px, py) + lift)
            zf, zr = 0.5 * (z_req[0] + z_req[1]), 0.5 * (z_req[2] + z_req[3])
            zl, zrt = 0.5 * (z_req[0] + z_req[2]), 0.5 * (z_req[1] + z_req[3])
            pitch = -np.arctan2(zf - zr, p.robot.wheelbase)
            roll = np.arctan2(zl - zrt, p.robot.track)
        R = np.asarray(rotation_matrix_from_rpy(roll, pitch, yaw))
        planned = offsets @ R.T  # wheel centres relative to the chassis origin
        z = float(np.max(z_req - planned[:, 2])) + 0.003
        return np.array([x, y, z]), np.array([roll, pitch, yaw])

    def reset(self, pose, *, settle: float = 0.3) -> RobotState:
        """Place the robot at ``pose`` = (x, y, yaw) [m, m, rad] resting on the terrain, wheels braked.

        The robot is dropped from just above the terrain and left to settle for ``settle``
        seconds with a zero command; the clock then restarts at 0.
        """
        pose = np.asarray(pose, dtype=np.float64).reshape(-1)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise InputError(f"pose must be three finite numbers (x, y, yaw), got {pose!r}")
        if not bool(self._heightmap.contains(pose[0], pose[1])):
            raise InputError(f"start ({pose[0]:.3f}, {pose[1]:.3f}) lies outside the map {self._heightmap.extent}")
        if not np.isfinite(settle) or settle < 0:
            raise InputError(f"settle must be a non-negative time [s], got {settle!r}")
        m, d = self.model, self._data
        mujoco.mj_resetData(m, d)
        pos, rpy = self.resting_pose(*pose)
        d.qpos[0:3] = pos
        d.qpos[3:7] = _quat_from_rpy(*rpy)
        self.set_command(0.0, 0.0)
        mujoco.mj_forward(m, d)
        n = int(round(settle / self.timestep))
        if n:
            self.step(n)
        d.time = 0.0
        return self.state()

    # ------------------------------------------------------------------ snapshots
    def snapshot(self) -> np.ndarray:
        """The full physics state (MuJoCo's ``mjSTATE_INTEGRATION``: time, positions, velocities,
        actuator inputs, warm start), a copy that :meth:`restore` brings back.

        Restoring a snapshot and applying the same commands reproduces the continuation bit for
        bit (the counterfactual branches of :mod:`safefilter.data.branches` rely on it).
        """
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        out = np.empty(mujoco.mj_stateSize(self.model, spec))
        mujoco.mj_getState(self.model, self._data, out, spec)
        return out

    def restore(self, snapshot: np.ndarray) -> None:
        """Bring back a state saved by :meth:`snapshot` (of this world's current terrain)."""
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        snap = np.asarray(snapshot, dtype=np.float64).reshape(-1)
        if snap.size != mujoco.mj_stateSize(self.model, spec):
            raise InputError(
                f"snapshot has {snap.size} values, this world's state has {mujoco.mj_stateSize(self.model, spec)}"
            )
        mujoco.mj_setState(self.model, self._data, snap, spec)
        mujoco.mj_forward(self.model, self._data)

    # ------------------------------------------------------------------ control
    def set_command(self, v: float, omega: float) -> AckermannTargets:
        """Set the Ackermann targets for the command (v [m/s], ω [rad/s]); held until changed."""
        if not (np.isfinite(v) and np.isfinite(omega)):
            raise InputError(f"command must be finite, got v={v!r}, omega={omega!r}")
        t = ackermann_targets(v, omega, self.params.robot)
        ctrl = self._data.ctrl
        ctrl[self._drive] = t.wheel_speeds
        ctrl[self._steer[0]] = t.steer_left
        ctrl[self._steer[1]] = t.steer_right
        return t

    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` steps; raises SimulationError if MuJoCo went unstable."""
        m, d = self.model, self._data
        warn = d.warning[mujoco.mjtWarning.mjWARN_BADQACC]
        before = int(warn.number)
        mujoco.mj_step(m, d, nstep=int(n))
        if int(warn.number) != before or not np.all(np.isfinite(d.qpos)):
            raise SimulationError(
                f"MuJoCo became unstable at t = {d.time:.3f} s (bad accelerations); the state was reset by MuJoCo"
            )

    # ------------------------------------------------------------------ state
    def state(self) -> RobotState:
        """The robot's true state now."""
        d = self._data
        b = self._chassis
        quat = np.array(d.xquat[b])
        R = np.array(d.xmat[b]).reshape(3, 3)
        lin_world = np.array(d.qvel[0:3])
        return RobotState(
            time=float(d.time),
            position=np.array(d.xpos[b]),
            rpy=np.asarray(rpy_from_quaternion(quat), dtype=np.float64),
            lin_vel=R.T @ lin_world,
            ang_vel=np.array(d.qvel[3:6]),
        )

    def rotation(self) -> np.ndarray:
        """The chassis orientation: body axes (columns) in the world frame, shape (3, 3)."""
        return np.array(self._data.xmat[self._chassis]).reshape(3, 3)

    def robot_terrain_contacts(self) -> set[str]:
        """Names of the robot geoms touching the terrain now (e.g. ``{"fl_wheel", "front_diff"}``)."""
        m, d = self.model, self._data
        names = set()
        for i in range(d.ncon):
            c = d.contact[i]
            for g in (c.geom1, c.geom2):
                if g != self._terrain_geom:
                    names.add(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g))
        return names
