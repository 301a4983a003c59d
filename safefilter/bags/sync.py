"""Messages → the control grid: one pose, attitude, map and command per control instant.

The grid
--------
Instants ``t_k = t_0 + k / control_rate`` (integer nanoseconds), from the first
instant at which the map, the pose and (when used) the IMU have all begun,
to the last pose (and IMU) sample.

Per instant k
-------------
* **pose** (x, y, z + ``z_offset``, yaw, and roll, pitch unless the IMU gives them): the
  sample stamped exactly at t_k, else linear interpolation between the samples
  just before and after it (angles along the shorter arc), which may be at most
  ``max_pose_gap`` apart; otherwise the instant is dropped (reason ``"pose"``);
* **attitude** (roll, pitch) from the IMU the same way (reason ``"imu"``), or from the pose;
* **map**: the latest map stamped at or before t_k (``"no_map"`` when none yet),
  at most ``max_map_age`` old (``"map_age"``); its age is kept (a replay hands it
  to the barriers as ``TerrainObservation.map_age``);
* **command sent at k** (``u_sent``): the latest command at or before t_k —
  what the operator or planner asked for at that instant (a replay's nominal);
* **command in effect at k** (``u_effect``, the dataset's convention: executed over
  the step that *ended* at k): the latest *executed* command at or before
  t_{k−1} = t_k − period, zero before the first one.

A command older than ``cmd_timeout`` is taken as zero (what a robot base does on a
command timeout; counted in the report). Consecutive usable instants form
**segments**; each becomes one drive of the dataset (labels never look across a gap).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from safefilter.bags.config import ReadConfig
from safefilter.bags.errors import MissingTopicError
from safefilter.bags.read import BagContents, Stream, read_bag
from safefilter.bags.report import Gap

__all__ = ["SyncedRun", "synchronize", "read_run", "sample_at", "held_at"]

_REASONS = ("pose", "imu", "no_map", "map_age")


@dataclass
class SyncedRun:
    """The bag on the control grid (K instants, usable or not; see the module docstring).

    Attributes
    ----------
    times_ns : ndarray of int64 (K,)
        Instants [ns] (the bag's clock).
    time_s : ndarray (K,)
        The same relative to the bag's first message [s].
    valid : ndarray of bool (K,)
    reason : list of str or None (K,)
        Why an instant was dropped (a key of :data:`~safefilter.bags.report.GAP_REASONS`).
    states : ndarray (K, 6)
        (x, y, z, roll, pitch, yaw) [m, rad]; NaN where not valid.
    u_sent : ndarray (K, 2)
        Command sent at the instant (v [m/s], ω [rad/s]).
    u_effect : ndarray (K, 2)
        Executed command in effect at the instant (executed over the step that ended there).
    map_ordinal : ndarray of int64 (K,)
        The map's message ordinal (−1: none).
    map_age : ndarray (K,)
        [s] (NaN: no map).
    segment : ndarray of int64 (K,)
        Segment index of valid instants (−1 for dropped ones).
    command_timeouts : int
    attitude : str
        ``"imu"`` or ``"pose"``.
    dt : float
        Control period [s].
    """

    times_ns: np.ndarray
    time_s: np.ndarray
    valid: np.ndarray
    reason: list
    states: np.ndarray
    u_sent: np.ndarray
    u_effect: np.ndarray
    map_ordinal: np.ndarray
    map_age: np.ndarray
    segment: np.ndarray
    command_timeouts: int
    attitude: str
    dt: float

    @property
    def n_segments(self) -> int:
        return int(self.segment.max()) + 1 if self.segment.size and self.segment.max() >= 0 else 0

    def segments(self) -> list[np.ndarray]:
        """Instant indices of each segment, in order."""
        return [np.flatnonzero(self.segment == s) for s in range(self.n_segments)]

    def gaps(self, start_ns: int) -> list[Gap]:
        """Runs of dropped instants with one reason."""
        out: list[Gap] = []
        k, K = 0, len(self.reason)
        while k < K:
            r = self.reason[k]
            if r is None:
                k += 1
                continue
            e = k
            while e + 1 < K and self.reason[e + 1] == r:
                e += 1
            out.append(
                Gap(
                    float((self.times_ns[k] - start_ns) / 1e9), float((self.times_ns[e] - start_ns) / 1e9), e - k + 1, r
                )
            )
            k = e + 1
        return out


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + math.pi) % (2 * math.pi) - math.pi


def sample_at(
    stamps: np.ndarray, values: np.ndarray, t: np.ndarray, max_gap_ns: int, angles: tuple[int, ...] = ()
) -> tuple[np.ndarray, np.ndarray]:
    """Values at instants ``t`` [ns]: exact samples, else linear interpolation over gaps ≤ ``max_gap_ns``.

    Columns in ``angles`` are interpolated along the shorter arc. Returns ``(values (K, d), ok (K,))``.
    """
    n, d = values.shape
    K = t.shape[0]
    out = np.full((K, d), np.nan)
    ok = np.zeros(K, dtype=bool)
    if n == 0:
        return out, ok
    i = np.searchsorted(stamps, t, side="right") - 1
    before = i >= 0
    ii = np.clip(i, 0, n - 1)
    exact = before & (stamps[ii] == t)
    out[exact] = values[ii[exact]]
    nxt = np.clip(ii + 1, 0, n - 1)
    span = stamps[nxt] - stamps[ii]
    interp = before & ~exact & (i + 1 < n) & (span <= max_gap_ns) & (span > 0)
    if interp.any():
        a, b = values[ii[interp]], values[nxt[interp]]
        w = ((t[interp] - stamps[ii[interp]]) / span[interp].astype(np.float64))[:, None]
        diff = b - a
        for c in angles:
            diff[:, c] = _wrap(diff[:, c])
        v = a + w * diff
        for c in angles:
            v[:, c] = _wrap(v[:, c])
        out[interp] = v
    ok = exact | interp
    return out, ok


def held_at(stamps: np.ndarray, values: np.ndarray, t: np.ndarray, timeout_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """The latest value at or before each instant (zero before the first or when older than the timeout).

    Returns ``(values (K, d), timed_out (K,))``; ``timed_out`` marks instants with a value that was too old.
    """
    K = t.shape[0]
    d = values.shape[1]
    out = np.zeros((K, d))
    if stamps.size == 0:
        return out, np.zeros(K, dtype=bool)
    j = np.searchsorted(stamps, t, side="right") - 1
    have = j >= 0
    jj = np.clip(j, 0, None)
    fresh = have & (t - stamps[jj] <= timeout_ns)
    out[fresh] = values[jj[fresh]]
    return out, have & ~fresh


def _need(stream: Stream, contents: BagContents) -> None:
    if stream.stamps.size == 0 and contents.error is None:
        raise MissingTopicError(
            f"topic {stream.topic!r} ({stream.msgtype}) has no usable messages",
            topic=stream.topic,
            msgtype=stream.msgtype,
        )


def synchronize(contents: BagContents, config: ReadConfig | None = None) -> SyncedRun:
    """Put the streams of a first pass on the control grid (module docstring).

    Raises
    ------
    MissingTopicError
        A needed topic has no usable message (and the reading did not stop early).
    """
    config = contents.config if config is None else config
    s = contents.streams
    pose, maps, cmd = s["pose"], s["map"], s["cmd"]
    imu = s.get("imu")
    executed = s.get("executed", cmd)
    for st in (pose, maps, cmd) + ((imu,) if imu is not None else ()):
        _need(st, contents)
    attitude = "imu" if imu is not None else "pose"
    period = config.period_ns
    starts = [st.stamps[0] for st in (pose, maps, imu) if st is not None and st.stamps.size]
    ends = [st.stamps[-1] for st in (pose, imu) if st is not None and st.stamps.size]
    if len(starts) < (3 if imu is not None else 2) or not ends or max(starts) > min(ends):
        K = 0
        t0 = int(max(starts)) if starts else contents.start_ns
    else:
        t0 = int(max(starts))
        K = int(math.floor((int(min(ends)) - t0) / period + 1e-9)) + 1
    t = t0 + np.rint(np.arange(K) * period).astype(np.int64)
    gap_ns = int(round(config.max_pose_gap * 1e9))
    states, ok_pose = sample_at(pose.stamps, pose.values, t, gap_ns, angles=(3, 4, 5))
    states[:, 2] += config.z_offset
    reason: list[str | None] = [None] * K
    bad = ~ok_pose
    if imu is not None:
        att, ok_imu = sample_at(imu.stamps, imu.values, t, gap_ns, angles=(0, 1, 2))
        states[:, 3:5] = att[:, :2]
        bad_imu = ~ok_imu & ~bad
        for k in np.flatnonzero(bad_imu).tolist():
            reason[k] = "imu"
        bad |= ~ok_imu
    for k in np.flatnonzero(~ok_pose).tolist():
        reason[k] = "pose"
    j = np.searchsorted(maps.stamps, t, side="right") - 1
    jj = np.clip(j, 0, None)  # K > 0 only when there is a map
    map_ord = np.where(j >= 0, maps.ordinals[jj], -1).astype(np.int64)
    age = np.where(j >= 0, (t - maps.stamps[jj]) / 1e9, np.nan)
    for k in range(K):
        if reason[k] is not None:
            continue
        if j[k] < 0:
            reason[k] = "no_map"
        elif age[k] > config.max_map_age + 1e-12:
            reason[k] = "map_age"
    valid = np.array([r is None for r in reason], dtype=bool)
    timeout_ns = int(round(config.cmd_timeout * 1e9))
    u_sent, late_sent = held_at(cmd.stamps, cmd.values, t, timeout_ns)
    t_prev = t0 + np.rint((np.arange(K) - 1) * period).astype(np.int64)  # t_{k−1}
    u_effect, late_exec = held_at(executed.stamps, executed.values, t_prev, timeout_ns)
    segment = np.full(K, -1, dtype=np.int64)
    seg = -1
    for k in range(K):
        if valid[k]:
            if k == 0 or not valid[k - 1]:
                seg += 1
            segment[k] = seg
    states[~valid] = np.nan
    return SyncedRun(
        times_ns=t,
        time_s=(t - contents.start_ns) / 1e9,
        valid=valid,
        reason=reason,
        states=states,
        u_sent=u_sent,
        u_effect=u_effect,
        map_ordinal=np.where(valid, map_ord, -1),
        map_age=np.where(valid, age, np.nan),
        segment=segment,
        command_timeouts=int((valid & (late_sent | late_exec)).sum()),
        attitude=attitude,
        dt=1.0 / config.control_rate,
    )


def read_run(path: str | Path, config: ReadConfig) -> tuple[BagContents, SyncedRun]:
    """Read the bag at ``path`` and synchronize it to the control rate; the bag's report gets the
    instants, gaps, command timeouts and attitude source of the run (what import and replay share)."""
    contents = read_bag(Path(path), config)
    run = synchronize(contents, config)
    report = contents.report
    report.instants = int(run.times_ns.size)
    report.gaps = run.gaps(contents.start_ns)
    report.command_timeouts = run.command_timeouts
    report.attitude = run.attitude
    return contents, run
