"""What the importer reads from a bag: the kinds of stream, the message types each accepts, and their decoders.

=========  ==================================================  ========  ==========================================
stream     accepted types (auto-detection prefers the first)   needed    value per message
=========  ==================================================  ========  ==========================================
``map``    ``grid_map_msgs/msg/GridMap``                       yes       a :class:`~safefilter.terrain.HeightMap`
``pose``   ``nav_msgs/msg/Odometry``,                          yes       (x, y, z [m], roll, pitch, yaw [rad])
           ``geometry_msgs/msg/PoseStamped``,
           ``geometry_msgs/msg/PoseWithCovarianceStamped``
``imu``    ``sensor_msgs/msg/Imu``                             no        (roll, pitch, yaw [rad]) of its orientation
``cmd``    ``geometry_msgs/msg/Twist``,                        yes       (v = linear.x [m/s], ω = angular.z [rad/s])
           ``geometry_msgs/msg/TwistStamped``
=========  ==================================================  ========  ==========================================

(:data:`STREAMS`, and :data:`DECODERS` by message type: add a type by adding an
entry to both.) Every decoder returns ``(header stamp [ns] or None, frame id or
None, value)``; a message without a header (``Twist``) is stamped with the
bag's receive time by the reader.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from safefilter.bags.errors import BrokenMessageError
from safefilter.bags.gridmap import heightmap_from_gridmap, yaw_of_quaternion

__all__ = ["StreamKind", "STREAMS", "DECODERS", "Decoded", "stamp_ns", "decode"]

GRID_MAP = "grid_map_msgs/msg/GridMap"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_COV_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
IMU = "sensor_msgs/msg/Imu"
TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"


@dataclass(frozen=True)
class StreamKind:
    """One kind of stream the importer reads.

    Attributes
    ----------
    name : str
    msgtypes : tuple of str
        Accepted message types (rosbags names), the preferred first.
    required : bool
        An import needs it (the IMU is optional: attitude can come from the pose).
    what : str
        Words for messages.
    """

    name: str
    msgtypes: tuple[str, ...]
    required: bool
    what: str


STREAMS: dict[str, StreamKind] = {
    "map": StreamKind("map", (GRID_MAP,), True, "elevation map"),
    "pose": StreamKind("pose", (ODOMETRY, POSE_STAMPED, POSE_COV_STAMPED), True, "robot pose"),
    "imu": StreamKind("imu", (IMU,), False, "IMU attitude"),
    "cmd": StreamKind("cmd", (TWIST, TWIST_STAMPED), True, "velocity command"),
}
"""The streams by name (module docstring)."""

Decoded = tuple[int | None, str | None, Any]
"""``(header stamp [ns] or None, frame id or None, value)``."""


def stamp_ns(header: Any) -> int:
    """A ROS header's stamp in integer nanoseconds."""
    st = header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


def _finite(values: np.ndarray, where: str) -> np.ndarray:
    if not np.isfinite(values).all():
        raise BrokenMessageError(f"{where}: non-finite values {values.tolist()}")
    return values


def _rpy(q: Any, where: str) -> tuple[float, float, float]:
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    if not all(math.isfinite(v) for v in (x, y, z, w)) or x * x + y * y + z * z + w * w < 1e-12:
        raise BrokenMessageError(f"{where}: orientation quaternion {(x, y, z, w)} is not a rotation")
    return yaw_of_quaternion(x, y, z, w)


def _pose_value(pose: Any, where: str) -> np.ndarray:
    p = pose.position
    return _finite(np.array([float(p.x), float(p.y), float(p.z), *_rpy(pose.orientation, where)]), where)


def _odometry(msg: Any, where: str, layer: str) -> Decoded:
    return stamp_ns(msg.header), str(msg.header.frame_id), _pose_value(msg.pose.pose, where)


def _pose_stamped(msg: Any, where: str, layer: str) -> Decoded:
    return stamp_ns(msg.header), str(msg.header.frame_id), _pose_value(msg.pose, where)


def _pose_cov_stamped(msg: Any, where: str, layer: str) -> Decoded:
    return stamp_ns(msg.header), str(msg.header.frame_id), _pose_value(msg.pose.pose, where)


def _imu(msg: Any, where: str, layer: str) -> Decoded:
    cov = np.asarray(msg.orientation_covariance, dtype=np.float64).reshape(-1)
    if cov.size and cov[0] == -1.0:  # REP 145: no orientation estimate
        raise BrokenMessageError(f"{where}: the IMU reports no orientation (orientation_covariance[0] = -1)")
    return stamp_ns(msg.header), str(msg.header.frame_id), _finite(np.array(_rpy(msg.orientation, where)), where)


def _twist_value(t: Any, where: str) -> np.ndarray:
    return _finite(np.array([float(t.linear.x), float(t.angular.z)]), where)


def _twist(msg: Any, where: str, layer: str) -> Decoded:
    return None, None, _twist_value(msg, where)


def _twist_stamped(msg: Any, where: str, layer: str) -> Decoded:
    return stamp_ns(msg.header), str(msg.header.frame_id), _twist_value(msg.twist, where)


def _grid_map(msg: Any, where: str, layer: str) -> Decoded:
    header = msg.header if hasattr(msg, "header") else msg.info.header  # ROS 2 / ROS 1 layout
    return stamp_ns(header), str(header.frame_id), heightmap_from_gridmap(msg, layer, where=where)


DECODERS: dict[str, Callable[[Any, str, str], Decoded]] = {
    ODOMETRY: _odometry,
    POSE_STAMPED: _pose_stamped,
    POSE_COV_STAMPED: _pose_cov_stamped,
    IMU: _imu,
    TWIST: _twist,
    TWIST_STAMPED: _twist_stamped,
    GRID_MAP: _grid_map,
}
"""Message type → ``decode(msg, where, layer) -> Decoded`` (module docstring)."""


def decode(msgtype: str, msg: Any, *, where: str, layer: str = "elevation") -> Decoded:
    """Decode one deserialized message of a type in :data:`DECODERS`."""
    return DECODERS[msgtype](msg, where, layer)
