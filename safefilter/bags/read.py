"""Reading a bag: which topics, their messages decoded and stamped, what was dropped.

:func:`read_bag` is the first pass over a ROS 1 (``.bag`` file) or ROS 2
(folder with ``metadata.yaml``, sqlite3 or mcap storage) bag with the
pure-Python :mod:`rosbags` readers and a local typestore
(:func:`~safefilter.bags.msgtypes.typestore_for`). It picks the topics
(:func:`select_topics`), deserializes every message of them in the bag's
order, decodes it (:data:`~safefilter.bags.streams.DECODERS`) and keeps its
stamp (:class:`~safefilter.bags.config.ReadConfig` ``clock``):

* a stamp not later than the previous kept one on its topic, by less than
  ``clock_jump``, is an **out-of-order** message: dropped and counted;
* by more, the clock was reset: a :class:`~safefilter.bags.errors.ClockError`;
* a message that does not deserialize or decode is **broken**:
  a :class:`~safefilter.bags.errors.BrokenMessageError`, or dropped and counted
  with ``on_broken="skip"``.

An error does not raise here: reading stops at that message and
:attr:`BagContents.error` holds it, so that the caller keeps everything read
before it (the importer turns it into a partial result). Errors about what
the bag lacks (a topic, a type, a layer, mismatched frames) raise at once —
nothing is read then.

Maps are big: the decoded maps are kept in memory up to ``map_cache_mb``;
beyond that :func:`iter_maps` reads them again in a second pass.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from safefilter.bags.config import ReadConfig
from safefilter.bags.errors import BagError, BrokenMessageError, ClockError, MissingTopicError
from safefilter.bags.msgtypes import require_rosbags, typestore_for
from safefilter.bags.report import ImportReport, TopicReport
from safefilter.bags.streams import GRID_MAP, STREAMS, decode
from safefilter.terrain.heightmap import HeightMap

__all__ = ["Stream", "BagContents", "detect_ros", "open_reader", "select_topics", "read_bag", "iter_maps"]


@dataclass
class Stream:
    """The kept messages of one topic, in stamp order.

    Attributes
    ----------
    name : str
        ``"map"``, ``"pose"``, ``"imu"``, ``"cmd"`` or ``"executed"``.
    topic, msgtype : str
    stamps : ndarray of int64, shape (n,)
        [ns], strictly increasing.
    values : ndarray of float64, shape (n, d)
        Pose (x, y, z, roll, pitch, yaw), IMU (roll, pitch, yaw), command (v, ω); (n, 0) for maps.
    ordinals : ndarray of int64, shape (n,)
        Position of each kept message among all messages of the topic (to find a map again).
    frame : str or None
        Header frame id of the first kept message.
    """

    name: str
    topic: str
    msgtype: str
    stamps: np.ndarray
    values: np.ndarray
    ordinals: np.ndarray
    frame: str | None = None


@dataclass
class BagContents:
    """What the first pass read (see the module docstring).

    Attributes
    ----------
    path : Path
    ros : str
    start_ns : int
        The bag's first receive time [ns].
    streams : dict[str, Stream]
    maps : dict[int, HeightMap] or None
        Decoded maps by ordinal, or None when they did not fit ``map_cache_mb`` (read again then).
    report : ImportReport
    error : BagError or None
        What stopped the reading early.
    choices : dict[str, tuple[str, str]]
        Stream → (topic, message type).
    config : ReadConfig
    """

    path: Path
    ros: str
    start_ns: int
    streams: dict[str, Stream]
    maps: dict[int, HeightMap] | None
    report: ImportReport
    error: BagError | None
    choices: dict[str, tuple[str, str]] = field(default_factory=dict)
    config: ReadConfig = field(default_factory=ReadConfig)


_WIDTH = {"map": 0, "pose": 6, "imu": 3, "cmd": 2, "executed": 2}
"""Values per message of each stream."""

_DECODE_ERRORS: tuple[type[BaseException], ...] = (ValueError, IndexError, KeyError, TypeError, struct.error)


def detect_ros(path: str | Path) -> str:
    """``"ros1"`` for a ``.bag`` file, ``"ros2"`` for a folder (or a ``.db3`` / ``.mcap`` file)."""
    p = Path(path)
    if not p.exists():
        raise BagError(f"no bag at {p}")
    return "ros1" if p.is_file() and p.suffix == ".bag" else "ros2"


def open_reader(path: str | Path, ros: str) -> Any:
    """An unopened rosbags reader of the bag (use it as a context manager)."""
    require_rosbags()
    if ros == "ros1":
        from rosbags.rosbag1 import Reader as Reader1

        return Reader1(Path(path))
    from rosbags.rosbag2 import Reader as Reader2

    return Reader2(Path(path))


def _reader_errors() -> tuple[type[BaseException], ...]:
    from rosbags.rosbag1 import ReaderError as ReaderError1
    from rosbags.rosbag2 import ReaderError as ReaderError2

    return (ReaderError1, ReaderError2)


def _wanted(config: ReadConfig) -> list[tuple[str, str]]:
    """(stream name, kind) pairs to read."""
    out = [("map", "map"), ("pose", "pose"), ("cmd", "cmd")]
    if config.attitude != "pose":
        out.append(("imu", "imu"))
    if config.executed_topic is not None:
        out.append(("executed", "cmd"))
    return out


def select_topics(connections: list[Any], config: ReadConfig) -> tuple[dict[str, tuple[str, str]], list[str]]:
    """Stream → (topic, message type) for one bag, and notes on optional streams not found.

    Raises
    ------
    MissingTopicError
        A topic asked for is not in the bag or has another type; no topic of a needed
        stream's types; the IMU asked for (``attitude="imu"``) but absent.
    BagError
        Several topics of a stream's types and none chosen.
    """
    types: dict[str, set[str]] = {}
    for c in connections:
        types.setdefault(c.topic, set()).add(c.msgtype)
    listing = ", ".join(f"{t} ({'/'.join(sorted(ty))})" for t, ty in sorted(types.items())) or "none"
    choices: dict[str, tuple[str, str]] = {}
    notes: list[str] = []
    wanted = _wanted(config)
    asked_of = {name: config.executed_topic if name == "executed" else config.topic(kind) for name, kind in wanted}
    taken = {t for t in asked_of.values() if t is not None}  # a topic asked for one stream is no candidate for another
    # the topics asked for are checked first, then the others are found by type
    for name, kind_name in sorted(wanted, key=lambda nk: asked_of[nk[0]] is None):
        kind = STREAMS[kind_name]
        asked = asked_of[name]
        accepted = " or ".join(kind.msgtypes)
        if asked is not None:
            if asked not in types:
                raise MissingTopicError(
                    f"the bag has no topic {asked!r} (the {kind.what} stream, {accepted}); its topics: {listing}",
                    topic=asked,
                    msgtype=kind.msgtypes[0],
                )
            found = sorted(types[asked] & set(kind.msgtypes))
            if not found:
                raise MissingTopicError(
                    f"topic {asked!r} is {'/'.join(sorted(types[asked]))}; the {kind.what} stream needs {accepted}",
                    topic=asked,
                    msgtype=kind.msgtypes[0],
                )
            choices[name] = (asked, found[0])
            continue
        picked = None
        for msgtype in kind.msgtypes:
            topics = sorted(t for t, ty in types.items() if msgtype in ty and t not in taken)
            if len(topics) > 1:
                raise BagError(
                    f"several {msgtype} topics for the {kind.what}: {topics}; choose one (--{kind_name}-topic)",
                    msgtype=msgtype,
                )
            if topics:
                picked = (topics[0], msgtype)
                break
        if picked is not None:
            choices[name] = picked
        elif kind.required or config.attitude == "imu":
            raise MissingTopicError(
                f"the bag has no {accepted} topic for the {kind.what}; its topics: {listing}",
                msgtype=kind.msgtypes[0],
            )
        else:
            notes.append(f"no {accepted} topic: roll and pitch come from the pose")
    return choices, notes


def _where(topic: str, msgtype: str, ordinal: int, t_rel: float) -> str:
    return f"topic {topic!r} ({msgtype}) message {ordinal} at {t_rel:.3f} s"


def _deserialize(store: Any, ros: str, raw: bytes | memoryview, msgtype: str) -> Any:
    if ros == "ros1":
        return store.deserialize_ros1(raw, msgtype)
    return store.deserialize_cdr(raw, msgtype)


def read_bag(path: str | Path, config: ReadConfig | None = None) -> BagContents:
    """The first pass (module docstring).

    Parameters
    ----------
    path : str or Path
        A ROS 1 ``.bag`` file or a ROS 2 bag folder.
    config : ReadConfig, optional

    Returns
    -------
    BagContents
        With ``error`` set when reading stopped early.

    Raises
    ------
    BagError
        The bag cannot be opened, lacks a topic or type asked for, or its map and pose frames differ.
    """
    config = ReadConfig() if config is None else config
    require_rosbags()
    from rosbags.serde import SerdeError

    path = Path(path)
    ros = detect_ros(path)
    reader = open_reader(path, ros)
    io_errors: tuple[type[BaseException], ...] = (*_reader_errors(), OSError)
    broken: tuple[type[BaseException], ...] = (SerdeError, BrokenMessageError, *_DECODE_ERRORS)
    try:
        reader.open()
    except io_errors as exc:
        raise BagError(f"cannot open the bag {path}: {exc}") from exc
    try:
        connections = list(reader.connections)
        choices, notes = select_topics(connections, config)
        store = typestore_for(ros, [c for c in connections if any(c.topic == t for t, _ in choices.values())])
        start_ns = int(reader.start_time) if reader.message_count else 0
        report = ImportReport(bag=str(path), ros=ros, start_ns=start_ns, control_rate=float(config.control_rate))
        report.notes += notes
        stream_of_topic = {topic: name for name, (topic, _) in choices.items()}
        wanted_conns = [
            c for c in connections if c.topic in stream_of_topic and c.msgtype == choices[stream_of_topic[c.topic]][1]
        ]
        topic_reports = {
            name: TopicReport(stream=name, topic=topic, msgtype=msgtype, clock=_clock(config, msgtype))
            for name, (topic, msgtype) in choices.items()
        }
        report.topics = list(topic_reports.values())
        acc: dict[str, dict[str, list]] = {n: {"stamps": [], "values": [], "ordinals": []} for n in choices}
        frames: dict[str, str | None] = dict.fromkeys(choices)
        ordinal = dict.fromkeys(choices, 0)
        last = dict.fromkeys(choices, -(2**62))
        maps: dict[int, HeightMap] | None = {}
        budget = config.map_cache_mb * 2**20
        used = 0.0
        error: BagError | None = None
        jump_ns = int(round(config.clock_jump * 1e9))
        start, stop = _window(config, start_ns)
        for conn, t_bag, raw in reader.messages(connections=wanted_conns, start=start, stop=stop):
            topics_here = [n for n, (tp, ty) in choices.items() if tp == conn.topic and ty == conn.msgtype]
            for name in topics_here:  # one topic can feed two streams (cmd and executed)
                tr = topic_reports[name]
                k = ordinal[name]
                ordinal[name] += 1
                tr.messages += 1
                where = _where(conn.topic, conn.msgtype, k, (t_bag - start_ns) / 1e9)
                try:
                    msg = _deserialize(store, ros, raw, conn.msgtype)
                    h_stamp, frame, value = decode(conn.msgtype, msg, where=where, layer=config.layer)
                except MissingTopicError:
                    raise
                except broken as exc:
                    if config.on_broken == "skip":
                        tr.broken += 1
                        continue
                    error = (
                        exc
                        if isinstance(exc, BrokenMessageError)
                        else BrokenMessageError(
                            f"{where} does not deserialize: {type(exc).__name__}: {exc}",
                            topic=conn.topic,
                            msgtype=conn.msgtype,
                        )
                    )
                    error.topic, error.msgtype = conn.topic, conn.msgtype
                    break
                stamp = h_stamp if (h_stamp is not None and config.clock == "header") else int(t_bag)
                if stamp <= last[name]:
                    if last[name] - stamp > jump_ns:
                        error = ClockError(
                            f"{where}: the stamp jumps back {(last[name] - stamp) / 1e9:.3f} s "
                            f"(more than clock_jump = {config.clock_jump:g} s): the clock was reset",
                            topic=conn.topic,
                            msgtype=conn.msgtype,
                        )
                        break
                    tr.out_of_order += 1
                    continue
                last[name] = stamp
                if frames[name] is None:
                    frames[name] = frame
                a = acc[name]
                a["stamps"].append(stamp)
                a["ordinals"].append(k)
                if conn.msgtype == GRID_MAP:
                    if maps is not None:
                        used += value.heights.nbytes
                        if used > budget:
                            maps = None
                        else:
                            maps[k] = value
                    a["values"].append(np.zeros(0))
                else:
                    a["values"].append(value)
                tr.kept += 1
            if error is not None:
                break
    except io_errors as exc:
        raise BagError(f"cannot read the bag {path}: {exc}") from exc
    finally:
        reader.close()
    streams = {}
    for name, (topic, msgtype) in choices.items():
        a = acc[name]
        width = _WIDTH[name]
        stamps = np.array(a["stamps"], dtype=np.int64)
        streams[name] = Stream(
            name=name,
            topic=topic,
            msgtype=msgtype,
            stamps=stamps,
            values=np.array(a["values"], dtype=np.float64).reshape(len(stamps), width),
            ordinals=np.array(a["ordinals"], dtype=np.int64),
            frame=frames[name],
        )
        tr = topic_reports[name]
        tr.frame = frames[name]
        if stamps.size:
            tr.first_s, tr.last_s = (stamps[0] - start_ns) / 1e9, (stamps[-1] - start_ns) / 1e9
    _check_frames(streams, config, report)
    if error is not None:
        report.error = str(error)
    return BagContents(path, ros, start_ns, streams, maps, report, error, choices, config)


def _window(config: ReadConfig, start_ns: int) -> tuple[int | None, int | None]:
    """Receive-time bounds [ns] of the messages read."""
    start = None if config.start_s is None else start_ns + int(round(config.start_s * 1e9))
    stop = None if config.end_s is None else start_ns + int(round(config.end_s * 1e9))
    return start, stop


def _clock(config: ReadConfig, msgtype: str) -> str:
    return "bag" if config.clock == "bag" or msgtype.endswith("/Twist") else "header"


def _check_frames(streams: dict[str, Stream], config: ReadConfig, report: ImportReport) -> None:
    fm, fp = streams["map"].frame, streams["pose"].frame
    if fm is None or fp is None or fm.lstrip("/") == fp.lstrip("/"):
        return
    text = (
        f"the map ({streams['map'].topic}) is in frame {fm!r}, the pose ({streams['pose'].topic}) in {fp!r}; "
        "no tf is read, so they must be the same frame"
    )
    if not config.allow_frame_mismatch:
        raise BagError(text + " (allow_frame_mismatch / --allow-frame-mismatch assumes they are)")
    report.notes.append(text + ": assumed to be the same (allow_frame_mismatch)")


def iter_maps(contents: BagContents, ordinals: set[int] | None = None) -> Iterator[tuple[int, HeightMap]]:
    """(ordinal, map) of the kept maps (only ``ordinals`` when given), in bag order.

    From memory when the first pass kept them, else read again from the bag.
    """
    stream = contents.streams["map"]
    need = set(stream.ordinals.tolist()) if ordinals is None else set(ordinals) & set(stream.ordinals.tolist())
    if contents.maps is not None:
        for k in sorted(need):
            yield k, contents.maps[k]
        return
    if not need:
        return
    last = max(need)
    reader = open_reader(contents.path, contents.ros)
    with reader:
        conns = [c for c in reader.connections if c.topic == stream.topic and c.msgtype == stream.msgtype]
        store = typestore_for(contents.ros, conns)
        k = -1
        start, stop = _window(contents.config, contents.start_ns)
        for conn, t_bag, raw in reader.messages(connections=conns, start=start, stop=stop):
            k += 1
            if k > last:
                break
            if k not in need:
                continue
            where = _where(conn.topic, conn.msgtype, k, (t_bag - contents.start_ns) / 1e9)
            msg = _deserialize(store, contents.ros, raw, conn.msgtype)
            yield k, decode(conn.msgtype, msg, where=where, layer=contents.config.layer)[2]
