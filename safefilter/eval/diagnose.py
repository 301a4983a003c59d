"""Why did an episode fail? Closed-loop diagnosis of benchmark records.

Each benchmark record carries a per-step ``trace`` (:mod:`safefilter.eval.runner`):
roll, pitch, the nominal and the sent command, the filter's status, every
barrier's ``h_now`` and margin, and the planner's own barrier margin. From it,
for one episode:

Labels in the closed loop
-------------------------
The episode's own trajectory is labelled with the training labels
(:func:`~safefilter.data.labels.label_drive`, :data:`~safefilter.data.labels.LABEL_CRITERIA`,
the look-ahead included), and every step's barrier verdict — *warned* when
some barrier's ``h_now < 0`` (the filter) or the planner's barrier margin is
negative (``tcbf_planner``) — is scored against it: the barrier's accuracy on
the states the closed loop actually visits, which the offline held-out
numbers do not measure.

Cause of a failure (:data:`CAUSES`)
-----------------------------------
Over the ``window`` seconds before the episode's end (default 1 s = 10 steps):

``"unfiltered"``
    No barrier in the loop (``wmvct``, ``mppi``).
``"barrier_missed"``
    No warning at all in the window: the barrier judged the states that led
    to the event safe (barrier accuracy).
``"infeasible"``
    Warned, and on at least one step of the window no command in the box met
    the condition: the filter answered with its policy (``relaxed`` /
    ``fallback_*``), or the planner kept a command that violates its own
    barrier. The robot was already past where a one-step barrier could act.
``"condition_held"``
    Warned, and every step of the window met the (linearized, verified)
    condition: the one-step prediction said the command was safe and physics
    disagreed (model mismatch, or a hazard beyond the 0.1 s look-ahead).

Timeouts and immobilizations get the same analysis; successful episodes get
``"success"``.
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from safefilter.errors import InputError

__all__ = ["CAUSES", "EpisodeDiagnosis", "diagnose_record", "cause_table", "closed_loop_table", "plot_trace"]

CAUSES: tuple[str, ...] = ("success", "unfiltered", "barrier_missed", "infeasible", "condition_held")
"""Diagnosis classes, in table order (module docstring)."""

_POLICY_STATUSES = frozenset({"relaxed", "fallback_brake", "fallback_hold"})


@dataclass(frozen=True)
class EpisodeDiagnosis:
    """One episode, diagnosed.

    Attributes
    ----------
    planner, testbed, difficulty : str
    event : str or None
        How the episode ended.
    cause : str
        A value of :data:`CAUSES`.
    steps : int
    unsafe_steps : int
        Steps the episode's own trajectory labels unsafe (look-ahead labels).
    warned_steps : int
        Steps where a barrier warned (``h_now < 0`` or a negative planner margin).
    true_warnings, missed, false_alarms : int
        Warned ∧ unsafe; ¬warned ∧ unsafe (closed-loop false-safe); warned ∧ safe.
    first_warning_s : float or None
        Seconds from the first warning in the last unbroken run of unsafe
        labels before the end to the end (None: none there).
    policy_steps_in_window : int
        Steps of the window answered by the infeasibility policy (or with a
        negative planner margin).
    has_barrier : bool
        A barrier was in the loop (a filter's or the planner's own).
    """

    planner: str
    testbed: str
    difficulty: str
    event: str | None
    cause: str
    steps: int
    unsafe_steps: int
    warned_steps: int
    true_warnings: int
    missed: int
    false_alarms: int
    first_warning_s: float | None
    policy_steps_in_window: int
    has_barrier: bool = True

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _floats(values: Any, n: int) -> np.ndarray:
    """A trace series as float64 (None → NaN); all NaN when the series is absent."""
    if values is None:
        return np.full(n, np.nan)
    return np.array([np.nan if v is None else v for v in values], dtype=np.float64)


def _series(trace: dict, key: str, n: int) -> np.ndarray:
    return _floats(trace.get(key), n)


def diagnose_record(record: dict[str, Any], *, window_s: float = 1.0) -> EpisodeDiagnosis:
    """Diagnose one benchmark record (it must carry ``trace``; see the module docstring).

    Parameters
    ----------
    record : dict
        A record of ``episodes.jsonl``.
    window_s : float
        How far before the end the cause is looked for [s].

    Raises
    ------
    InputError
        The record has no ``trace`` (written by an older version) or it is malformed.
    """
    from safefilter.data.labels import label_drive

    trace = record.get("trace")
    if not isinstance(trace, dict):
        raise InputError(f"record {record.get('planner')}/{record.get('testbed')} has no 'trace': rerun the episode")
    if not (isinstance(window_s, (int, float)) and math.isfinite(window_s) and window_s > 0):
        raise InputError(f"window_s must be a positive number of seconds, got {window_s!r}")
    try:
        t = np.asarray(trace["t"], dtype=np.float64)
        cmd = np.asarray(trace["command"], dtype=np.float64).reshape(-1, 2)
        traj = np.asarray(record["trajectory"], dtype=np.float64).reshape(-1, 2)
        n = len(cmd)
        roll = _series(trace, "roll", n + 1)
        pitch = _series(trace, "pitch", n + 1)
        status = list(trace["status"])
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"malformed trace in record {record.get('planner')}/{record.get('testbed')}: {exc}") from exc
    if not (len(t) == n + 1 == len(traj) == len(roll) and len(status) == n):
        raise InputError("trace series have inconsistent lengths")

    warn = np.zeros(n, dtype=bool)
    policy = np.array([s in _POLICY_STATUSES for s in status], dtype=bool)
    h_now = trace.get("h_now") or {}
    for values in h_now.values():
        h = _floats(values, n)
        warn |= np.nan_to_num(h, nan=0.0) < 0
    plan = _series(trace, "plan_margin", n)
    has_plan = bool(np.isfinite(plan).any())
    if has_plan:
        neg = np.nan_to_num(plan, nan=0.0) < 0
        warn |= neg
        policy |= neg
    has_barrier = bool(h_now) or has_plan

    states = np.zeros((n + 1, 6))
    states[:, :2] = traj
    states[:, 3] = np.nan_to_num(roll)
    states[:, 4] = np.nan_to_num(pitch)
    commands = np.vstack([cmd, cmd[-1:]]) if n else np.zeros((1, 2))
    labels = label_drive(t, states, commands)
    unsafe = np.asarray(labels.unsafe[:n], dtype=bool)

    event = record.get("event")
    window = t[:n] >= t[n] - window_s - 1e-9 if n else np.zeros(0, dtype=bool)
    if event == "goal":
        cause = "success"
    elif not has_barrier:
        cause = "unfiltered"
    elif not warn[window].any():
        cause = "barrier_missed"
    elif policy[window].any():
        cause = "infeasible"
    else:
        cause = "condition_held"

    first = None
    if n and unsafe[-1]:
        k = n - 1
        while k > 0 and unsafe[k - 1]:
            k -= 1
        hits = np.flatnonzero(warn[k:])
        if hits.size:
            first = float(t[n] - t[k + hits[0]])
    return EpisodeDiagnosis(
        planner=str(record.get("planner")),
        testbed=str(record.get("testbed")),
        difficulty=str(record.get("difficulty")),
        event=event,
        cause=cause,
        steps=n,
        unsafe_steps=int(unsafe.sum()),
        warned_steps=int(warn.sum()),
        true_warnings=int((warn & unsafe).sum()),
        missed=int((~warn & unsafe).sum()),
        false_alarms=int((warn & ~unsafe).sum()),
        first_warning_s=first,
        policy_steps_in_window=int(policy[window].sum()),
        has_barrier=has_barrier,
    )


def cause_table(diagnoses: Iterable[EpisodeDiagnosis], planners: Sequence[str] | None = None) -> str:
    """Markdown table: episodes per cause, per planner (failures split by how they ended)."""
    by: dict[str, Counter] = defaultdict(Counter)
    for d in diagnoses:
        by[d.planner][d.cause] += 1
    names = list(planners) if planners is not None else sorted(by)
    lines = ["| planner | " + " | ".join(CAUSES) + " |", "|---|" + "---|" * len(CAUSES)]
    for p in names:
        if p in by:
            lines.append(f"| {p} | " + " | ".join(str(by[p][c]) for c in CAUSES) + " |")
    return "\n".join(lines)


def closed_loop_table(diagnoses: Iterable[EpisodeDiagnosis], planners: Sequence[str] | None = None) -> str:
    """Markdown table: the barrier's step-level verdicts against the episodes' own look-ahead labels."""
    sums: dict[str, Counter] = defaultdict(Counter)
    for d in diagnoses:
        if not d.has_barrier:
            continue
        c = sums[d.planner]
        c["steps"] += d.steps
        c["unsafe"] += d.unsafe_steps
        c["true"] += d.true_warnings
        c["missed"] += d.missed
        c["false"] += d.false_alarms
    names = [p for p in (planners if planners is not None else sorted(sums)) if p in sums]
    lines = [
        "| planner | steps | unsafe steps | warned when unsafe | closed-loop false-safe | false alarms (of safe steps) |",
        "|---|---|---|---|---|---|",
    ]
    for p in names:
        c = sums[p]
        safe = c["steps"] - c["unsafe"]
        fs = f"{c['missed'] / c['unsafe']:.1%}" if c["unsafe"] else "—"
        fa = f"{c['false'] / safe:.1%}" if safe else "—"
        lines.append(
            f"| {p} | {c['steps']} | {c['unsafe']} | {c['true']} | {fs} ({c['missed']}) | {fa} ({c['false']}) |"
        )
    return "\n".join(lines)


def plot_trace(record: dict[str, Any], path: Any = None, *, dpi: int = 110):
    """Barrier over time: h_now per barrier (or the planner's margin), roll and pitch, v nominal vs sent.

    Parameters
    ----------
    record : dict
        A benchmark record with ``trace``.
    path : path-like, optional
        Where to save the PNG.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    trace = record.get("trace")
    if not isinstance(trace, dict):
        raise InputError("the record has no 'trace'")
    t = np.asarray(trace["t"], dtype=np.float64)
    n = len(trace["status"])
    fig = Figure(figsize=(8.0, 6.5))
    FigureCanvasAgg(fig)
    ax_h, ax_a, ax_v = fig.subplots(3, 1, sharex=True)
    for name, values in (trace.get("h_now") or {}).items():
        ax_h.plot(t[:n], _floats(values, n), label=f"h_now {name}")
    plan = _series(trace, "plan_margin", n)
    if np.isfinite(plan).any():
        ax_h.plot(t[:n], plan, label="planner barrier margin")
    policy = [k for k, s in enumerate(trace["status"]) if s in _POLICY_STATUSES]
    if policy:
        ax_h.plot(t[policy], np.zeros(len(policy)), "rx", label="infeasible: policy answered")
    ax_h.axhline(0.0, color="k", lw=0.8)
    ax_h.set_ylabel("barrier")
    ax_h.legend(loc="lower left", fontsize=7)
    ax_a.plot(t, _series(trace, "roll", n + 1), label="roll")
    ax_a.plot(t, _series(trace, "pitch", n + 1), label="pitch")
    ax_a.set_ylabel("[rad]")
    ax_a.legend(loc="upper left", fontsize=7)
    nominal = np.asarray(trace["nominal"], dtype=np.float64).reshape(-1, 2)
    cmd = np.asarray(trace["command"], dtype=np.float64).reshape(-1, 2)
    ax_v.plot(t[:n], nominal[:, 0], "--", label="v nominal")
    ax_v.plot(t[:n], cmd[:, 0], label="v sent")
    ax_v.set_ylabel("v [m/s]")
    ax_v.set_xlabel("t [s]")
    ax_v.legend(loc="upper left", fontsize=7)
    ax_h.set_title(f"{record.get('planner')} on {record.get('testbed')}: {record.get('event')}")
    if path is not None:
        fig.savefig(str(path), dpi=dpi, bbox_inches="tight")
    return fig
