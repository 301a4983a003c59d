"""Table I v2 over the three sets of eval testbeds: the combined table, the paper's beside it, the targets.

Reads the records that ``benchmarks/results/table1_v2/run_eval.sh`` wrote (``set1``, ``set2``,
``set3``: eval seeds 10000-10009, 10010-10019, 10020-10029 of low, medium and high) and writes
``benchmarks/results/table1_v2/results.md`` (with the sets' ``diagnosis.json`` from ``safefilter
diagnose``, summed; every figure of the Table I v2 sections of README.md
and docs/benchmarks.md) and ``success_by_set.png``. Nothing is run: the numbers are the records'.

Run ``python benchmarks/table1_v2.py [--dir benchmarks/results/table1_v2]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from safefilter.eval.diagnose import EpisodeDiagnosis, cause_table, closed_loop_table
from safefilter.eval.metrics import OVERALL, GroupStats, aggregate
from safefilter.eval.planners import PLANNER_ORDER
from safefilter.eval.records import load_records

ROOT = Path(__file__).resolve().parents[1]
DIR = ROOT / "benchmarks" / "results" / "table1_v2"
SETS = ("set1", "set2", "set3")
DIFFICULTIES = ("low", "medium", "high")
NATURAL = "natural"  # run_natural.sh: hills, side_slope, ridges, eval seeds 10000-10009 of each
NATURAL_FAMILIES = ("hills", "side_slope", "ridges")

# The paper's Table I (simulation rows; real world, high difficulty), from ../shared/seed: success,
# traversal time [s], mean roll, mean pitch [rad]. The paper's TAL is the role of `tal` here.
PAPER = {
    "tcbf": ("60.7 %", "26.80 ± 2.30", "0.100", "0.073", "10/10"),
    "tal": ("58.2 %", "25.20 ± 2.75", "0.105", "0.076", "7/10"),
    "wmvct": ("40.1 %", "24.37 ± 2.52", "0.154", "0.089", "6/10"),
}


def _records(path: Path) -> list[dict[str, Any]]:
    """The records of one ``episodes.jsonl`` (the last record of a key counts)."""
    return list({r["key"]: r for r in load_records(path)}.values())


def _planners(records: Sequence[Mapping[str, Any]]) -> list[str]:
    """The records' planners, Table I's order first."""
    names = {r["planner"] for r in records}
    return [p for p in PLANNER_ORDER if p in names] + sorted(names - set(PLANNER_ORDER))


def load_sets(root: Path) -> dict[str, list[dict[str, Any]]]:
    """The records of each set folder that exists."""
    return {
        name: _records(root / name / "episodes.jsonl") for name in SETS if (root / name / "episodes.jsonl").exists()
    }


def load_diagnoses(root: Path, sets: Sequence[str]) -> list[EpisodeDiagnosis] | None:
    """The diagnoses ``safefilter diagnose`` wrote for every set (None unless every set has them)."""
    out = []
    for name in sets:
        path = root / name / "diagnosis.json"
        if not path.exists():
            return None
        out += [EpisodeDiagnosis(**d) for d in json.loads(path.read_text())]
    return out


def _frac(g: GroupStats) -> str:
    return f"{g.successes}/{g.n}"


def _time(g: GroupStats) -> str:
    return "—" if g.time_mean is None else f"{g.time_mean:.2f} ± {g.time_std:.2f}"


def _pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def _f3(x: float | None) -> str:
    return "—" if x is None else f"{x:.3f}"


def combined_table(
    stats: Mapping[tuple[str, str], GroupStats],
    planners: Sequence[str],
    difficulties: Sequence[str] = DIFFICULTIES,
    paper: bool = True,
) -> list[str]:
    """Success per difficulty and overall, events, time, attitude; the paper's Table I beside (``paper``)."""
    head = ["planner", *difficulties, "**overall**", "rollover", "immobilized", "timeout", "off-map", "error"]
    head += ["time to goal [s]", "mean roll / pitch [rad]"]
    if paper:
        head += ["paper: success", "paper: time [s]", "paper: roll / pitch", "paper: real world, high"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for p in planners:
        g = stats[(p, OVERALL)]
        per = [_frac(stats[(p, d)]) if (p, d) in stats else "—" for d in difficulties]
        row = (
            f"| `{p}` | {' | '.join(per)} | **{_pct(g.success_rate)}** ({_frac(g)}) | {g.rollovers} | {g.immobilized} "
            f"| {g.timeouts} | {g.off_map} | {g.errors} | {_time(g)} | {_f3(g.roll_mean)} / {_f3(g.pitch_mean)} |"
        )
        if paper:
            ref = PAPER.get(p, ("—",) * 5)
            row += f" {ref[0]} | {ref[1]} | {ref[2]} / {ref[3]} | {ref[4]} |"
        lines.append(row)
    return lines


def per_set_table(by_set: Mapping[str, Mapping[tuple[str, str], GroupStats]], planners: Sequence[str]) -> list[str]:
    """Success per set and difficulty (low / medium / high, overall) and rollovers per set."""
    head = " | ".join(f"{s}: low / medium / high | {s}" for s in by_set)
    lines = [f"| planner | {head} | rollovers per set |", "|---|" + "---|" * (2 * len(by_set) + 1)]
    for p in planners:
        cells, rolls = [], []
        for stats in by_set.values():
            per = " / ".join(str(stats[(p, d)].successes) if (p, d) in stats else "—" for d in DIFFICULTIES)
            g = stats.get((p, OVERALL))
            cells += [per, "—" if g is None else f"{g.successes}/{g.n}"]
            rolls.append("—" if g is None else str(g.rollovers))
        lines.append(f"| `{p}` | {' | '.join(cells)} | {', '.join(rolls)} |")
    return lines


def targets(
    stats: Mapping[tuple[str, str], GroupStats],
    by_set: Mapping[str, Mapping[tuple[str, str], GroupStats]],
    hard: Sequence[str] = ("medium", "high"),
) -> list[tuple[str, str, bool]]:
    """(target, what was reached, met) for the Table I v2 issue's targets over the sets.

    ``hard`` are the difficulties on which `tcbf` must match both `tal` and `mppi` in every set
    (medium and high for the rock sets, every family for the natural set).
    """
    t = stats[("tcbf", OVERALL)]
    out = [
        (
            "`tcbf` ≥ 85 % success, 0 rollovers, 0 off-map ends",
            f"{_pct(t.success_rate)}, {t.rollovers} rollover(s), {t.off_map} off-map",
            t.success_rate >= 0.85 and t.rollovers == 0 and t.off_map == 0,
        )
    ]
    for other in ("tal", "mppi"):
        o = stats[(other, OVERALL)]
        gap = 100 * (t.success_rate - o.success_rate)
        out.append((f"`tcbf` ≥ +15 points over `{other}` overall", f"{gap:+.1f} points", gap >= 15 - 1e-9))
    worse = []
    for name, s in by_set.items():
        for d in hard:
            if any((q, d) not in s for q in ("tcbf", "tal", "mppi")):
                worse.append(f"{name} {d}: not run yet")
                continue
            mine = s[("tcbf", d)].successes
            for other in ("tal", "mppi"):
                if mine < s[(other, d)].successes:
                    worse.append(f"{name} {d} vs `{other}` ({mine} < {s[(other, d)].successes})")
    out.append(
        (
            f"`tcbf` ≥ both `tal` and `mppi` on {' and on '.join(hard)} in every set",
            "every set" if not worse else "behind on " + "; ".join(worse),
            not worse,
        )
    )
    m = stats[("mppi", OVERALL)]
    if t.time_mean is not None and m.time_mean is not None:
        ratio = t.time_mean / m.time_mean
        out.append(
            (
                "mean time to goal ≤ 1.5× `mppi`'s",
                f"{t.time_mean:.2f} s vs {m.time_mean:.2f} s ({ratio:.2f}×)",
                ratio <= 1.5,
            )
        )
    tp, tal = stats[("tcbf_planner", OVERALL)], stats[("tal", OVERALL)]
    out.append(
        (
            "`tcbf_planner` ≥ `tal`",
            f"{_pct(tp.success_rate)} vs {_pct(tal.success_rate)}",
            tp.success_rate >= tal.success_rate,
        )
    )
    return out


def failure_table(sets: Mapping[str, Sequence[Mapping[str, Any]]], planner: str = "tcbf") -> list[str]:
    """One row per failed episode of ``planner``: what its nominal planner and its filter did (from the traces).

    "changed": the episode's interventions over its steps; "last 10 s": the last 100 control steps;
    medians over the whole episode; "last 3 s": the last 30 steps.
    """
    lines = [
        "| set | testbed | event | `tal` alone | changed | last 10 s: nominal \\|v\\| < 0.05 / projected or relaxed "
        "| median nominal v / \\|v\\| sent [m/s] | median h_now | last 3 s: h_now < 0 / sent ≥ 0.99 m/s (relaxed) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, recs in sets.items():
        tal = {r["testbed"]: r["event"] for r in recs if r["planner"] == "tal"}
        for r in recs:
            if r["planner"] != planner or r["success"]:
                continue
            t = r["trace"]
            nominal, sent, status = t["nominal"], t["command"], t["status"]
            h = next(iter(t["h_now"].values()))
            n = len(sent)
            last, end = range(max(0, n - 100), n), range(max(0, n - 30), n)
            stopped = sum(abs(nominal[i][0]) < 0.05 for i in last)
            changed = sum(status[i] in ("projected", "relaxed") for i in last)
            fast = [i for i in end if sent[i][0] >= 0.99]
            lines.append(
                f"| {name} | {r['testbed']} | {r['event']} | {tal.get(r['testbed'], '—')} "
                f"| {r['interventions'] / max(1, r['steps']):.0%} | {stopped}/{len(last)} / {changed}/{len(last)} "
                f"| {statistics.median(u[0] for u in nominal):.2f} / {statistics.median(abs(u[0]) for u in sent):.3f} "
                f"| {statistics.median(h):+.2f} | {sum(h[i] < 0 for i in end)}/{len(end)} / {len(fast)} "
                f"({sum(status[i] == 'relaxed' for i in fast)}) |"
            )
    return lines


def natural_section(root: Path) -> list[str]:
    """The natural-terrain set's table and targets (nothing when ``root/natural`` has no records yet)."""
    path = root / NATURAL / "episodes.jsonl"
    if not path.exists():
        return []
    recs = _records(path)
    planners = _planners(recs)
    stats = aggregate(recs, planners=planners)
    lines = [
        "## Natural terrain (hills, side slopes, ridges; eval seeds 10000-10009 of each; `run_natural.sh`)",
        "",
        f"{len(recs)} episodes, the same planners and models as the rock sets.",
        "",
        *combined_table(stats, planners, NATURAL_FAMILIES, paper=False),
        "",
    ]
    needed = [(p, OVERALL) for p in ("tcbf", "tal", "mppi", "tcbf_planner")]
    if all(k in stats for k in needed):
        lines += ["Targets on the natural set:", "", "| target | reached | met |", "|---|---|---|"]
        got = targets(stats, {NATURAL: stats}, hard=NATURAL_FAMILIES)
        lines += [f"| {what} | {reached} | {'yes' if ok else 'no'} |" for what, reached, ok in got]
        lines.append("")
    diag = load_diagnoses(root, [NATURAL])
    if diag is not None:
        lines += ["Why the natural episodes ended (`safefilter diagnose`):", "", cause_table(diag, planners), ""]
    lines += [
        "`tcbf`'s failed episodes on the natural set (see `failure_table`):",
        "",
        *failure_table({NATURAL: recs}),
        "",
    ]
    return lines


def plot(by_set: Mapping[str, Mapping[tuple[str, str], GroupStats]], planners: Sequence[str], path: Path) -> None:
    """Success rate per planner, one bar per set and one for all sets."""
    os.environ.setdefault("MPLBACKEND", "Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    groups = [*by_set, "all"]
    fig, ax = plt.subplots(figsize=(8, 3.6))
    x = np.arange(len(planners))
    w = 0.8 / len(groups)
    for i, name in enumerate(groups):
        if name == "all":
            vals = []
            for p in planners:
                gs = [s[(p, OVERALL)] for s in by_set.values() if (p, OVERALL) in s]
                vals.append(sum(g.successes for g in gs) / max(1, sum(g.n for g in gs)))
        else:
            vals = [by_set[name][(p, OVERALL)].success_rate if (p, OVERALL) in by_set[name] else 0 for p in planners]
        ax.bar(x + (i - (len(groups) - 1) / 2) * w, np.array(vals) * 100, w, label=name)
    ax.set_xticks(x, planners)
    ax.set_ylabel("success [%]")
    ax.set_ylim(0, 100)
    ax.set_title("Table I v2: success over the eval testbeds (30 per set)")
    ax.legend(ncol=len(groups), fontsize=8, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dir", type=Path, default=DIR, help="the folder of the set folders (default %(default)s)")
    ap.add_argument("--no-plot", action="store_true")
    args = ap.parse_args(argv)
    sets = load_sets(args.dir)
    if not sets:
        raise SystemExit(f"no set folders with episodes.jsonl in {args.dir}")
    every = [r for recs in sets.values() for r in recs]
    planners = _planners(every)
    stats = aggregate(every, planners=planners)
    by_set = {name: aggregate(recs, planners=planners) for name, recs in sets.items()}
    n_tb = len({r["testbed"] for r in every})
    lines = [
        "# Table I v2 over the eval testbeds",
        "",
        f"Written by `python benchmarks/table1_v2.py` from the records of {', '.join(sets)} "
        f"({len(every)} episodes, {n_tb} testbeds; made by `run_eval.sh`). The paper's columns are its "
        "Table I (simulation; last column: real world, high difficulty), where TAL is the role of `tal`.",
        "",
        "## All sets",
        "",
        *combined_table(stats, planners),
        "",
        "Time to goal: mean ± std over the successful episodes; roll / pitch: mean over episodes of the "
        "per-episode mean |roll|, |pitch|.",
        "",
        "## Per set (successes: low / medium / high of 10 each, then of 30)",
        "",
        *per_set_table(by_set, planners),
        "",
    ]
    needed = [(p, OVERALL) for p in ("tcbf", "tal", "mppi")]
    if all(k in s for s in by_set.values() for k in needed) and ("tcbf_planner", OVERALL) in stats:
        lines += ["## The targets", "", "| target | reached | met |", "|---|---|---|"]
        lines += [f"| {what} | {got} | {'yes' if ok else 'no'} |" for what, got, ok in targets(stats, by_set)]
        lines.append("")
    diagnoses = load_diagnoses(args.dir, list(sets))
    if diagnoses is not None:
        lines += [
            "## Why the episodes ended (`safefilter diagnose` on each set, summed)",
            "",
            cause_table(diagnoses, planners),
            "",
            "Barrier verdicts against the episodes' own look-ahead labels:",
            "",
            closed_loop_table(diagnoses, planners),
            "",
        ]
    lines += ["## `tcbf`'s failed episodes (see `failure_table`)", "", *failure_table(sets), ""]
    lines += natural_section(args.dir)
    text = "\n".join(lines)
    (args.dir / "results.md").write_text(text)
    if not args.no_plot:
        plot(by_set, planners, args.dir / "success_by_set.png")
    print(text)


if __name__ == "__main__":
    main()
