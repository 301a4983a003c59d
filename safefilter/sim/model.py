"""MJCF generation: the 1/10-scale crawler (V4W) on a MuJoCo heightfield.

The robot
---------
A free-floating chassis carries two solid axles. Each axle hangs from the
chassis on a slide joint (heave, spring/damper, preloaded so that the static
ride height is the nominal one) and a hinge about the body x axis
(articulation, spring/damper). The front axle carries two steering knuckles
(hinges about z, position servos); every wheel is a cylinder on a spin joint
about the axle (y) with a velocity servo (locked differentials: each wheel
held at the spin of its own Ackermann path, see :mod:`safefilter.sim.ackermann`).

The spin joints carry an armature (reflected motor inertia): without it the
explicit velocity servo at a 2 ms Euler step is unstable (kv·dt/I must stay
well below 2; :class:`CrawlerParams` refuses kv·dt/I > 1). DESIGN.md notes
≈ 0.005 kg·m²; 0.002 kg·m² is used here (kv = 0.5 N·m·s/rad, kv·dt/I ≈ 0.4):
at 0.005 the spinning wheels stored ≈ 3 J at 1 m/s — more than the robot's
translational energy — and hopped 2-wheel-radius ledges even at 0.5 m/s.

Frames
------
The chassis body frame (the robot's reported pose) sits midway between the
axles at wheel-centre height, x forward, y left, z up (DESIGN.md). On flat
ground at rest its origin is ``wheel_radius`` above the terrain and the
whole robot's centre of mass is ≈ ``com_height`` above the terrain.

The heightfield
---------------
MuJoCo stores an hfield as ``nrow × ncol`` elevations in ``[0, 1]`` (row-major),
scaled by ``size[2]`` and shifted by the geom's z position; **columns run along
x** from ``-size[0]`` to ``+size[0]`` and **rows along y** from ``-size[1]`` to
``+size[1]`` about the geom's position. :class:`safefilter.terrain.HeightMap`
has x on its *first* axis, so the data MuJoCo sees is ``heights.T`` (see
:func:`hfield_data_from_heights`). Vertices sit on the HeightMap's cell
centres; MuJoCo interpolates each cell by two triangles, so it agrees with
``HeightMap.height_at`` exactly at cell centres and on planar terrain, and to
within ``|h00 + h11 − h01 − h10| / 4`` inside a cell (MuJoCo splits cell
(i, j) along its (i, j)–(i+1, j+1) diagonal, i along x).

The map is padded by a flat-ish border (edge heights repeated) so that the
robot does not fall off the world before the environment ends the episode
with ``"off_map"``.

Collision filtering: robot geoms have ``contype=1, conaffinity=0`` and the
terrain ``contype=0, conaffinity=1``, so the robot touches only the terrain.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from safefilter.errors import ConfigError
from safefilter.robot import V4W, RobotSpec

__all__ = [
    "CrawlerParams",
    "HFieldLayout",
    "WHEEL_NAMES",
    "build_mjcf",
    "hfield_data_from_heights",
    "hfield_layout_for",
]

#: Wheel order used everywhere in the sim: front-left, front-right, rear-left, rear-right.
WHEEL_NAMES: tuple[str, ...] = ("fl", "fr", "rl", "rr")

_GRAVITY = 9.81


@dataclass(frozen=True)
class CrawlerParams:
    """Physical parameters of the simulated crawler (defaults: the V4W).

    Masses [kg] sum to ``robot.mass``; the defaults put the centre of mass
    ≈ 0.12 m above flat ground. Geometry [m] is relative to the chassis
    frame (midway between the axles, at wheel-centre height).

    Attributes
    ----------
    robot : RobotSpec
        Wheelbase, track, wheel radius, steering limits.
    timestep : float
        Physics step [s] (Euler integrator, pyramidal friction cone).
    chassis_mass, bumper_mass, axle_mass, knuckle_mass, wheel_mass : float
        [kg] (two bumpers, two axles, four knuckles/hubs, four wheels).
    chassis_half_size : (float, float, float)
        Half extents of the main chassis box [m].
    chassis_z : float
        Height of the chassis box centre above the chassis frame [m].
    bumper_half_size : (float, float, float), bumper_x, bumper_z : float
        Front/rear bumper boxes at x = ±bumper_x, height bumper_z [m].
    diff_radius : float
        Radius of the differential housing (sphere at the axle centre) [m];
        sets the ground clearance under the axles (wheel_radius − diff_radius).
    axle_tube_radius : float
        Radius of the axle tube capsule [m].
    wheel_half_width : float
        [m].
    friction : float
        Sliding friction coefficient of every robot geom (MuJoCo combines
        pairs by the maximum; the terrain uses the same value).
    heave_stiffness [N/m], heave_damping [N·s/m], heave_range [m]
        Per-axle vertical suspension (slide joint), preloaded so the static
        sag under the chassis weight is zero.
    roll_stiffness [N·m/rad], roll_damping [N·m·s/rad], roll_range [rad]
        Per-axle articulation (hinge about x).
    spin_armature [kg·m²], spin_damping [N·m·s/rad]
        Wheel spin joints.
    drive_kv [N·m·s/rad], drive_torque [N·m]
        Per-wheel velocity servo gain and torque limit.
    steer_kp [N·m/rad], steer_damping [N·m·s/rad], steer_armature [kg·m²],
    steer_torque [N·m], steer_joint_limit [rad]
        Steering knuckles (position servo). The joint limit exceeds the
        virtual-wheel limit because the inner wheel turns further (Ackermann).
    """

    robot: RobotSpec = V4W
    timestep: float = 0.002
    chassis_mass: float = 1.8
    bumper_mass: float = 0.15
    axle_mass: float = 0.25
    knuckle_mass: float = 0.05
    wheel_mass: float = 0.2
    chassis_half_size: tuple[float, float, float] = (0.16, 0.09, 0.04)
    chassis_z: float = 0.10
    bumper_half_size: tuple[float, float, float] = (0.05, 0.09, 0.03)
    bumper_x: float = 0.21
    bumper_z: float = 0.10
    diff_radius: float = 0.028
    axle_tube_radius: float = 0.012
    wheel_half_width: float = 0.022
    friction: float = 1.0
    heave_stiffness: float = 2000.0
    heave_damping: float = 40.0
    heave_range: float = 0.02
    roll_stiffness: float = 10.0
    roll_damping: float = 0.3
    roll_range: float = 0.25
    spin_armature: float = 0.002
    spin_damping: float = 0.001
    drive_kv: float = 0.5
    drive_torque: float = 1.0
    steer_kp: float = 5.0
    steer_damping: float = 0.2
    steer_armature: float = 0.002
    steer_torque: float = 2.0
    steer_joint_limit: float = 0.6

    def __post_init__(self) -> None:
        positive = {
            "timestep": self.timestep,
            "chassis_mass": self.chassis_mass,
            "wheel_mass": self.wheel_mass,
            "friction": self.friction,
            "spin_armature": self.spin_armature,
            "drive_kv": self.drive_kv,
            "drive_torque": self.drive_torque,
            "steer_kp": self.steer_kp,
        }
        for name, value in positive.items():
            if not np.isfinite(value) or value <= 0:
                raise ConfigError(f"CrawlerParams.{name} must be a positive number, got {value!r}")
        if self.drive_kv * self.timestep / self.spin_armature > 1.0:
            raise ConfigError(
                "velocity servo too stiff for the step: drive_kv·timestep/spin_armature = "
                f"{self.drive_kv * self.timestep / self.spin_armature:.2f} > 1 (raise spin_armature or lower drive_kv)"
            )

    @property
    def total_mass(self) -> float:
        """Mass of the whole robot [kg]."""
        return (
            self.chassis_mass + 2 * self.bumper_mass + 2 * self.axle_mass + 4 * self.knuckle_mass + 4 * self.wheel_mass
        )

    @property
    def sprung_weight_per_axle(self) -> float:
        """Weight carried by each axle's suspension at rest [N]."""
        return 0.5 * (self.chassis_mass + 2 * self.bumper_mass) * _GRAVITY

    def wheel_offsets(self) -> np.ndarray:
        """Wheel-centre positions in the chassis frame at rest, shape (4, 3) [m], order :data:`WHEEL_NAMES`."""
        half_l = 0.5 * self.robot.wheelbase
        half_t = 0.5 * self.robot.track
        return np.array(
            [[half_l, half_t, 0.0], [half_l, -half_t, 0.0], [-half_l, half_t, 0.0], [-half_l, -half_t, 0.0]]
        )


@dataclass(frozen=True)
class HFieldLayout:
    """Where the MuJoCo heightfield lies and how it maps to a HeightMap.

    Attributes
    ----------
    map_shape : (int, int)
        (nx, ny) of the HeightMap the model was built for.
    resolution : float
        Cell size [m].
    border : int
        Padding cells added on every side (edge heights repeated).
    z_span : float
        ``size[2]``: elevation range the normalized data can express [m].
    base : float
        ``size[3]``: thickness of the hfield's base below its lowest point [m].
    """

    map_shape: tuple[int, int]
    resolution: float
    border: int
    z_span: float
    base: float = 0.1

    @property
    def nrow(self) -> int:
        """Rows of the hfield (along y)."""
        return self.map_shape[1] + 2 * self.border

    @property
    def ncol(self) -> int:
        """Columns of the hfield (along x)."""
        return self.map_shape[0] + 2 * self.border

    @property
    def half_size(self) -> tuple[float, float]:
        """(size[0], size[1]) [m]: half extents along x and y."""
        return (0.5 * (self.ncol - 1) * self.resolution, 0.5 * (self.nrow - 1) * self.resolution)

    def fits(self, shape: tuple[int, int], resolution: float, z_range: float) -> bool:
        """Whether a map of this shape, resolution and height range can be written in place."""
        return (
            tuple(shape) == tuple(self.map_shape)
            and abs(resolution - self.resolution) <= 1e-9 * max(1.0, resolution)
            and z_range <= self.z_span
        )


def hfield_layout_for(
    shape: tuple[int, int], resolution: float, z_range: float, *, border_m: float = 0.5, min_z_span: float = 1.0
) -> HFieldLayout:
    """A layout for maps of ``shape`` at ``resolution`` [m] with heights spanning ``z_range`` [m].

    ``z_span`` is at least ``min_z_span`` and 25 % above ``z_range`` so that later maps
    with somewhat larger relief still fit without rebuilding.
    """
    border = int(np.ceil(border_m / resolution))
    z_span = max(float(min_z_span), 1.25 * float(z_range))
    return HFieldLayout(
        map_shape=(int(shape[0]), int(shape[1])), resolution=float(resolution), border=border, z_span=z_span
    )


def hfield_data_from_heights(heights: np.ndarray, layout: HFieldLayout) -> tuple[np.ndarray, float]:
    """Normalized hfield data (flat, row-major, rows = y) and the z of elevation 0 [m].

    Parameters
    ----------
    heights : ndarray, shape (nx, ny)
        Finite heights [m], first axis x (HeightMap convention).
    layout : HFieldLayout

    Returns
    -------
    data : ndarray, shape (nrow·ncol,), float32 in [0, 1]
    z0 : float
        World z of normalized elevation 0 (the geom's z position) [m].
    """
    padded = np.pad(np.asarray(heights, dtype=np.float64), layout.border, mode="edge")
    z0 = float(padded.min())
    data = (padded - z0) / layout.z_span
    return np.ascontiguousarray(data.T, dtype=np.float32).reshape(-1), z0


def _f(*values: float) -> str:
    return " ".join(f"{v:.6g}" for v in values)


def build_mjcf(layout: HFieldLayout, center: tuple[float, float], params: CrawlerParams = CrawlerParams()) -> str:
    """The MJCF (XML string) of the crawler and a heightfield of ``layout`` centred at ``center`` (x, y) [m].

    The hfield's elevations are left at zero; write them with
    :func:`hfield_data_from_heights` into ``model.hfield_data``.
    """
    p = params
    r = p.robot.wheel_radius
    half_l = 0.5 * p.robot.wheelbase
    half_t = 0.5 * p.robot.track
    sx, sy = layout.half_size
    W = p.sprung_weight_per_axle
    # spring force −k(q − ref) balances W (axle pushed up relative to the chassis) at q = 0
    heave_ref = -W / p.heave_stiffness
    mu = _f(p.friction, 0.005, 0.0001)
    cx, cy, cz = p.chassis_half_size
    bx, by, bz = p.bumper_half_size
    tube_half = half_t - p.wheel_half_width - 0.004

    def wheel(name: str, y: float) -> str:
        return (
            f'<body name="{name}_wheel" pos="0 {y:.6g} 0">'
            f'<joint name="{name}_spin" type="hinge" axis="0 1 0" armature="{p.spin_armature:.6g}" '
            f'damping="{p.spin_damping:.6g}"/>'
            f'<geom name="{name}_wheel" type="cylinder" size="{_f(r, p.wheel_half_width)}" '
            f'euler="1.5707963 0 0" mass="{p.wheel_mass:.6g}" rgba="0.15 0.15 0.15 1"/>'
            "</body>"
        )

    def axle(name: str, x: float, steered: bool) -> str:
        joints = (
            f'<joint name="{name}_heave" type="slide" axis="0 0 1" range="{_f(-p.heave_range, p.heave_range)}" '
            f'stiffness="{p.heave_stiffness:.6g}" springref="{heave_ref:.6g}" damping="{p.heave_damping:.6g}"/>'
            f'<joint name="{name}_roll" type="hinge" axis="1 0 0" range="{_f(-p.roll_range, p.roll_range)}" '
            f'stiffness="{p.roll_stiffness:.6g}" damping="{p.roll_damping:.6g}"/>'
        )
        geoms = (
            f'<geom name="{name}_diff" type="sphere" size="{p.diff_radius:.6g}" mass="{0.6 * p.axle_mass:.6g}" '
            'rgba="0.5 0.5 0.55 1"/>'
            f'<geom name="{name}_tube" type="capsule" fromto="0 {-tube_half:.6g} 0 0 {tube_half:.6g} 0" '
            f'size="{p.axle_tube_radius:.6g}" mass="{0.4 * p.axle_mass:.6g}" rgba="0.5 0.5 0.55 1"/>'
        )
        side = (("l", half_t), ("r", -half_t))
        if steered:
            wheels = "".join(
                f'<body name="{name[0]}{s}_knuckle" pos="0 {y:.6g} 0">'
                f'<joint name="{name[0]}{s}_steer" type="hinge" axis="0 0 1" '
                f'range="{_f(-p.steer_joint_limit, p.steer_joint_limit)}" damping="{p.steer_damping:.6g}" '
                f'armature="{p.steer_armature:.6g}"/>'
                f'<inertial pos="0 0 0" mass="{p.knuckle_mass:.6g}" diaginertia="2e-5 2e-5 2e-5"/>'
                f"{wheel(name[0] + s, 0.0)}</body>"
                for s, y in side
            )
        else:
            # rear knuckles are rigid: their mass rides on the axle
            wheels = "".join(
                f'<body name="{name[0]}{s}_hub" pos="0 {y:.6g} 0">'
                f'<inertial pos="0 0 0" mass="{p.knuckle_mass:.6g}" diaginertia="2e-5 2e-5 2e-5"/>'
                f"{wheel(name[0] + s, 0.0)}</body>"
                for s, y in side
            )
        return f'<body name="{name}_axle" pos="{x:.6g} 0 0">{joints}{geoms}{wheels}</body>'

    actuators = []
    for w in WHEEL_NAMES:
        actuators.append(
            f'<velocity name="{w}_drive" joint="{w}_spin" kv="{p.drive_kv:.6g}" '
            f'forcerange="{_f(-p.drive_torque, p.drive_torque)}" ctrlrange="-100 100"/>'
        )
    for w in ("fl", "fr"):
        actuators.append(
            f'<position name="{w}_steer" joint="{w}_steer" kp="{p.steer_kp:.6g}" '
            f'forcerange="{_f(-p.steer_torque, p.steer_torque)}" '
            f'ctrlrange="{_f(-p.steer_joint_limit, p.steer_joint_limit)}"/>'
        )

    return f"""<mujoco model="v4w_crawler">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{p.timestep:.6g}" integrator="Euler" cone="pyramidal" gravity="0 0 {-_GRAVITY}"/>
  <default>
    <geom contype="1" conaffinity="0" condim="3" friction="{mu}"/>
  </default>
  <asset>
    <hfield name="terrain" nrow="{layout.nrow}" ncol="{layout.ncol}" size="{_f(sx, sy, layout.z_span, layout.base)}"/>
  </asset>
  <worldbody>
    <light pos="{_f(center[0], center[1], 5.0)}" dir="0 0 -1" directional="true"/>
    <geom name="terrain" type="hfield" hfield="terrain" pos="{_f(center[0], center[1], 0.0)}"
          contype="0" conaffinity="1" rgba="0.55 0.5 0.42 1"/>
    <body name="chassis" pos="{_f(center[0], center[1], r + 0.05)}">
      <freejoint name="root"/>
      <geom name="chassis" type="box" size="{_f(cx, cy, cz)}" pos="0 0 {p.chassis_z:.6g}"
            mass="{p.chassis_mass:.6g}" rgba="0.8 0.2 0.1 1"/>
      <geom name="bumper_front" type="box" size="{_f(bx, by, bz)}" pos="{_f(p.bumper_x, 0, p.bumper_z)}"
            mass="{p.bumper_mass:.6g}" rgba="0.2 0.2 0.2 1"/>
      <geom name="bumper_rear" type="box" size="{_f(bx, by, bz)}" pos="{_f(-p.bumper_x, 0, p.bumper_z)}"
            mass="{p.bumper_mass:.6g}" rgba="0.2 0.2 0.2 1"/>
      <site name="imu" pos="0 0 0"/>
      {axle("front", half_l, True)}
      {axle("rear", -half_l, False)}
    </body>
  </worldbody>
  <actuator>
    {"".join(actuators)}
  </actuator>
</mujoco>
"""
