"""How a bag is read and put on the control grid: :class:`ReadConfig` (shared by import and replay)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

from safefilter.errors import ConfigError

__all__ = ["ReadConfig", "ATTITUDE_SOURCES", "CLOCKS", "ON_BROKEN"]

ATTITUDE_SOURCES = ("auto", "imu", "pose")
"""Where roll and pitch come from: ``"auto"`` (the IMU when the bag has one, else the pose)."""

CLOCKS = ("header", "bag")
"""Which stamp orders and synchronizes messages: the header's (default; messages without a
header, e.g. ``Twist``, use the receive time) or the bag's receive time for every topic."""

ON_BROKEN = ("raise", "skip")
"""A message that does not deserialize: stop there and raise (keeping what came before), or drop it and go on."""


@dataclass(frozen=True)
class ReadConfig:
    """Topics, clocks and tolerances of reading one bag.

    Attributes
    ----------
    map_topic, pose_topic, imu_topic, cmd_topic : str or None
        Topic of each stream (:data:`~safefilter.bags.streams.STREAMS`); None finds the one topic of an
        accepted type (an error names the candidates when there are several).
    executed_topic : str or None
        Commands the robot actually executed (e.g. the output of a safety layer or a mux), when they
        differ from ``cmd_topic``: the labels' command in effect and a replay's last command come from it.
        None: the robot executed ``cmd_topic``.
    layer : str
        The grid_map layer holding heights.
    control_rate : float
        [Hz] The grid the messages are synchronized to (the simulator's is 10 Hz).
    attitude : str
        A key of :data:`ATTITUDE_SOURCES`.
    clock : str
        A key of :data:`CLOCKS`.
    max_pose_gap : float
        [s] A pose (or IMU) value at an instant is interpolated between the samples around it;
        they may be at most this far apart (a sample exactly at the instant is used as is).
    max_map_age : float
        [s] An instant uses the latest map stamped at or before it, at most this old.
    cmd_timeout : float
        [s] A command older than this is taken as zero (a robot's base stops on a command timeout).
    clock_jump : float
        [s] A stamp earlier than the previous one on its topic by less than this is an out-of-order
        message (dropped, counted); by more, the clock was reset (:class:`~safefilter.bags.errors.ClockError`).
    on_broken : str
        A key of :data:`ON_BROKEN`.
    allow_frame_mismatch : bool
        Accept maps and poses in frames of different names (no tf is read: they are then assumed to be
        the same frame). False raises.
    z_offset : float
        [m] Added to the pose's z. Patch heights are taken relative to it, and the simulator's robot z
        is its chassis origin at wheel-centre height: a pose of a frame on the ground (e.g.
        ``base_footprint``) needs + the wheel radius (0.06 m for the V4W).
    start_s, end_s : float or None
        Import only this window, relative to the bag's first message [s].
    map_cache_mb : float
        Maps kept in memory after the first pass [MiB]; beyond it the maps are read a second time.
    """

    map_topic: str | None = None
    pose_topic: str | None = None
    imu_topic: str | None = None
    cmd_topic: str | None = None
    executed_topic: str | None = None
    layer: str = "elevation"
    control_rate: float = 10.0
    attitude: str = "auto"
    clock: str = "header"
    max_pose_gap: float = 0.25
    max_map_age: float = 1.0
    cmd_timeout: float = 0.5
    clock_jump: float = 0.5
    on_broken: str = "raise"
    allow_frame_mismatch: bool = False
    z_offset: float = 0.0
    start_s: float | None = None
    end_s: float | None = None
    map_cache_mb: float = 256.0

    def __post_init__(self) -> None:
        for name in ("map_topic", "pose_topic", "imu_topic", "cmd_topic", "executed_topic"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, str) or not v):
                raise ConfigError(f"ReadConfig.{name} must be a topic name or None, got {v!r}")
        if not isinstance(self.layer, str) or not self.layer:
            raise ConfigError(f"ReadConfig.layer must be a layer name, got {self.layer!r}")
        for name, allowed in (("attitude", ATTITUDE_SOURCES), ("clock", CLOCKS), ("on_broken", ON_BROKEN)):
            if getattr(self, name) not in allowed:
                raise ConfigError(f"ReadConfig.{name} must be one of {allowed}, got {getattr(self, name)!r}")
        for name in ("control_rate", "max_pose_gap", "max_map_age", "cmd_timeout", "clock_jump", "map_cache_mb"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ConfigError(f"ReadConfig.{name} must be a positive number, got {v!r}")
        if (
            isinstance(self.z_offset, bool)
            or not isinstance(self.z_offset, (int, float))
            or not math.isfinite(self.z_offset)
        ):
            raise ConfigError(f"ReadConfig.z_offset must be a height [m], got {self.z_offset!r}")
        for name in ("start_s", "end_s"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)):
                raise ConfigError(f"ReadConfig.{name} must be a time [s] or None, got {v!r}")
        if self.start_s is not None and self.end_s is not None and self.end_s <= self.start_s:
            raise ConfigError(f"ReadConfig.end_s ({self.end_s}) must be after start_s ({self.start_s})")

    @property
    def period_ns(self) -> float:
        """Control period [ns]."""
        return 1e9 / self.control_rate

    def topic(self, stream: str) -> str | None:
        """The topic asked for ``stream`` (None: find it by type)."""
        return getattr(self, f"{stream}_topic")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return asdict(self)
