"""Analytic barriers that supply their own numpy gradient, and the unicycle model they use.

The unicycle (state ``(x [m], y [m], θ [rad])``, command ``u = (v [m/s], ω [rad/s])``)
moves by one explicit Euler step of ``dt`` [s]::

    x' = x + dt·v·cos θ,   y' = y + dt·v·sin θ,   θ' = θ + dt·ω

:class:`UnicycleCircleBarrier` keeps the robot out of a disc. With the Euler
step the next *position* does not depend on ω, so a barrier on the position
alone could only slow the robot down (and it would stall in front of the
obstacle). The barrier therefore watches a look-ahead point ``l`` [m] ahead of
the robot, ``q = p + l·(cos θ, sin θ)``, and asks ``‖q − c‖ ≥ r + l``; since
``‖p − c‖ ≥ ‖q − c‖ − l``, that keeps the robot's centre at least ``r`` from
the centre ``c``. The next-state value depends on ω through θ', so the filter
can steer around the obstacle, and it is nonlinear in ω (the filter's
re-linearization loop handles that).

The module also holds the unicycle model and the small go-to-goal controller
that the demo loop (:func:`safefilter.loop.unicycle.simulate_unicycle`, used by
``examples/unicycle_obstacle.py`` and ``safefilter demo``) drives.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from safefilter.barriers.base import GradientBarrier
from safefilter.barriers.linearization import Linearization
from safefilter.errors import ConfigError, InputError

__all__ = [
    "UnicycleCircleBarrier",
    "unicycle_step",
    "go_to_goal",
]


def _state3(obs: Any) -> tuple[float, float, float]:
    """(x, y, θ) floats from a single unicycle state."""
    if type(obs) is np.ndarray and obs.shape == (3,):
        x, y, th = obs.tolist()
        return x, y, th
    a = np.asarray(obs, dtype=np.float64)
    if a.shape != (3,):
        raise InputError(f"a unicycle state must have shape (3,) = (x, y, theta), got {a.shape}")
    x, y, th = a.tolist()
    return x, y, th


def _states(obs: Any) -> np.ndarray:
    """Unicycle state(s) as float64 (3,) or (B, 3)."""
    a = np.asarray(obs, dtype=np.float64)
    if a.ndim not in (1, 2) or a.shape[-1] != 3:
        raise InputError(f"unicycle states must have shape (3,) or (B, 3), got {a.shape}")
    return a


class UnicycleCircleBarrier(GradientBarrier):
    """Distance barrier of a unicycle's look-ahead point to a circular obstacle.

    ``h(state) = ‖q − c‖² − (r + l)²`` with the look-ahead point
    ``q = (x, y) + l·(cos θ, sin θ)`` [m²]; ``h_next`` is ``h`` at the Euler
    step of the command. Value and gradient are computed in closed form
    (plain Python floats for one robot, numpy for batches); :meth:`h_next` is the
    same formula in torch (used for checks and by the autograd comparison).

    Parameters
    ----------
    center : (2,) array_like
        Obstacle centre ``c`` [m].
    radius : float
        Distance [m] the robot's centre must keep from ``c`` (obstacle radius
        plus the robot's own radius and any margin), > 0.
    dt : float
        Time step of the Euler prediction [s], > 0.
    lookahead : float
        Look-ahead distance ``l`` [m], > 0 (with 0 the barrier cannot steer).
    gamma : float
        γ ∈ (0, 1].
    name : str

    Notes
    -----
    ``obs`` is one state ``(x, y, θ)`` of shape (3,) or the states of B robots,
    shape (B, 3) (then ``h_now`` returns (B,) and batch commands pair row by row).
    """

    def __init__(
        self,
        center: Any,
        radius: float,
        *,
        dt: float,
        lookahead: float = 0.2,
        gamma: float = 0.2,
        name: str = "obstacle",
    ) -> None:
        super().__init__(name=name, gamma=gamma)
        c = np.asarray(center, dtype=np.float64)
        if c.shape != (2,) or not np.isfinite(c).all():
            raise ConfigError(f"barrier {name!r}: center must be 2 finite numbers, got {center!r}")
        for label, val in (("radius", radius), ("dt", dt), ("lookahead", lookahead)):
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
                raise ConfigError(f"barrier {name!r}: {label} must be a positive number, got {val!r}")
        self.center = c
        self.radius = float(radius)
        self.dt = float(dt)
        self.lookahead = float(lookahead)
        self._cx, self._cy = c.tolist()
        self._R2 = (self.radius + self.lookahead) ** 2

    # -- torch reference (the protocol's h_next) ---------------------------------------
    def h_now(self, obs: Any) -> float | np.ndarray:
        if type(obs) is np.ndarray and obs.ndim == 2:
            s = _states(obs)
            qx = s[:, 0] + self.lookahead * np.cos(s[:, 2]) - self._cx
            qy = s[:, 1] + self.lookahead * np.sin(s[:, 2]) - self._cy
            return qx * qx + qy * qy - self._R2
        x, y, th = _state3(obs)
        qx = x + self.lookahead * math.cos(th) - self._cx
        qy = y + self.lookahead * math.sin(th) - self._cy
        return qx * qx + qy * qy - self._R2

    def h_next(self, obs: Any, u: torch.Tensor) -> torch.Tensor:
        s = torch.as_tensor(_states(obs), dtype=u.dtype)
        x, y, th = s[..., 0], s[..., 1], s[..., 2]
        v, w = u[..., 0], u[..., 1]
        th1 = th + self.dt * w
        qx = x + self.dt * v * torch.cos(th) + self.lookahead * torch.cos(th1) - self._cx
        qy = y + self.dt * v * torch.sin(th) + self.lookahead * torch.sin(th1) - self._cy
        return qx * qx + qy * qy - self._R2

    # -- closed-form fast path ---------------------------------------------------------
    def linearize(self, obs: Any, u0: np.ndarray) -> Linearization:
        x, y, th = _state3(obs)
        v, w = u0.tolist()
        dt, l = self.dt, self.lookahead
        c, s = math.cos(th), math.sin(th)
        th1 = th + dt * w
        c1, s1 = math.cos(th1), math.sin(th1)
        qx = x + dt * v * c + l * c1 - self._cx
        qy = y + dt * v * s + l * s1 - self._cy
        dv = 2.0 * dt * (qx * c + qy * s)
        dw = 2.0 * l * dt * (qy * c1 - qx * s1)
        return Linearization(qx * qx + qy * qy - self._R2, np.array((dv, dw)))

    def evaluate_next(self, obs: Any, u: np.ndarray) -> float | np.ndarray:
        if u.ndim == 2:
            return self._batch(obs, u, gradient=False)[0]
        x, y, th = _state3(obs)
        v, w = u.tolist()
        dt, l = self.dt, self.lookahead
        th1 = th + dt * w
        qx = x + dt * v * math.cos(th) + l * math.cos(th1) - self._cx
        qy = y + dt * v * math.sin(th) + l * math.sin(th1) - self._cy
        return qx * qx + qy * qy - self._R2

    def linearize_batch(self, obs: Any, U0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h, dv, dw = self._batch(obs, U0)
        G = np.empty((h.shape[0], 2))
        G[:, 0], G[:, 1] = dv, dw
        return h, G

    def _batch(
        self, obs: Any, U: np.ndarray, *, gradient: bool = True
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """Values and (with ``gradient``) the two partial derivatives at the commands U (B, n)."""
        st = _states(obs)
        x, y, th = st[..., 0], st[..., 1], st[..., 2]
        v, w = U[:, 0], U[:, 1]
        dt, l = self.dt, self.lookahead
        c, s = np.cos(th), np.sin(th)
        th1 = th + dt * w
        c1, s1 = np.cos(th1), np.sin(th1)
        qx = x + dt * v * c + l * c1 - self._cx
        qy = y + dt * v * s + l * s1 - self._cy
        h = qx * qx + qy * qy - self._R2
        if not gradient:
            return h, None, None
        return h, 2.0 * dt * (qx * c + qy * s), 2.0 * l * dt * (qy * c1 - qx * s1)


# ----------------------------------------------------------------------------------
# The unicycle demo: model and nominal controller (the loop: safefilter.loop.unicycle)
# ----------------------------------------------------------------------------------
def unicycle_step(state: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """One Euler step of the unicycle: state (3,) [m, m, rad], u (2,) [m/s, rad/s], dt [s]."""
    x, y, th = state
    v, w = u
    return np.array((x + dt * v * math.cos(th), y + dt * v * math.sin(th), th + dt * w))


def go_to_goal(
    state: np.ndarray,
    goal: np.ndarray,
    *,
    k_v: float = 1.0,
    k_w: float = 3.0,
    v_max: float = 1.0,
) -> np.ndarray:
    """Proportional go-to-goal command ``(v [m/s], ω [rad/s])`` that ignores obstacles.

    ``v = min(k_v·d, v_max)·max(cos e, 0)`` and ``ω = k_w·e``, where ``d`` is the
    distance to the goal and ``e`` the heading error wrapped to (−π, π].
    """
    x, y, th = state
    dx, dy = goal[0] - x, goal[1] - y
    err = math.atan2(dy, dx) - th
    err = math.atan2(math.sin(err), math.cos(err))
    v = min(k_v * math.hypot(dx, dy), v_max) * max(math.cos(err), 0.0)
    return np.array((v, k_w * err))
