"""The analytic kinodynamic model and the learned model's world step in NumPy, with their derivatives.

Twins, in float32 and in the torch code's order of operations, of
:class:`~safefilter.dynamics.KinodynamicModel` (:class:`Kinematics`: ``step`` and the
derivative torch autograd gives in u, ``step_dot``) and of the world pose
:meth:`~safefilter.dynamics.learned.LearnedKinodynamicModel.step` composes from the learned
model's body-frame step (:func:`compose_body_step`, :func:`compose_body_step_dot`), for
:class:`~safefilter.barriers.tcbf.onnx_barrier.OnnxTCBFBarrier`. Where torch's derivative is a
convention (at a limit), the same one: a clamp passes the gradient at its bounds, a minimum
splits it between equal arguments, ``sinc`` has slope 0 at 0. Nothing here imports torch.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from safefilter.barriers.tcbf.onnx_geometry import F32, MapGrid
from safefilter.errors import ConfigError
from safefilter.robot import V4W, RobotSpec

__all__ = ["Kinematics", "compose_body_step", "compose_body_step_dot", "wrap_angle"]

_PI = F32(math.pi)
_TWO_PI = F32(2.0 * math.pi)


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angle wrapped to [−π, π) (float32, as the torch models do)."""
    return np.remainder(a + _PI, _TWO_PI) - _PI


def _sigmoid(z: np.ndarray) -> np.ndarray:
    """The logistic function without overflow (the softplus' slope)."""
    return F32(0.5) * (F32(1.0) + np.tanh(F32(0.5) * z))


def _softplus(x: np.ndarray, beta: float) -> np.ndarray:
    bx = F32(beta) * x
    return np.logaddexp(bx, np.zeros_like(bx)) / F32(beta)


@dataclass(frozen=True)
class Kinematics:
    """The analytic kinodynamic model (:class:`~safefilter.dynamics.KinodynamicModel`) in NumPy.

    Same fields and defaults (V4W, clearance 0, slope projection, speed limit, exact clamp);
    :meth:`to_dict` / :meth:`from_dict` carry them in an ONNX sidecar.
    """

    robot: RobotSpec = V4W
    clearance: float = 0.0
    slope_projection: bool = True
    limit_speed: bool = True
    limit: str = "clamp"
    soft_sharpness: float = 50.0
    _consts: dict = field(init=False, repr=False, compare=False, default_factory=dict)

    def __post_init__(self) -> None:
        if self.limit not in ("clamp", "soft"):
            raise ConfigError(f"Kinematics.limit must be 'clamp' or 'soft', got {self.limit!r}")
        if not isinstance(self.robot, RobotSpec):
            raise ConfigError(f"Kinematics.robot must be a RobotSpec, got {type(self.robot).__name__}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields (the robot as a dict)."""
        d = {k: getattr(self, k) for k in ("clearance", "slope_projection", "limit_speed", "limit", "soft_sharpness")}
        return {"robot": asdict(self.robot), **d}

    @classmethod
    def from_dict(cls, data: Any) -> Kinematics:
        """Inverse of :meth:`to_dict` (ConfigError on unknown or invalid fields)."""
        if not isinstance(data, dict) or not isinstance(data.get("robot"), dict):
            raise ConfigError(f"kinematics must be an object with a 'robot' object, got {data!r}")
        try:
            return cls(robot=RobotSpec(**data["robot"]), **{k: v for k, v in data.items() if k != "robot"})
        except TypeError as exc:
            raise ConfigError(f"invalid kinematics {data!r}: {exc}") from exc

    @property
    def ride_height(self) -> float:
        """Wheel radius + clearance [m]."""
        return self.robot.wheel_radius + self.clearance

    def _clip(self, x: np.ndarray, lo: Any, hi: Any) -> np.ndarray:
        if self.limit == "clamp":
            return np.minimum(np.maximum(x, lo), hi)
        b = self.soft_sharpness
        return lo + _softplus(x - lo, b) - _softplus(x - hi, b)

    def limit_command(self, v: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The executed command: speed limit, then the steering-limited yaw rate (float32)."""
        r = self.robot
        if self.limit_speed:
            v = self._clip(v, F32(r.v_min), F32(r.v_max))
        L = r.wheelbase
        a, b = v * F32(math.tan(r.steer_min) / L), v * F32(math.tan(r.steer_max) / L)
        return v, self._clip(w, np.minimum(a, b), np.maximum(a, b))

    def _tables(self) -> tuple[np.ndarray, np.ndarray]:
        if not self._consts:
            L, W = self.robot.wheelbase, self.robot.track
            offsets = np.array([[0.5 * L, 0.5 * W], [0.5 * L, -0.5 * W], [-0.5 * L, 0.5 * W], [-0.5 * L, -0.5 * W]])
            fit = np.array(
                [
                    [0.25, 0.5 / L, 0.5 / W],
                    [0.25, 0.5 / L, -0.5 / W],
                    [0.25, -0.5 / L, 0.5 / W],
                    [0.25, -0.5 / L, -0.5 / W],
                ]
            )
            self._consts.update(offsets=offsets.astype(F32), fit=fit.astype(F32))
        return self._consts["offsets"], self._consts["fit"]

    def step_dot(self, state: np.ndarray, u: np.ndarray, grid: MapGrid, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`step` and its tangents (B, 2, 6) along e_v and e_ω (torch autograd's conventions at the
        limits: a clamp passes the gradient at its bounds, a minimum splits it between equal arguments)."""
        return _kinematics_dot(self, state, u, grid, dt)

    def step(self, state: np.ndarray, u: np.ndarray, grid: MapGrid, dt: float) -> np.ndarray:
        """States (B, 6) float32 after commands ``u`` (B, 2) from states (B, 6) or (1, 6) for ``dt`` [s]."""
        st = np.asarray(state, dtype=F32)
        pitch, yaw = st[:, 4], st[:, 5]
        v, w = self.limit_command(u[:, 0], u[:, 1])
        s = v * np.cos(pitch) if self.slope_projection else v
        dpsi = w * F32(dt)
        t = dpsi * F32(0.5 / math.pi)
        pt = _PI * t
        with np.errstate(invalid="ignore", divide="ignore"):
            sinc = np.where(t == 0, F32(1.0), np.sin(pt) / pt)
        chord = s * F32(dt) * sinc
        mid = yaw + F32(0.5) * dpsi
        x = st[:, 0] + chord * np.cos(mid)
        y = st[:, 1] + chord * np.sin(mid)
        yaw_n = wrap_angle(yaw + dpsi)
        offsets, fit = self._tables()
        c, sn = np.cos(yaw_n), np.sin(yaw_n)
        # p @ [[c, s], [-s, c]] per contact (row-vector form, as the torch model)
        px = x[:, None] + (offsets[None, :, 0] * c[:, None] + offsets[None, :, 1] * -sn[:, None])
        py = y[:, None] + (offsets[None, :, 0] * sn[:, None] + offsets[None, :, 1] * c[:, None])
        zc = grid.height_xy(px, py)  # (B, 4)
        plane = zc @ fit
        mean, gx, gy = plane[:, 0], plane[:, 1], plane[:, 2]
        pitch_n = np.arctan(-gx)
        roll_n = np.arctan(gy * np.cos(pitch_n))
        return np.stack([x, y, mean + F32(self.ride_height), roll_n, pitch_n, yaw_n], axis=-1)


def _min_dot(a: np.ndarray, b: np.ndarray, ta: np.ndarray, tb: np.ndarray) -> np.ndarray:
    """Tangent (B, K) of ``minimum(a, b)`` (B,): split between equal arguments, as torch."""
    a_, b_ = a[:, None], b[:, None]
    return np.where(a_ == b_, F32(0.5) * (ta + tb), np.where(a_ < b_, ta, tb))


def _kinematics_dot(
    kin: Kinematics, state: np.ndarray, u: np.ndarray, grid: MapGrid, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`Kinematics.step` and its tangents (B, 2, 6) along e_v and e_ω (torch autograd's conventions)."""
    st = np.asarray(state, dtype=F32)
    B = u.shape[0]
    nxt = kin.step(st, u, grid, dt)
    r, beta = kin.robot, F32(kin.soft_sharpness)
    v, w = u[:, 0], u[:, 1]
    eye = np.broadcast_to(np.eye(2, dtype=F32), (B, 2, 2))
    tv, tw = eye[:, :, 0], eye[:, :, 1]

    def clip_dot(x, tx, lo, hi, tlo, thi):
        if kin.limit == "soft":
            s_lo = _sigmoid(beta * (x - lo))[:, None]
            s_hi = _sigmoid(beta * (x - hi))[:, None]
            return tlo + s_lo * (tx - tlo) - s_hi * (tx - thi)
        x_, lo_, hi_ = x[:, None], lo[:, None], hi[:, None]
        return tx * ((x_ >= lo_) & (x_ <= hi_)) + tlo * (x_ < lo_) + thi * (x_ > hi_)

    v_lim, w_lim = kin.limit_command(v, w)
    if kin.limit_speed:
        zero = np.zeros_like(tv)
        tv = clip_dot(v, tv, np.full_like(v, r.v_min), np.full_like(v, r.v_max), zero, zero)
    L = r.wheelbase
    k_lo, k_hi = F32(math.tan(r.steer_min) / L), F32(math.tan(r.steer_max) / L)
    a, b = v_lim * k_lo, v_lim * k_hi
    ta, tb = tv * k_lo, tv * k_hi
    tw = clip_dot(w, tw, np.minimum(a, b), np.maximum(a, b), _min_dot(a, b, ta, tb), -_min_dot(-a, -b, -ta, -tb))
    pitch, yaw = st[:, 4], st[:, 5]
    if kin.slope_projection:
        s, ts = v_lim * np.cos(pitch), tv * np.cos(pitch)[:, None]
    else:
        s, ts = v_lim, tv
    dpsi, tpsi = w_lim * F32(dt), tw * F32(dt)
    q = dpsi * F32(0.5 / math.pi)
    pq = _PI * q
    with np.errstate(invalid="ignore", divide="ignore"):
        sinc = np.where(q == 0, F32(1.0), np.sin(pq) / pq)
        dsinc = np.where(q == 0, F32(0.0), (pq * np.cos(pq) - np.sin(pq)) / (_PI * q * q))
    chord = s * F32(dt) * sinc
    tchord = ts * F32(dt) * sinc[:, None] + (s * F32(dt) * dsinc)[:, None] * tpsi * F32(0.5 / math.pi)
    mid = yaw + F32(0.5) * dpsi
    cm, sm = np.cos(mid)[:, None], np.sin(mid)[:, None]
    tx = tchord * cm - chord[:, None] * sm * F32(0.5) * tpsi
    ty = tchord * sm + chord[:, None] * cm * F32(0.5) * tpsi
    offsets, fit = kin._tables()
    ox, oy = offsets[:, 0], offsets[:, 1]
    yaw_n = nxt[:, 5]
    c, sn = np.cos(yaw_n)[:, None, None], np.sin(yaw_n)[:, None, None]
    tp = tpsi[:, :, None]
    tpx = tx[:, :, None] + (-ox * sn - oy * c) * tp  # (B, 2, 4)
    tpy = ty[:, :, None] + (ox * c - oy * sn) * tp
    px = nxt[:, 0, None] + (offsets[None, :, 0] * c[:, 0] + offsets[None, :, 1] * -sn[:, 0])
    py = nxt[:, 1, None] + (offsets[None, :, 0] * sn[:, 0] + offsets[None, :, 1] * c[:, 0])
    zc, dzx, dzy = grid.height_xy_slopes(px, py)
    tzc = dzx[:, None] * tpx + dzy[:, None] * tpy
    plane, tplane = zc @ fit, tzc @ fit
    gx, gy = plane[:, 1], plane[:, 2]
    pitch_n = nxt[:, 4]
    tpitch = -tplane[..., 1] / (F32(1.0) + gx * gx)[:, None]
    qq = gy * np.cos(pitch_n)
    tq = tplane[..., 2] * np.cos(pitch_n)[:, None] - (gy * np.sin(pitch_n))[:, None] * tpitch
    troll = tq / (F32(1.0) + qq * qq)[:, None]
    return nxt, np.stack([tx, ty, tplane[..., 0], troll, tpitch, tpsi], axis=-1)


def compose_body_step_dot(state: np.ndarray, d: np.ndarray, d_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`compose_body_step` and its tangents (B, K, 6) for ``d_dot`` (B, 6, K) = ∂d/∂u."""
    S = np.asarray(state, dtype=F32)
    c, s = np.cos(S[:, 5])[:, None], np.sin(S[:, 5])[:, None]
    t = np.swapaxes(np.asarray(d_dot, dtype=F32), 1, 2)  # (B, K, 6)
    tx = c * t[..., 0] - s * t[..., 1]
    ty = s * t[..., 0] + c * t[..., 1]
    return compose_body_step(S, d), np.stack([tx, ty, t[..., 5], t[..., 3], t[..., 4], t[..., 2]], axis=-1)


def compose_body_step(state: np.ndarray, d: np.ndarray) -> np.ndarray:
    """World states (B, 6) from states (B, 6) and the learned model's (Δx_b, Δy_b, Δψ, roll', pitch', Δz)."""
    S = np.asarray(state, dtype=F32)
    yaw = S[:, 5]
    c, s = np.cos(yaw), np.sin(yaw)
    x = S[:, 0] + c * d[:, 0] - s * d[:, 1]
    y = S[:, 1] + s * d[:, 0] + c * d[:, 1]
    return np.stack([x, y, S[:, 2] + d[:, 5], d[:, 3], d[:, 4], wrap_angle(yaw + d[:, 2])], axis=-1)
