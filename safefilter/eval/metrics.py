"""Aggregates of benchmark episodes: the T-CBF paper's Table I and what it leaves out.

Input: episode records, plain dicts as written by :mod:`safefilter.eval.runner`
(one per episode; the keys used here are listed in :data:`RECORD_KEYS`). Output:
one :class:`GroupStats` per (planner, difficulty) and per (planner, ``"overall"``).

Definitions
-----------
* episodes: every record of the group, episodes that raised included.
* success rate: episodes that ended with the ``"goal"`` event / episodes.
* traversal time: ``time_s`` of the successful episodes only, mean ± std.
* mean roll, mean pitch: over episodes of the per-episode mean |roll| and mean
  |pitch| [rad] (``mean_roll``, ``mean_pitch`` of each record), mean ± std;
  episodes that raised measured nothing and are left out of these two.
* rollovers, immobilizations, timeouts, off-map: counts of episodes that ended so.
* errors: episodes that raised (event :data:`~safefilter.eval.records.ERROR_EVENT`,
  ``"error"``, recorded by :func:`safefilter.eval.runner.error_record`): counted in the
  episodes and as failures, never dropped.
* intervention rate: Σ interventions / Σ steps over the episodes that ran a
  safety filter (``None`` for a planner without one).
* plan-rejected rate: Σ ``plan_rejected_steps`` / Σ ``plan_checked_steps`` — of the steps
  where the planner's own barrier checked samples (``tcbf_planner``), the share where it
  rejected every one it checked — over the records that carry ``plan_checked_steps``
  (written since issue 13; older records counted unchecked samples as rejected and are
  left out); ``None`` when no such step was recorded.
* latency: the median over all control steps of the group of the per-step
  filter time and planner time [ms] (``None`` where no step recorded one).

Every std is the population standard deviation (ddof = 0: the spread of the
episodes at hand, defined for a single episode, where it is 0). Means of an
empty set are ``None``, never NaN.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from safefilter.errors import InputError
from safefilter.eval.records import ERROR_EVENT

__all__ = [
    "RECORD_KEYS",
    "DIFFICULTY_ORDER",
    "OVERALL",
    "GroupStats",
    "aggregate",
    "group_stats",
    "mean_std",
]

RECORD_KEYS: tuple[str, ...] = (
    "planner",
    "testbed",
    "difficulty",
    "seed",
    "success",
    "time_s",
    "mean_roll",
    "mean_pitch",
    "rollover",
    "immobilized",
    "timeout",
    "off_map",
    "interventions",
    "steps",
)
"""Keys every episode record must have (see :mod:`safefilter.eval.runner` for their meaning)."""

DIFFICULTY_ORDER: tuple[str, ...] = ("low", "medium", "high")
"""Order of the generated difficulties in tables; other groups (custom terrain) follow, then overall."""

OVERALL = "overall"
"""Name of the group of all a planner's episodes."""


@dataclass(frozen=True)
class GroupStats:
    """Aggregate of one planner's episodes on one difficulty (or overall).

    Attributes
    ----------
    planner, difficulty : str
    n : int
        Episodes (those that raised included).
    successes : int
    success_rate : float
        successes / n, in [0, 1].
    time_mean, time_std : float or None
        Traversal time of the successful episodes [s]; None without successes.
    roll_mean, roll_std, pitch_mean, pitch_std : float or None
        Over episodes of the per-episode mean |roll|, |pitch| [rad] (those that raised left out);
        None when there is no such episode.
    rollovers, immobilized, timeouts, off_map : int
        Episodes that ended with that event.
    errors : int
        Episodes that raised (event ``"error"``): failures, counted in ``n``.
    interventions, filtered_steps : int
        Σ interventions and Σ steps over the episodes that ran a safety filter.
    intervention_rate : float or None
        interventions / filtered_steps; None when no episode ran a filter.
    plan_checked_steps, plan_rejected_steps : int
        Σ steps where the planner's own barrier checked samples, and where it rejected
        every checked one (records with ``plan_checked_steps`` only).
    plan_rejected_rate : float or None
        plan_rejected_steps / plan_checked_steps; None when no step was checked.
    filter_ms, planner_ms : float or None
        Median per-step filter and planner time [ms] over all the group's steps.
    """

    planner: str
    difficulty: str
    n: int
    successes: int
    success_rate: float
    time_mean: float | None
    time_std: float | None
    roll_mean: float | None
    roll_std: float | None
    pitch_mean: float | None
    pitch_std: float | None
    rollovers: int
    immobilized: int
    timeouts: int
    off_map: int
    errors: int
    interventions: int
    filtered_steps: int
    intervention_rate: float | None
    plan_checked_steps: int
    plan_rejected_steps: int
    plan_rejected_rate: float | None
    filter_ms: float | None
    planner_ms: float | None

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (JSON-ready)."""
        return asdict(self)


def mean_std(values: Iterable[float]) -> tuple[float | None, float | None]:
    """Mean and population std (ddof = 0) of finite values; (None, None) when there are none.

    Raises
    ------
    InputError
        A value is NaN or infinite.
    """
    a = np.asarray([float(v) for v in values], dtype=np.float64)
    if a.size == 0:
        return None, None
    if not np.isfinite(a).all():
        raise InputError(f"metric values must be finite, got {a[~np.isfinite(a)].tolist()}")
    return float(a.mean()), float(a.std())


def _check(record: Mapping[str, Any], index: int) -> None:
    if not isinstance(record, Mapping):
        raise InputError(f"episode record {index} must be a dict, got {type(record).__name__}")
    missing = [k for k in RECORD_KEYS if k not in record]
    if missing:
        raise InputError(
            f"episode record {index} ({record.get('planner')!r}, {record.get('testbed')!r}) lacks {missing}"
        )


def _has_filter(record: Mapping[str, Any]) -> bool:
    return bool(record.get("filtered", False))


def _median_ms(records: Sequence[Mapping[str, Any]], key: str) -> float | None:
    steps: list[float] = []
    for r in records:
        v = (r.get("step_ms") or {}).get(key)
        if v:
            steps.extend(float(x) for x in v if x is not None)
    return float(np.median(steps)) if steps else None


def group_stats(planner: str, difficulty: str, records: Sequence[Mapping[str, Any]]) -> GroupStats:
    """:class:`GroupStats` of the given records (all assumed to belong to the group)."""
    for i, r in enumerate(records):
        _check(r, i)
    n = len(records)
    wins = [r for r in records if bool(r["success"])]
    measured = [r for r in records if r.get("event") != ERROR_EVENT]
    t_mean, t_std = mean_std(float(r["time_s"]) for r in wins)
    r_mean, r_std = mean_std(float(r["mean_roll"]) for r in measured)
    p_mean, p_std = mean_std(float(r["mean_pitch"]) for r in measured)
    filtered = [r for r in records if _has_filter(r)]
    n_int = sum(int(r["interventions"]) for r in filtered)
    n_steps = sum(int(r["steps"]) for r in filtered)
    rate = (n_int / n_steps if n_steps > 0 else 0.0) if filtered else None
    planned = [r for r in records if r.get("plan_checked_steps") is not None]
    n_checked = sum(int(r["plan_checked_steps"]) for r in planned)
    n_rejected = sum(int(r.get("plan_rejected_steps") or 0) for r in planned)
    return GroupStats(
        planner=planner,
        difficulty=difficulty,
        n=n,
        successes=len(wins),
        success_rate=len(wins) / n if n else 0.0,
        time_mean=t_mean,
        time_std=t_std,
        roll_mean=r_mean,
        roll_std=r_std,
        pitch_mean=p_mean,
        pitch_std=p_std,
        rollovers=sum(bool(r["rollover"]) for r in records),
        immobilized=sum(bool(r["immobilized"]) for r in records),
        timeouts=sum(bool(r["timeout"]) for r in records),
        off_map=sum(bool(r["off_map"]) for r in records),
        errors=n - len(measured),
        interventions=n_int,
        filtered_steps=n_steps,
        intervention_rate=rate,
        plan_checked_steps=n_checked,
        plan_rejected_steps=n_rejected,
        plan_rejected_rate=n_rejected / n_checked if n_checked > 0 else None,
        filter_ms=_median_ms(filtered, "filter"),
        planner_ms=_median_ms(records, "planner"),
    )


def _order(values: Iterable[str], preferred: Sequence[str]) -> list[str]:
    seen = list(dict.fromkeys(values))
    head = [v for v in preferred if v in seen]
    return head + [v for v in seen if v not in head]


def aggregate(
    records: Iterable[Mapping[str, Any]], *, planners: Sequence[str] | None = None
) -> dict[tuple[str, str], GroupStats]:
    """Stats per (planner, difficulty) and (planner, ``"overall"``), in table order.

    Parameters
    ----------
    records : iterable of dict
        Episode records (at least :data:`RECORD_KEYS`).
    planners : sequence of str, optional
        Order of the planners (others follow in order of appearance).

    Returns
    -------
    dict
        Keys ordered by planner, then difficulty (low, medium, high, others, overall).
    """
    recs = list(records)
    for i, r in enumerate(recs):
        _check(r, i)
    out: dict[tuple[str, str], GroupStats] = {}
    for planner in _order((r["planner"] for r in recs), planners or ()):
        mine = [r for r in recs if r["planner"] == planner]
        for diff in _order((r["difficulty"] for r in mine), DIFFICULTY_ORDER):
            out[(planner, diff)] = group_stats(planner, diff, [r for r in mine if r["difficulty"] == diff])
        out[(planner, OVERALL)] = group_stats(planner, OVERALL, mine)
    return out


def is_finite_number(x: Any) -> bool:
    """Whether ``x`` is a real finite number (for report formatting)."""
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
