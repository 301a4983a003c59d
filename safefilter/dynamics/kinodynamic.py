"""Kinodynamic model of an Ackermann robot on a height field (torch, batched, differentiable).

State and command
-----------------
state = (x, y, z, roll, pitch, yaw) in the world frame [m, m, m, rad, rad, rad],
yaw about +z, x forward at yaw 0; command u = (v [m/s], ω [rad/s]). Angles
follow :mod:`safefilter.dynamics.frames`: R = Rz(yaw) Ry(pitch) Rx(roll);
**positive pitch = nose down** (climbing gives negative pitch), **positive
roll = left side up**.

One step of length dt
---------------------
1. Speed limit (option ``limit_speed``): v ← lim(v, v_min, v_max).
2. Steering limit: an Ackermann robot turns with ω = v·tan(δ)/L, δ ∈
   [δ_min, δ_max] (positive = left), so the yaw rate is limited to the
   interval spanned by v·tan(δ_min)/L and v·tan(δ_max)/L — asymmetric, and
   mirrored when reversing; at v = 0 the robot cannot turn (ω ← 0).
   ``lim`` is chosen by ``limit="clamp"`` (default, exact: where a limit is
   active the gradient with respect to the saturated input is **zero**, which
   is the truth of the model — pushing harder does not turn more — but a
   linearization sees no sensitivity there) or ``limit="soft"``
   (lo + softplus_β(x − lo) − softplus_β(x − hi): smooth, gradients never
   vanish abruptly, off by at most log(2)/β at a limit and by ≈ e^(−β·d)/β at
   distance d inside it; β = ``soft_sharpness``).
3. Planar motion: speed along the ground s = v·cos(pitch) when
   ``slope_projection`` (the robot drives v along the slope, so it covers
   v·cos(pitch)·dt horizontally; the pitch of the *current* state is used),
   else s = v. Exact arc integration with constant s and ω over dt::

       Δψ = ω·dt,   chord = s·dt·sinc(Δψ/2),
       x += chord·cos(ψ + Δψ/2),   y += chord·sin(ψ + Δψ/2),   ψ += Δψ

   (no singularity at ω = 0; yaw is wrapped to [−π, π)).
4. Pose on the terrain (:meth:`KinodynamicModel.pose_on_terrain`): heights
   under the four wheel contact points FL, FR, RL, RR at (±L/2, ±W/2) in the
   yaw-rotated body frame (L = wheelbase, W = track); the least-squares plane
   through them has forward slope g_x = (z_front − z_rear)/L and left slope
   g_y = (z_left − z_right)/W (front/rear/left/right = means of the pairs),
   and its value at the centre is the mean of the four. Then::

       pitch = atan2(z_rear − z_front, L)          (= atan(−g_x))
       roll  = atan(g_y·cos(pitch))
       z     = mean of the four contact heights + ride_height

   which is the exact ZYX roll/pitch of a body whose z axis is the plane's
   normal and whose heading is yaw. ride_height = robot.wheel_radius +
   ``clearance``: z is the height of the point midway between the four wheel
   centres (offset vertically; the offset along the normal would be lower by
   r·(1 − cos tilt), 3.6 mm at 20°).

Limits (what this model cannot predict)
---------------------------------------
No slip, no dynamics (speed and yaw rate are reached instantly; no inertia,
no tip-over dynamics, nothing but geometry decides roll and pitch), no
suspension (a rigid plane through four contacts: the chassis' twist
(z_FL − z_FR − z_RL + z_RR) is ignored, and so is the body touching rocks —
high-centring), wheels always touch the ground (no jumps, no wheel lift), and
no immobilization: the model drives up any ledge, so it **cannot predict
getting stuck** — that is why T-CBF learns traversability from physics data
instead. Unknown map cells are treated as the lowest known height and the
map is clamped at its border (see :mod:`safefilter.dynamics.heightfield`).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import torch

from safefilter.dynamics.heightfield import HeightField, as_heightfield
from safefilter.errors import ConfigError, InputError
from safefilter.robot import V4W, RobotSpec
from safefilter.terrain.heightmap import HeightMap

__all__ = ["KinodynamicModel", "LIMITERS", "STATE_NAMES", "COMMAND_NAMES"]

STATE_NAMES = ("x", "y", "z", "roll", "pitch", "yaw")
"""Order of the state vector's entries."""

COMMAND_NAMES = ("v", "omega")
"""Order of the command vector's entries."""

Limiter = Callable[[torch.Tensor, Any, Any, float], torch.Tensor]


def _hard_clamp(x: torch.Tensor, lo: Any, hi: Any, sharpness: float) -> torch.Tensor:
    """Exact clamp; zero gradient w.r.t. ``x`` where a bound is active."""
    return torch.clamp(x, min=lo, max=hi)


def _soft_clamp(x: torch.Tensor, lo: Any, hi: Any, sharpness: float) -> torch.Tensor:
    """lo + softplus_β(x − lo) − softplus_β(x − hi); equals lo exactly when lo = hi."""
    return lo + _softplus(x - lo, sharpness) - _softplus(x - hi, sharpness)


def _softplus(x: torch.Tensor, beta: float) -> torch.Tensor:
    """log(1 + exp(β·x))/β, smooth everywhere (unlike ``F.softplus``, which switches to x at β·x > 20)."""
    bx = beta * x
    return torch.logaddexp(bx, torch.zeros_like(bx)) / beta


LIMITERS: dict[str, Limiter] = {"clamp": _hard_clamp, "soft": _soft_clamp}
"""Registry of the limit functions selectable by ``KinodynamicModel(limit=...)``."""


def _wrap_angle(a: torch.Tensor) -> torch.Tensor:
    """Angle wrapped to [−π, π) (gradient 1)."""
    return torch.remainder(a + math.pi, 2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class KinodynamicModel:
    """Ackermann kinematics on a height field; see the module docstring for the equations.

    Parameters
    ----------
    robot : RobotSpec
        Geometry and limits (wheelbase, track, wheel radius, speed and steering ranges).
    clearance : float
        Added to the wheel radius to give the ride height [m] (default 0: z is the
        height of the wheel-centre plane's midpoint).
    slope_projection : bool
        Planar displacement v·cos(pitch)·dt instead of v·dt.
    limit_speed : bool
        Limit v to [robot.v_min, robot.v_max] (the yaw-rate limit is always applied).
    limit : str
        ``"clamp"`` (exact, zero gradient when saturated) or ``"soft"``; a key of :data:`LIMITERS`.
    soft_sharpness : float
        β of the soft limit [1/(m/s)] for v and [1/(rad/s)] for ω.
    """

    robot: RobotSpec = V4W
    clearance: float = 0.0
    slope_projection: bool = True
    limit_speed: bool = True
    limit: str = "clamp"
    soft_sharpness: float = 50.0
    _limiter: Limiter = field(init=False, repr=False, compare=False)
    _cache: dict = field(init=False, repr=False, compare=False, default_factory=dict)

    def __post_init__(self) -> None:
        r = self.robot
        if not isinstance(r, RobotSpec):
            raise ConfigError(f"robot must be a RobotSpec, got {type(r).__name__}")
        if not (r.wheelbase > 0 and r.track > 0):
            raise ConfigError(f"wheelbase and track must be positive, got {r.wheelbase}, {r.track}")
        if not (-math.pi / 2 < r.steer_min <= 0 <= r.steer_max < math.pi / 2):
            raise ConfigError(
                f"steering range must satisfy -π/2 < steer_min ≤ 0 ≤ steer_max < π/2, got "
                f"[{r.steer_min}, {r.steer_max}]"
            )
        if not r.v_min <= r.v_max:
            raise ConfigError(f"v_min must not exceed v_max, got [{r.v_min}, {r.v_max}]")
        if not math.isfinite(self.clearance):
            raise ConfigError(f"clearance must be finite, got {self.clearance!r}")
        if self.limit not in LIMITERS:
            raise ConfigError(f"unknown limit {self.limit!r}; choose one of {sorted(LIMITERS)}")
        if not (math.isfinite(self.soft_sharpness) and self.soft_sharpness > 0):
            raise ConfigError(f"soft_sharpness must be positive, got {self.soft_sharpness!r}")
        object.__setattr__(self, "_limiter", LIMITERS[self.limit])

    # ------------------------------------------------------------------ geometry
    @property
    def ride_height(self) -> float:
        """Height of the state's z point above the mean contact height [m]: wheel radius + clearance."""
        return self.robot.wheel_radius + self.clearance

    @property
    def curvature_limits(self) -> tuple[float, float]:
        """(tan(steer_min)/L, tan(steer_max)/L) [1/m]: the reachable curvature range when driving forward."""
        L = self.robot.wheelbase
        return (math.tan(self.robot.steer_min) / L, math.tan(self.robot.steer_max) / L)

    def contact_points(self, x: torch.Tensor, y: torch.Tensor, yaw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """World (x, y) of the wheel contacts FL, FR, RL, RR, each of shape (..., 4) [m]."""
        x, y, yaw = torch.broadcast_tensors(x, y, yaw)
        px, py = self._contacts(torch.stack([x, y], dim=-1), yaw).unbind(-1)  # (..., 4, 2): two coordinates
        return px, py

    def pose_on_terrain(
        self, x: torch.Tensor, y: torch.Tensor, yaw: torch.Tensor, heightfield: HeightField | HeightMap
    ) -> torch.Tensor:
        """Full state (..., 6) of the robot standing at (x, y) with heading yaw on the terrain.

        z, roll and pitch come from the plane through the four contact heights
        (module docstring, step 4). Differentiable in x, y and yaw.
        """
        x, y, yaw = torch.broadcast_tensors(x, y, yaw)
        return self._pose(torch.stack([x, y], dim=-1), yaw, as_heightfield(heightfield, dtype=x.dtype))

    def _contacts(self, xy: torch.Tensor, yaw: torch.Tensor) -> torch.Tensor:
        """Contact points (..., 4, 2) of centres ``xy`` (..., 2) with heading ``yaw`` (...)."""
        offsets, _ = self._constants(xy.dtype, xy.device)
        c, s = torch.cos(yaw), torch.sin(yaw)
        rot = torch.stack([c, s, -s, c], dim=-1).unflatten(-1, (2, 2))  # row-vector form: p @ rot
        return xy.unsqueeze(-2) + offsets @ rot

    def _pose(self, xy: torch.Tensor, yaw: torch.Tensor, hf: HeightField) -> torch.Tensor:
        """State (..., 6) from centres ``xy`` (..., 2) and ``yaw`` (...) of the same batch shape."""
        _, fit = self._constants(xy.dtype, xy.device)
        zc = hf.height_xy(self._contacts(xy, yaw))  # (..., 4): FL, FR, RL, RR
        mean, gx, gy = (zc @ fit).unbind(-1)
        pitch = torch.atan(-gx)
        roll = torch.atan(gy * torch.cos(pitch))
        return torch.cat([xy, torch.stack([mean + self.ride_height, roll, pitch, yaw], dim=-1)], dim=-1)

    def _constants(self, dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
        """Contact offsets (4, 2) in the body frame and the plane-fit matrix (4, 3), cached per dtype/device."""
        key = (dtype, torch.device(device))
        consts = self._cache.get(key)
        if consts is None:
            L, W = self.robot.wheelbase, self.robot.track
            offsets = [[0.5 * L, 0.5 * W], [0.5 * L, -0.5 * W], [-0.5 * L, 0.5 * W], [-0.5 * L, -0.5 * W]]
            # columns: mean height, forward slope g_x, left slope g_y (least squares on the rectangle)
            fit = [
                [0.25, 0.5 / L, 0.5 / W],
                [0.25, 0.5 / L, -0.5 / W],
                [0.25, -0.5 / L, 0.5 / W],
                [0.25, -0.5 / L, -0.5 / W],
            ]
            consts = (
                torch.tensor(offsets, dtype=dtype, device=device),
                torch.tensor(fit, dtype=dtype, device=device),
            )
            self._cache[key] = consts
        return consts

    def on_map(self, state: torch.Tensor, heightfield: HeightField | HeightMap, margin: float = 0.0) -> torch.Tensor:
        """Whether all four wheel contacts of ``state`` (..., 6) lie on the map, ``margin`` [m] inside its edge.

        Returns a bool tensor of shape (...).
        """
        state = self._as_state(state)
        hf = as_heightfield(heightfield, dtype=state.dtype)
        cx, cy = self.contact_points(state[..., 0], state[..., 1], state[..., 5])
        return hf.contains(cx, cy, margin).all(dim=-1)

    # ------------------------------------------------------------------ commands
    def limit_command(self, u: torch.Tensor) -> torch.Tensor:
        """The command (..., 2) the robot actually executes: speed limit, then the steering-limited yaw rate."""
        v, w = u.unbind(-1)
        v, w = self._limit(v, w)
        return torch.stack([v, w], dim=-1)

    def _limit(self, v: torch.Tensor, w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        r, beta, lim = self.robot, self.soft_sharpness, self._limiter
        if self.limit_speed:
            v = lim(v, r.v_min, r.v_max, beta)
        k_lo, k_hi = self.curvature_limits
        a, b = v * k_lo, v * k_hi
        w = lim(w, torch.minimum(a, b), torch.maximum(a, b), beta)
        return v, w

    # ------------------------------------------------------------------ stepping
    def step(
        self, state: torch.Tensor, u: torch.Tensor, heightfield: HeightField | HeightMap, dt: float
    ) -> torch.Tensor:
        """State after applying command ``u`` for ``dt`` seconds.

        Parameters
        ----------
        state : torch.Tensor, shape (..., 6)
            (x, y, z, roll, pitch, yaw) [m, rad]. Only x, y, yaw and (with
            ``slope_projection``) pitch are read; z and roll are recomputed.
        u : torch.Tensor, shape (..., 2)
            (v [m/s], ω [rad/s]); batch dimensions broadcast with ``state``'s.
        heightfield : HeightField or HeightMap
            Build a :class:`HeightField` once and reuse it; a HeightMap is converted on every call.
        dt : float
            Step length [s], > 0.

        Returns
        -------
        torch.Tensor, shape broadcast(...) + (6,)
            Differentiable with respect to ``u`` and ``state``.
        """
        state, u = self._check(state, u, dt)
        return self._step(state, u, as_heightfield(heightfield, dtype=state.dtype), float(dt))

    def next_pose(self, state: Any, u: Any, heightfield: HeightField | HeightMap, dt: float) -> torch.Tensor:
        """Pose (..., 6) the command ``u`` leads to: :meth:`step` that also takes array-likes.

        Meant for barriers: ``state`` may be a list / array / tensor without grad and
        ``u`` a tensor with ``requires_grad``; the result keeps the graph of both, and
        no NumPy array is produced. Non-float inputs take the height field's dtype.
        """
        ref = u if isinstance(u, torch.Tensor) else state if isinstance(state, torch.Tensor) else None
        default = heightfield.dtype if isinstance(heightfield, HeightField) else torch.float64
        dtype = ref.dtype if ref is not None and ref.dtype.is_floating_point else default
        device = ref.device if ref is not None else None
        try:
            state_t = torch.as_tensor(state, device=device)
            u_t = torch.as_tensor(u, device=device)
        except (TypeError, ValueError, RuntimeError) as exc:
            raise InputError(f"state and u must be numeric arrays: {exc}") from exc
        if not state_t.dtype.is_floating_point:
            state_t = state_t.to(dtype)
        if not u_t.dtype.is_floating_point:
            u_t = u_t.to(dtype)
        return self.step(state_t, u_t, heightfield, dt)

    def _step(self, state: torch.Tensor, u: torch.Tensor, hf: HeightField, dt: float) -> torch.Tensor:
        """:meth:`step` without input checks (used by rollouts)."""
        pitch, yaw = state[..., 4], state[..., 5]
        v, w = self._limit(u[..., 0], u[..., 1])
        s = v * torch.cos(pitch) if self.slope_projection else v
        dpsi = w * dt
        chord = s * dt * torch.sinc(dpsi * (0.5 / math.pi))  # torch.sinc(t) = sin(πt)/(πt)
        mid = yaw + 0.5 * dpsi
        xy = state[..., :2] + chord.unsqueeze(-1) * torch.stack([torch.cos(mid), torch.sin(mid)], dim=-1)
        return self._pose(xy, _wrap_angle(yaw + dpsi), hf)

    # ------------------------------------------------------------------ checks
    @staticmethod
    def _as_state(state: Any) -> torch.Tensor:
        if not isinstance(state, torch.Tensor):
            state = torch.as_tensor(state, dtype=torch.float64)
        if state.ndim < 1 or state.shape[-1] != 6:
            raise InputError(f"state must have shape (..., 6) = (x, y, z, roll, pitch, yaw), got {tuple(state.shape)}")
        if not state.dtype.is_floating_point:
            raise InputError(f"state must be a floating tensor, got {state.dtype}")
        return state

    def _check(self, state: Any, u: Any, dt: Any) -> tuple[torch.Tensor, torch.Tensor]:
        if not isinstance(state, torch.Tensor) or not isinstance(u, torch.Tensor):
            raise InputError("state and u must be torch tensors (use next_pose for array-likes)")
        state = self._as_state(state)
        if u.ndim < 1 or u.shape[-1] != 2:
            raise InputError(f"u must have shape (..., 2) = (v, omega), got {tuple(u.shape)}")
        if not u.dtype.is_floating_point:
            raise InputError(f"u must be a floating tensor, got {u.dtype}")
        if state.dtype != u.dtype:
            dtype = torch.promote_types(state.dtype, u.dtype)
            state, u = state.to(dtype), u.to(dtype)
        try:
            torch.broadcast_shapes(state.shape[:-1], u.shape[:-1])
        except RuntimeError as exc:
            raise InputError(
                f"state batch {tuple(state.shape[:-1])} and u batch {tuple(u.shape[:-1])} do not broadcast"
            ) from exc
        if not bool(torch.isfinite(state).all()):
            raise InputError("state contains NaN or inf")
        if not bool(torch.isfinite(u).all()):
            raise InputError("u contains NaN or inf")
        _check_dt(dt)
        return state, u


def _check_dt(dt: Any) -> None:
    if isinstance(dt, bool) or not isinstance(dt, numbers.Real) or not math.isfinite(dt) or dt <= 0:
        raise InputError(f"dt must be a positive finite number of seconds, got {dt!r}")
