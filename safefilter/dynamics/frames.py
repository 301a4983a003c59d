"""Orientation conventions shared by the kinodynamic model and the MuJoCo world.

Convention
----------
World frame: x forward (at yaw 0), y left, z up (ROS REP-103). The robot's
orientation is given as roll, pitch, yaw [rad] in the **ZYX intrinsic**
(yaw-pitch-roll) order::

    R = Rz(yaw) · Ry(pitch) · Rx(roll)

whose columns are the body x (forward), y (left) and z (up) axes expressed in
the world frame. With this convention

* **positive yaw** turns the nose to the left (counter-clockwise seen from above);
* **positive pitch** rotates about +y and puts the nose **down**
  (climbing a slope gives a *negative* pitch);
* **positive roll** rotates about +x and lifts the **left** side
  (the right side is lower).

Every function here accepts either ``torch.Tensor`` (and then returns tensors
and is differentiable) or anything ``numpy.asarray`` takes (and then returns
NumPy arrays), so the physics side, which works in NumPy, and the model side,
which works in torch, use the same code. MuJoCo users: ``data.xmat[body]``
is the row-major rotation matrix, i.e. ``rpy_from_rotation_matrix(
data.xmat[body].reshape(3, 3))``; ``data.xquat[body]`` is a (w, x, y, z)
quaternion, i.e. ``rpy_from_quaternion(data.xquat[body])``.

Limits: at pitch = ±π/2 (gimbal lock) roll and yaw are not separable; the
inverse then returns roll = atan2(R21, R22) of whatever is left, which is
numerically arbitrary.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from safefilter.errors import InputError

__all__ = [
    "rotation_matrix_from_rpy",
    "rpy_from_rotation_matrix",
    "rpy_from_quaternion",
    "tilt_from_rpy",
]


def _as_array(x: Any) -> torch.Tensor | np.ndarray:
    if isinstance(x, torch.Tensor):
        return x
    return np.asarray(x, dtype=np.float64)


def _stack(items: list, dim: int):
    if isinstance(items[0], torch.Tensor):
        return torch.stack(items, dim)
    return np.stack(items, dim)


def _ns(x: torch.Tensor | np.ndarray):
    """The array namespace (torch or numpy) that works on ``x``."""
    return torch if isinstance(x, torch.Tensor) else np


def rotation_matrix_from_rpy(roll: Any, pitch: Any, yaw: Any):
    """Rotation matrix R = Rz(yaw) Ry(pitch) Rx(roll).

    Parameters
    ----------
    roll, pitch, yaw : tensor or array_like, broadcastable shapes (...)
        Angles [rad]. If any is a ``torch.Tensor`` all are converted to tensors.

    Returns
    -------
    R : same kind as the input, shape (..., 3, 3)
        Body axes (columns) in the world frame.
    """
    if any(isinstance(a, torch.Tensor) for a in (roll, pitch, yaw)):
        ref = next(a for a in (roll, pitch, yaw) if isinstance(a, torch.Tensor))
        roll, pitch, yaw = (torch.as_tensor(a, dtype=ref.dtype, device=ref.device) for a in (roll, pitch, yaw))
        roll, pitch, yaw = torch.broadcast_tensors(roll, pitch, yaw)
    else:
        roll, pitch, yaw = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (roll, pitch, yaw)))
    xp = _ns(roll)
    cr, sr = xp.cos(roll), xp.sin(roll)
    cp, sp = xp.cos(pitch), xp.sin(pitch)
    cy, sy = xp.cos(yaw), xp.sin(yaw)
    rows = [
        _stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
        _stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
        _stack([-sp, cp * sr, cp * cr], -1),
    ]
    return _stack(rows, -2)


def rpy_from_rotation_matrix(R: Any):
    """Roll, pitch, yaw [rad] of a rotation matrix (inverse of :func:`rotation_matrix_from_rpy`).

    Parameters
    ----------
    R : tensor or array_like, shape (..., 3, 3)

    Returns
    -------
    rpy : same kind as the input, shape (..., 3)
        (roll, pitch, yaw) with roll, yaw ∈ (−π, π] and pitch ∈ [−π/2, π/2].
    """
    R = _as_array(R)
    if R.shape[-2:] != (3, 3):
        raise InputError(f"rotation matrix must have shape (..., 3, 3), got {tuple(R.shape)}")
    xp = _ns(R)
    yaw = xp.arctan2(R[..., 1, 0], R[..., 0, 0])
    pitch = xp.arctan2(-R[..., 2, 0], xp.sqrt(R[..., 0, 0] ** 2 + R[..., 1, 0] ** 2))
    roll = xp.arctan2(R[..., 2, 1], R[..., 2, 2])
    return _stack([roll, pitch, yaw], -1)


def rpy_from_quaternion(q: Any):
    """Roll, pitch, yaw [rad] of a unit quaternion in MuJoCo's (w, x, y, z) order.

    Parameters
    ----------
    q : tensor or array_like, shape (..., 4)
        Normalised internally (any non-zero scale is accepted).

    Returns
    -------
    rpy : same kind as the input, shape (..., 3)
    """
    q = _as_array(q)
    if q.shape[-1] != 4:
        raise InputError(f"quaternion must have shape (..., 4) in (w, x, y, z) order, got {tuple(q.shape)}")
    xp = _ns(q)
    norm = xp.sqrt((q * q).sum(-1, keepdims=True)) if xp is np else q.norm(dim=-1, keepdim=True)
    q = q / norm
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = _stack(
        [
            _stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            _stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            _stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )
    return rpy_from_rotation_matrix(R)


def tilt_from_rpy(roll: Any, pitch: Any):
    """Angle between the body z axis and world up [rad]: acos(cos(roll)·cos(pitch)).

    Independent of yaw; useful for rollover tests that look at the total tilt.
    In torch the gradient is infinite at zero tilt (acos at 1); use roll and
    pitch themselves where a gradient is needed.
    """
    if isinstance(roll, torch.Tensor) or isinstance(pitch, torch.Tensor):
        ref = roll if isinstance(roll, torch.Tensor) else pitch
        roll = torch.as_tensor(roll, dtype=ref.dtype, device=ref.device)
        pitch = torch.as_tensor(pitch, dtype=ref.dtype, device=ref.device)
        return torch.arccos(torch.clamp(torch.cos(roll) * torch.cos(pitch), -1.0, 1.0))
    c = np.cos(np.asarray(roll, dtype=np.float64)) * np.cos(np.asarray(pitch, dtype=np.float64))
    return np.arccos(np.clip(c, -1.0, 1.0))
