"""What an import kept, dropped and why: :class:`ImportReport`.

Three things get dropped, each counted and explained:

* **messages** (:class:`TopicReport`): out-of-order or repeated stamps on a
  topic (a message not later than the one before it, by less than the allowed
  clock jump), broken messages skipped with ``on_broken="skip"``;
* **control instants** (:class:`Gap`): instants of the control grid without
  the data a sample needs — no pose (or IMU) sample within ``max_pose_gap``
  around it, no map yet or a map older than ``max_map_age`` — grouped into
  runs of consecutive instants with one reason;
* **samples**: instants whose label is not certain (censored by the end of a
  segment: :mod:`safefilter.data.labels`), counted per segment.

Topics the import looked for but did not use (an optional IMU, say) are listed in
``notes``. The report is JSON-ready (:meth:`ImportReport.to_dict`) and prints
as a few lines (:meth:`ImportReport.summary`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

__all__ = ["TopicReport", "Gap", "Segment", "ImportReport", "GAP_REASONS"]

GAP_REASONS: dict[str, str] = {
    "pose": "no pose sample within max_pose_gap around the instant",
    "imu": "no IMU sample within max_pose_gap around the instant",
    "no_map": "no map published yet",
    "map_age": "the latest map is older than max_map_age",
}
"""Why a control instant was dropped (:attr:`Gap.reason`)."""


@dataclass
class TopicReport:
    """One topic the import read.

    Attributes
    ----------
    stream : str
        Which stream (:data:`~safefilter.bags.streams.STREAMS`) it fed.
    topic, msgtype : str
    messages : int
        Messages read.
    kept : int
        Messages used (stamps in order, decoded).
    out_of_order : int
        Dropped: stamp not later than the previous kept one (by less than ``clock_jump``).
    broken : int
        Dropped: did not deserialize / decode (only with ``on_broken="skip"``).
    clock : str
        Which stamp orders it: ``"header"`` or ``"bag"`` (receive time).
    first_s, last_s : float or None
        First and last kept stamp, relative to the bag's start [s].
    frame : str or None
        The header's frame id (of the first message).
    """

    stream: str
    topic: str
    msgtype: str
    messages: int = 0
    kept: int = 0
    out_of_order: int = 0
    broken: int = 0
    clock: str = "header"
    first_s: float | None = None
    last_s: float | None = None
    frame: str | None = None


@dataclass(frozen=True)
class Gap:
    """A run of consecutive control instants dropped for one reason.

    Attributes
    ----------
    start_s, end_s : float
        Times of the first and last dropped instant, relative to the bag's start [s].
    instants : int
    reason : str
        A key of :data:`GAP_REASONS`.
    """

    start_s: float
    end_s: float
    instants: int
    reason: str


@dataclass(frozen=True)
class Segment:
    """A run of consecutive usable control instants: one drive of the dataset.

    Attributes
    ----------
    drive_id : int
    start_s, end_s : float
        Relative to the bag's start [s].
    instants : int
    samples : int
        Samples kept (instant pairs (t, t+1) with both labels certain).
    uncertain : int
        Instants whose label was censored by the segment's end.
    unsafe : int
        Kept samples labelled unsafe at t.
    """

    drive_id: int
    start_s: float
    end_s: float
    instants: int
    samples: int = 0
    uncertain: int = 0
    unsafe: int = 0


@dataclass
class ImportReport:
    """Everything an import (or a replay's reading) kept and dropped.

    Attributes
    ----------
    bag : str
    ros : str
        ``"ros1"`` or ``"ros2"``.
    start_ns : int
        The bag's first message time [ns]: every ``*_s`` here is relative to it.
    control_rate : float
        [Hz].
    topics : list of TopicReport
    instants : int
        Control instants on the grid between the first and the last usable data.
    gaps : list of Gap
    segments : list of Segment
    command_timeouts : int
        Instants where the last command was older than ``cmd_timeout`` (taken as zero).
    attitude : str
        Where roll and pitch came from: ``"imu"`` or ``"pose"``.
    notes : list of str
        Anything else worth knowing (optional topics not found, frames, rotated maps).
    error : str or None
        The error that stopped the reading early (then everything above is what came before it).
    seconds : float
        Wall time of the import [s].
    """

    bag: str
    ros: str
    start_ns: int = 0
    control_rate: float = 10.0
    topics: list[TopicReport] = field(default_factory=list)
    instants: int = 0
    gaps: list[Gap] = field(default_factory=list)
    segments: list[Segment] = field(default_factory=list)
    command_timeouts: int = 0
    attitude: str = "imu"
    notes: list[str] = field(default_factory=list)
    error: str | None = None
    seconds: float = 0.0

    @property
    def samples(self) -> int:
        """Samples kept over all segments."""
        return sum(s.samples for s in self.segments)

    @property
    def dropped_instants(self) -> dict[str, int]:
        """Dropped control instants per reason."""
        out: dict[str, int] = {}
        for g in self.gaps:
            out[g.reason] = out.get(g.reason, 0) + g.instants
        return out

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (with the totals)."""
        d = asdict(self)
        d["samples"] = self.samples
        d["dropped_instants"] = self.dropped_instants
        return d

    def summary(self) -> str:
        """A few lines for a terminal."""
        lines = [f"{self.bag} ({self.ros}), control grid {self.control_rate:g} Hz, attitude from {self.attitude}"]
        for t in self.topics:
            drop = []
            if t.out_of_order:
                drop.append(f"{t.out_of_order} out of order")
            if t.broken:
                drop.append(f"{t.broken} broken")
            lines.append(
                f"  {t.stream:<4} {t.topic} ({t.msgtype}, {t.clock} stamps): {t.kept} of {t.messages} messages kept"
                + (f"; dropped {', '.join(drop)}" if drop else "")
            )
        dropped = self.dropped_instants
        lines.append(
            f"  {self.instants} control instants, {sum(dropped.values())} dropped"
            + (f" ({', '.join(f'{k}: {v}' for k, v in dropped.items())})" if dropped else "")
            + f"; {len(self.segments)} segment(s), {self.samples} samples, "
            f"{sum(s.uncertain for s in self.segments)} instants with censored labels"
        )
        if self.command_timeouts:
            lines.append(f"  {self.command_timeouts} instants with a command older than cmd_timeout (taken as zero)")
        lines += [f"  note: {n}" for n in self.notes]
        if self.error:
            lines.append(f"  stopped early: {self.error}")
        return "\n".join(lines)
