"""Writing a robot's log as a ROS 1 or ROS 2 bag, with rosbags' own writers.

For tests, examples and tools that turn simulator drives into the bags a real
robot would record (:mod:`safefilter.bags.sim`): a :class:`RunLog` holds each
stream at its own stamps; :func:`write_bag` writes

* the map as ``grid_map_msgs/msg/GridMap`` (layer ``"elevation"``, column-major,
  optionally with a circular-buffer start index; :func:`~safefilter.bags.gridmap.gridmap_arrays`),
* the pose as ``nav_msgs/msg/Odometry`` or ``geometry_msgs/msg/PoseStamped``,
* the attitude as ``sensor_msgs/msg/Imu`` (orientation only),
* the commands as ``geometry_msgs/msg/Twist`` (stamped by the receive time) or ``TwistStamped``,

every message's receive time equal to its stamp. ``tamper`` may change a
message's serialized bytes (e.g. truncate them) to test readers.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from safefilter.bags.gridmap import gridmap_arrays
from safefilter.bags.msgtypes import base_typestore
from safefilter.bags.streams import GRID_MAP, IMU, ODOMETRY, POSE_STAMPED, TWIST, TWIST_STAMPED
from safefilter.errors import ConfigError, InputError
from safefilter.terrain.heightmap import HeightMap

__all__ = ["BagTopics", "RunLog", "write_bag", "quaternion_from_rpy"]


def quaternion_from_rpy(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """ROS (x, y, z, w) quaternion of R = Rz(yaw)·Ry(pitch)·Rx(roll) [rad]."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


@dataclass(frozen=True)
class BagTopics:
    """Topic names and message types :func:`write_bag` uses.

    Attributes
    ----------
    map, pose, imu, cmd : str
    executed : str
        Topic of :attr:`RunLog.executed` (written only when the log has it).
    pose_type : str
        ``nav_msgs/msg/Odometry`` or ``geometry_msgs/msg/PoseStamped``.
    cmd_type : str
        ``geometry_msgs/msg/Twist`` or ``geometry_msgs/msg/TwistStamped``.
    frame : str
        Frame id of maps and poses.
    """

    map: str = "/elevation_mapping/elevation_map"
    pose: str = "/odom"
    imu: str = "/imu/data"
    cmd: str = "/cmd_vel"
    executed: str = "/cmd_vel_executed"
    pose_type: str = ODOMETRY
    cmd_type: str = TWIST
    frame: str = "odom"

    def __post_init__(self) -> None:
        if self.pose_type not in (ODOMETRY, POSE_STAMPED):
            raise ConfigError(f"BagTopics.pose_type must be {ODOMETRY} or {POSE_STAMPED}, got {self.pose_type!r}")
        if self.cmd_type not in (TWIST, TWIST_STAMPED):
            raise ConfigError(f"BagTopics.cmd_type must be {TWIST} or {TWIST_STAMPED}, got {self.cmd_type!r}")


@dataclass
class RunLog:
    """A robot's streams, each at its own stamps [s] (see the module docstring).

    Attributes
    ----------
    map_times : array_like (M,)
    maps : list of HeightMap (M,)
    pose_times : array_like (P,)
    poses : array_like (P, 6)
        (x, y, z, roll, pitch, yaw) [m, rad].
    cmd_times : array_like (C,)
    cmds : array_like (C, 2)
        (v [m/s], ω [rad/s]) sent at each time.
    imu_times, imu : array_like (I,), (I, 3) or None
        (roll, pitch, yaw) [rad]; None writes no IMU topic.
    executed_times, executed : array_like or None
        Commands the robot executed, when they differ from ``cmds``.
    """

    map_times: Any
    maps: list[HeightMap]
    pose_times: Any
    poses: Any
    cmd_times: Any
    cmds: Any
    imu_times: Any = None
    imu: Any = None
    executed_times: Any = None
    executed: Any = None
    extra: dict = field(default_factory=dict)


def _ns(t: float) -> int:
    return int(round(float(t) * 1e9))


class _Builder:
    """Message objects of one typestore."""

    def __init__(self, store: Any, ros: str) -> None:
        self.T = store.types
        self.ros = ros

    def header(self, t: float, frame: str) -> Any:
        ns = _ns(t)
        stamp = self.T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        kw: dict[str, Any] = {"stamp": stamp, "frame_id": frame}
        if self.ros == "ros1":
            kw["seq"] = 0
        return self.T["std_msgs/msg/Header"](**kw)

    def pose(self, s: np.ndarray) -> Any:
        T = self.T
        q = quaternion_from_rpy(float(s[3]), float(s[4]), float(s[5]))
        return T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=float(s[0]), y=float(s[1]), z=float(s[2])),
            orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        )

    def vector3(self, x: float = 0.0, y: float = 0.0, z: float = 0.0) -> Any:
        return self.T["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))

    def twist(self, u: np.ndarray) -> Any:
        return self.T["geometry_msgs/msg/Twist"](linear=self.vector3(u[0]), angular=self.vector3(z=u[1]))

    def odometry(self, t: float, s: np.ndarray, frame: str) -> Any:
        T = self.T
        cov = np.zeros(36)
        return T["nav_msgs/msg/Odometry"](
            header=self.header(t, frame),
            child_frame_id="base_link",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=self.pose(s), covariance=cov),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=self.twist(np.zeros(2)), covariance=cov),
        )

    def pose_stamped(self, t: float, s: np.ndarray, frame: str) -> Any:
        return self.T["geometry_msgs/msg/PoseStamped"](header=self.header(t, frame), pose=self.pose(s))

    def imu(self, t: float, rpy: np.ndarray) -> Any:
        T = self.T
        q = quaternion_from_rpy(float(rpy[0]), float(rpy[1]), float(rpy[2]))
        cov = np.zeros(9)
        return T["sensor_msgs/msg/Imu"](
            header=self.header(t, "imu_link"),
            orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
            orientation_covariance=cov,
            angular_velocity=self.vector3(),
            angular_velocity_covariance=cov,
            linear_acceleration=self.vector3(z=9.81),
            linear_acceleration_covariance=cov,
        )

    def twist_stamped(self, t: float, u: np.ndarray) -> Any:
        return self.T["geometry_msgs/msg/TwistStamped"](header=self.header(t, "base_link"), twist=self.twist(u))

    def grid_map(self, t: float, hm: HeightMap, frame: str, start: tuple[int, int]) -> Any:
        T = self.T
        data, geo, (nx, ny) = gridmap_arrays(hm, start=start)
        dim = T["std_msgs/msg/MultiArrayDimension"]
        layout = T["std_msgs/msg/MultiArrayLayout"](
            dim=[dim(label="column_index", size=ny, stride=nx * ny), dim(label="row_index", size=nx, stride=nx)],
            data_offset=0,
        )
        pose = T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=geo.center[0], y=geo.center[1], z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        )
        info_kw: dict[str, Any] = {
            "resolution": geo.resolution,
            "length_x": geo.length_x,
            "length_y": geo.length_y,
            "pose": pose,
        }
        msg_kw: dict[str, Any] = {
            "layers": ["elevation"],
            "basic_layers": ["elevation"],
            "data": [T["std_msgs/msg/Float32MultiArray"](layout=layout, data=data)],
            "outer_start_index": int(start[0]),
            "inner_start_index": int(start[1]),
        }
        if self.ros == "ros1":
            info_kw["header"] = self.header(t, frame)
        else:
            msg_kw["header"] = self.header(t, frame)
        return T[GRID_MAP](info=T["grid_map_msgs/msg/GridMapInfo"](**info_kw), **msg_kw)


def _check(times: Any, values: Any, cols: int, what: str) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(times, dtype=np.float64).reshape(-1)
    v = np.asarray(values, dtype=np.float64).reshape(t.size, -1) if t.size else np.zeros((0, cols))
    if v.shape[1] != cols:
        raise InputError(f"{what} must have {cols} columns, got {v.shape}")
    return t, v


def write_bag(
    path: str | Path,
    log: RunLog,
    *,
    ros: str = "ros1",
    topics: BagTopics | None = None,
    map_start: tuple[int, int] = (0, 0),
    embed_definitions: bool = True,
    tamper: Callable[[str, int, bytes], bytes] | None = None,
    restamp: Callable[[str, int, float], float] | None = None,
) -> Path:
    """Write ``log`` as a bag (module docstring).

    Parameters
    ----------
    path : str or Path
        ROS 1: a ``.bag`` file; ROS 2: a folder (must not exist).
    log : RunLog
    ros : {"ros1", "ros2"}
    topics : BagTopics, optional
    map_start : (int, int)
        Circular-buffer start index of every map.
    embed_definitions : bool
        ROS 2 only: False writes the grid_map connection without its definition (as bags recorded
        before ROS 2 Iron are), so that a reader must bring its own.
    tamper : callable ``(stream, index, raw) -> raw``, optional
        Change the serialized bytes of a message (stream ``"map"``, ``"pose"``, ``"imu"``, ``"cmd"``,
        ``"executed"``; index within that stream).
    restamp : callable ``(stream, index, time) -> header time``, optional
        The header stamp [s] of a message (its receive time stays ``time``), e.g. to write a
        clock reset or out-of-order stamps.

    Returns
    -------
    Path
    """
    topics = BagTopics() if topics is None else topics
    path = Path(path)
    store = base_typestore(ros)
    build = _Builder(store, ros)

    def stamp(stream: str, i: int, t: float) -> float:
        return float(t) if restamp is None else float(restamp(stream, i, float(t)))

    items: list[tuple[int, str, int, Any, str]] = []  # (time ns, stream, index, message, type)
    mt = np.asarray(log.map_times, dtype=np.float64).reshape(-1)
    if mt.size != len(log.maps):
        raise InputError(f"{mt.size} map times for {len(log.maps)} maps")
    for i, (t, hm) in enumerate(zip(mt, log.maps)):
        msg = build.grid_map(stamp("map", i, t), hm, topics.frame, map_start)
        items.append((_ns(t), "map", i, msg, GRID_MAP))
    pt, pv = _check(log.pose_times, log.poses, 6, "poses")
    for i, (t, s) in enumerate(zip(pt, pv)):
        h = stamp("pose", i, t)
        msg = (
            build.odometry(h, s, topics.frame)
            if topics.pose_type == ODOMETRY
            else build.pose_stamped(h, s, topics.frame)
        )
        items.append((_ns(t), "pose", i, msg, topics.pose_type))
    if log.imu is not None:
        it, iv = _check(log.imu_times, log.imu, 3, "imu")
        for i, (t, a) in enumerate(zip(it, iv)):
            items.append((_ns(t), "imu", i, build.imu(stamp("imu", i, t), a), IMU))
    streams: list[tuple[str, Any, Any]] = [("cmd", log.cmd_times, log.cmds)]
    if log.executed is not None:
        streams.append(("executed", log.executed_times, log.executed))
    for name, times, values in streams:
        ct, cv = _check(times, values, 2, name)
        for i, (t, u) in enumerate(zip(ct, cv)):
            msg = build.twist(u) if topics.cmd_type == TWIST else build.twist_stamped(stamp(name, i, t), u)
            items.append((_ns(t), name, i, msg, topics.cmd_type))
    topic_of = {
        "map": topics.map,
        "pose": topics.pose,
        "imu": topics.imu,
        "cmd": topics.cmd,
        "executed": topics.executed,
    }
    order = sorted(range(len(items)), key=lambda k: (items[k][0], k))
    serialize = store.serialize_ros1 if ros == "ros1" else store.serialize_cdr
    with _writer(path, ros) as writer:
        conns: dict[str, Any] = {}
        for name in dict.fromkeys(it[1] for it in items):
            msgtype = next(it[4] for it in items if it[1] == name)
            conns[name] = _connection(writer, ros, store, topic_of[name], msgtype, embed_definitions)
        for k in order:
            t_ns, name, i, msg, msgtype = items[k]
            raw = bytes(serialize(msg, msgtype))
            if tamper is not None:
                raw = tamper(name, i, raw)
            writer.write(conns[name], max(t_ns, 0), raw)
    return path


def _writer(path: Path, ros: str) -> Any:
    if ros == "ros1":
        from rosbags.rosbag1 import Writer as Writer1

        return Writer1(path)
    if ros != "ros2":
        raise ConfigError(f"ros must be 'ros1' or 'ros2', got {ros!r}")
    from rosbags.rosbag2 import Writer as Writer2

    return Writer2(path, version=Writer2.VERSION_LATEST)


def _connection(writer: Any, ros: str, store: Any, topic: str, msgtype: str, embed: bool) -> Any:
    if ros == "ros2" and not embed and msgtype == GRID_MAP:
        return writer.add_connection(topic, msgtype, msgdef="", rihs01=store.hash_rihs01(msgtype))
    return writer.add_connection(topic, msgtype, typestore=store)
