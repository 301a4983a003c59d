"""Benchmark output: the Markdown table, the JSON summary, and the pictures.

* :func:`markdown_table` — one row per (difficulty, planner): the T-CBF paper's
  Table I columns (success rate, traversal time of successes, mean roll, mean
  pitch, mean ± std) plus rollovers, immobilizations, timeouts, off-map,
  episodes that raised (``error``: counted in the episodes and as failures),
  the filter's intervention rate, the share of the planner's own barrier steps
  that rejected every checked sample (``plan rejected``, ``tcbf_planner``) and the
  median per-step filter and planner times.
* :func:`plot_success` — success rate per difficulty, one bar per planner.
* :func:`plot_trajectories` — per testbed, every planner's path on one top view
  (:func:`safefilter.eval.plots.plot_top_view`), with where each episode ended.
* :func:`write_report` — all of it into a folder: ``results.md``,
  ``summary.json``, ``success_by_difficulty.png``, ``trajectories/<testbed>.png``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from safefilter.eval.metrics import DIFFICULTY_ORDER, OVERALL, GroupStats, aggregate
from safefilter.eval.records import ERROR_EVENT

__all__ = ["TABLE_COLUMNS", "markdown_table", "plot_success", "plot_trajectories", "write_report"]


def _pm(mean: float | None, std: float | None, digits: int) -> str:
    if mean is None:
        return "—"
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def _opt(v: float | None, fmt: str) -> str:
    return "—" if v is None else format(v, fmt)


TABLE_COLUMNS: dict[str, Callable[[GroupStats], str]] = {
    "difficulty": lambda g: g.difficulty,
    "planner": lambda g: g.planner,
    "episodes": lambda g: str(g.n),
    "success": lambda g: f"{100.0 * g.success_rate:.1f} % ({g.successes}/{g.n})",
    "time [s]": lambda g: _pm(g.time_mean, g.time_std, 2),
    "roll [rad]": lambda g: _pm(g.roll_mean, g.roll_std, 3),
    "pitch [rad]": lambda g: _pm(g.pitch_mean, g.pitch_std, 3),
    "rollover": lambda g: str(g.rollovers),
    "immobilized": lambda g: str(g.immobilized),
    "timeout": lambda g: str(g.timeouts),
    "off-map": lambda g: str(g.off_map),
    "error": lambda g: str(g.errors),
    "interventions": lambda g: "—" if g.intervention_rate is None else f"{100.0 * g.intervention_rate:.1f} %",
    "plan rejected": lambda g: "—" if g.plan_rejected_rate is None else f"{100.0 * g.plan_rejected_rate:.1f} %",
    "filter [ms]": lambda g: _opt(g.filter_ms, ".2f"),
    "planner [ms]": lambda g: _opt(g.planner_ms, ".1f"),
}
"""Registry of the table's columns: header → formatter of a :class:`GroupStats`."""


def _difficulties(stats: Mapping[tuple[str, str], GroupStats]) -> list[str]:
    seen = list(dict.fromkeys(d for _, d in stats))
    order = [d for d in DIFFICULTY_ORDER if d in seen] + [d for d in seen if d not in DIFFICULTY_ORDER and d != OVERALL]
    return order + ([OVERALL] if OVERALL in seen else [])


def markdown_table(stats: Mapping[tuple[str, str], GroupStats]) -> str:
    """The table as Markdown: rows grouped by difficulty (then overall), planners in ``stats`` order."""
    planners = list(dict.fromkeys(p for p, _ in stats))
    header = list(TABLE_COLUMNS)
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    for diff in _difficulties(stats):
        for planner in planners:
            g = stats.get((planner, diff))
            if g is not None:
                lines.append("| " + " | ".join(fmt(g) for fmt in TABLE_COLUMNS.values()) + " |")
    return "\n".join(lines) + "\n"


def _figure(width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height))
    FigureCanvasAgg(fig)
    return fig


def plot_success(stats: Mapping[tuple[str, str], GroupStats], path: str | os.PathLike | None = None, *, dpi: int = 120):
    """Grouped bars: success rate [%] per difficulty (and overall), one bar per planner; returns the Figure."""
    planners = list(dict.fromkeys(p for p, _ in stats))
    diffs = _difficulties(stats)
    fig = _figure(max(6.0, 1.6 * len(diffs) + 2.0), 4.0)
    ax = fig.add_subplot(1, 1, 1)
    width = 0.8 / max(len(planners), 1)
    x = np.arange(len(diffs))
    for k, planner in enumerate(planners):
        rates = [100.0 * stats[(planner, d)].success_rate if (planner, d) in stats else 0.0 for d in diffs]
        ns = [stats[(planner, d)].n if (planner, d) in stats else 0 for d in diffs]
        bars = ax.bar(x - 0.4 + width * (k + 0.5), rates, width, label=planner, color=f"C{k % 10}")
        for b, n, r in zip(bars, ns, rates):
            if n:
                ax.annotate(
                    f"{r:.0f}",
                    (b.get_x() + b.get_width() / 2, r),
                    xytext=(0, 2),
                    textcoords="offset points",
                    ha="center",
                    fontsize=7,
                )
    ax.set_xticks(x, diffs)
    ax.set_ylim(0, 110)
    ax.set_ylabel("success rate [%]")
    ax.set_title("Success per difficulty")
    ax.legend(fontsize=8, ncols=min(len(planners), 5), loc="upper right")
    fig.tight_layout()
    if path is not None:
        fig.savefig(os.fspath(path), dpi=dpi)
    return fig


def plot_trajectories(
    records: Iterable[Mapping[str, Any]],
    load_map: Callable[[str], tuple[Any, list]],
    out_dir: str | os.PathLike,
    *,
    dpi: int = 100,
) -> list[Path]:
    """One top view per testbed with every planner's trajectory; returns the PNG paths.

    Parameters
    ----------
    records : iterable of dict
        Episode records with ``testbed``, ``planner``, ``trajectory``, ``start``, ``goal``, ``event``;
        those of episodes that raised (event ``"error"``: no trajectory) are left out.
    load_map : callable ``testbed id -> (HeightMap, hazards)``
    out_dir : path
        PNGs are written as ``<out_dir>/<testbed>.png``.
    """
    from safefilter.eval.plots import plot_top_view

    by_tb: dict[str, list[Mapping[str, Any]]] = {}
    for r in records:
        if r.get("event") != ERROR_EVENT:
            by_tb.setdefault(r["testbed"], []).append(r)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for tb, recs in by_tb.items():
        hm, hazards = load_map(tb)
        trajs = {r["planner"]: np.asarray(r["trajectory"], dtype=np.float64) for r in recs}
        events = []
        for r in recs:
            if r.get("event") and len(r["trajectory"]):
                x, y = r["trajectory"][-1]
                events.append((x, y, r["event"]))
        path = out / f"{tb}.png"
        fig = plot_top_view(
            hm,
            trajectories=trajs,
            events=events,
            start=recs[0]["start"],
            goal=recs[0]["goal"],
            hazards=hazards,
            title=f"{tb} ({recs[0]['difficulty']})",
            path=path,
            dpi=dpi,
        )
        fig.clf()
        paths.append(path)
    return paths


def write_report(
    records: Sequence[Mapping[str, Any]],
    out_dir: str | os.PathLike,
    *,
    planners: Sequence[str] | None = None,
    load_map: Callable[[str], tuple[Any, list]] | None = None,
    header: str = "",
    notes: Sequence[str] = (),
    plot_records: Sequence[Mapping[str, Any]] | None = None,
) -> dict[str, Path]:
    """Write ``results.md``, ``summary.json`` and the plots for ``records`` into ``out_dir``.

    Parameters
    ----------
    records : sequence of dict
    out_dir : path
    planners : sequence of str, optional
        Row order of the planners.
    load_map : callable, optional
        ``testbed id -> (HeightMap, hazards)``; without it no trajectory plots.
    header : str
        Markdown put above the table (e.g. the command line).
    notes : sequence of str
        Bullet points put below the table (skipped planners, errors, ...).
    plot_records : sequence of dict, optional
        The records whose trajectories are drawn (default ``records``; those of testbeds
        ``load_map`` cannot load are left out by the caller).

    Returns
    -------
    dict
        ``"markdown"``, ``"summary"``, ``"success_plot"`` and ``"trajectories"`` (the folder) → path.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stats = aggregate(records, planners=planners)
    md = out / "results.md"
    text = (header.rstrip() + "\n\n" if header else "") + markdown_table(stats)
    if notes:
        text += "\n" + "\n".join(f"- {n}" for n in notes) + "\n"
    md.write_text(text, encoding="utf-8")
    summary = out / "summary.json"
    summary.write_text(
        json.dumps([g.to_dict() for g in stats.values()], indent=1, allow_nan=False) + "\n", encoding="utf-8"
    )
    paths = {"markdown": md, "summary": summary}
    if stats:
        paths["success_plot"] = out / "success_by_difficulty.png"
        plot_success(stats, paths["success_plot"])
    drawn = records if plot_records is None else plot_records
    if load_map is not None and drawn:
        paths["trajectories"] = out / "trajectories"
        plot_trajectories(drawn, load_map, paths["trajectories"])
    return paths
