"""``safefilter diagnose``: why the episodes of a benchmark run failed.

Reads ``DIR/episodes.jsonl`` of a ``safefilter evaluate`` run and writes
``DIR/diagnosis.md`` (also printed): the cause of every failure per planner
(:data:`safefilter.eval.diagnose.CAUSES`) and the barriers' step-level verdicts
against the episodes' own look-ahead labels; with plots, ``DIR/diagnosis/``
holds the barrier over time of every failed filtered episode.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from safefilter.cli import register_subcommand


def _arguments(p: argparse.ArgumentParser) -> None:
    # one option per line: they read as a table
    # fmt: off
    p.add_argument("dir", type=Path, help="a `safefilter evaluate` output folder (with episodes.jsonl)")
    p.add_argument("--window", type=float, default=1.0, help="seconds before the end searched for the cause (default 1)")
    p.add_argument("--no-plots", action="store_true", help="skip the barrier-over-time PNGs")
    # fmt: on


def _run(args: argparse.Namespace) -> int:
    from safefilter.errors import SafeFilterError
    from safefilter.eval.diagnose import cause_table, closed_loop_table, diagnose_record, plot_trace
    from safefilter.eval.planners import PLANNER_ORDER
    from safefilter.eval.records import load_records

    path = args.dir / "episodes.jsonl"
    if not path.is_file():
        print(f"safefilter diagnose: no {path}", file=sys.stderr)
        return 2
    try:
        records = load_records(path)
        usable = [r for r in records if isinstance(r.get("trace"), dict)]
        diagnoses = [diagnose_record(r, window_s=args.window) for r in usable]
    except SafeFilterError as exc:
        print(f"safefilter diagnose: {exc}", file=sys.stderr)
        return 2
    skipped = len(records) - len(usable)
    names = [p for p in PLANNER_ORDER if any(d.planner == p for d in diagnoses)]
    names += sorted({d.planner for d in diagnoses} - set(names))
    text = "\n".join(
        [
            f"# Diagnosis of {path}",
            "",
            f"{len(diagnoses)} episodes"
            + (f" ({skipped} without a trace skipped)" if skipped else "")
            + f"; cause searched in the last {args.window:g} s (see `safefilter.eval.diagnose`).",
            "",
            "## Cause of each episode's end",
            "",
            cause_table(diagnoses, names),
            "",
            "## Barrier verdicts against the episodes' own look-ahead labels",
            "",
            closed_loop_table(diagnoses, names),
            "",
        ]
    )
    out = args.dir / "diagnosis.md"
    out.write_text(text, encoding="utf-8")
    (args.dir / "diagnosis.json").write_text(json.dumps([d.to_dict() for d in diagnoses], indent=1) + "\n")
    print(text)
    if not args.no_plots:
        folder = args.dir / "diagnosis"
        folder.mkdir(exist_ok=True)
        for r, d in zip(usable, diagnoses):
            if d.cause not in ("success", "unfiltered"):
                plot_trace(r, folder / f"{d.planner}-{d.testbed}.png")
    print(f"wrote {out}, {args.dir / 'diagnosis.json'}" + ("" if args.no_plots else f", {args.dir / 'diagnosis'}/"))
    return 0


register_subcommand("diagnose", "why the episodes of a `safefilter evaluate` run failed", _arguments, _run)
