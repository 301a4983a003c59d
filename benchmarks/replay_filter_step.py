"""Replay one recorded Table I episode to chosen steps and show what the barrier and the filter saw.

Episodes are deterministic given their seed, so rerunning the planner on the testbed reproduces the
record step for step (checked: the commands must equal the record's). At each chosen step it prints
the nominal and the sent command, the filter's status, ``h_now`` and the bound ``(1 − γ)·h_now`` the
condition asks of ``h_next``, ``h_next`` of the first barrier over a grid of speeds (at the nominal
turn rate and at ω = 0; ``*`` where the true condition holds), and the largest fraction ``a`` of
``u_nom`` with ``h_next(a·u_nom)`` meeting it. Made for the natural-terrain timeouts of Table I v2
(docs/benchmarks.md, "Natural terrain").

Run ``python benchmarks/replay_filter_step.py [--records FILE] [--planner tcbf] [--testbed
side_slope-10004] [--steps 300,310,320]`` (≈ 1 min for 30 s of episode on one core; the output of the
default is ``benchmarks/results/table1_v2/replay_side_slope-10004.txt``).
"""

from __future__ import annotations

import argparse
import copy
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

import safefilter.eval.runner as runner
from safefilter.eval.testbeds import TestbedSpec

ROOT = Path(__file__).resolve().parents[1]
RECORDS = ROOT / "benchmarks" / "results" / "table1_v2" / "natural" / "episodes.jsonl"


def find_record(path: Path, planner: str, testbed: str) -> dict[str, Any]:
    """The last record of (planner, testbed) in ``path``."""
    found = None
    with open(path) as f:
        for line in f:
            r = json.loads(line)
            if r["planner"] == planner and r["testbed"] == testbed:
                found = r
    if found is None:
        raise SystemExit(f"no {planner} record on {testbed} in {path}")
    return found


def replay(record: dict[str, Any], steps: list[int]) -> tuple[dict[str, Any], dict[int, tuple], Any]:
    """Rerun the episode to the last chosen step; (new record, {step: (u_nom, obs, result)}, the filter)."""
    captured: dict[int, tuple] = {}
    holder: dict[str, Any] = {}
    build = runner.build_planner

    def capturing_build(name: str, ctx: Any) -> tuple[Any, Any]:
        controller, safety_filter = build(name, ctx)
        inner, count = safety_filter.filter, [0]

        def filter_and_keep(u_nom: Any, obs: Any) -> Any:
            res = inner(u_nom, obs)
            if count[0] in steps:
                captured[count[0]] = (np.array(u_nom, dtype=float), copy.deepcopy(obs), res)
            count[0] += 1
            return res

        safety_filter.filter = filter_and_keep
        holder["filter"] = safety_filter
        return controller, safety_filter

    difficulty, seed = record["difficulty"], int(record["seed"])
    tb = TestbedSpec(record["testbed"], difficulty, seed, {"kind": "generated", "difficulty": difficulty, "seed": seed})
    spec = runner.EpisodeSpec(record["planner"], tb, max(steps) / 10.0 + 0.5, record["map"], record["tcbf_model"])
    runner.build_planner = capturing_build
    try:
        out, _ = runner.trace_episode_spec(spec)
    finally:
        runner.build_planner = build
    return out, captured, holder["filter"]


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--records", type=Path, default=RECORDS, help="episodes.jsonl (default the natural set's)")
    ap.add_argument("--planner", default="tcbf")
    ap.add_argument("--testbed", default="side_slope-10004")
    ap.add_argument("--steps", default="300,310,320", help="comma-separated step indices (10 per second)")
    args = ap.parse_args(argv)
    steps = sorted(int(s) for s in args.steps.split(","))
    record = find_record(args.records, args.planner, args.testbed)
    out, captured, safety_filter = replay(record, steps)
    n = min(len(out["trace"]["command"]), len(record["trace"]["command"]))
    same = all(np.allclose(out["trace"]["command"][i], record["trace"]["command"][i], atol=1e-3) for i in range(n))
    print(f"{args.planner} on {args.testbed}: replayed {n} steps; commands equal to the record's: {same}")
    if not captured:
        raise SystemExit(f"the episode ended after {len(out['trace']['command'])} steps, before steps {steps}")
    barrier = safety_filter.barriers[0]

    def h_next(obs: Any, u: Any) -> float:
        with torch.no_grad():
            return float(barrier.h_next(obs, torch.tensor(np.asarray(u, dtype=float), dtype=barrier.dtype)))

    speeds = np.round(np.arange(-0.8, 1.001, 0.1), 2)
    for k in steps:
        u_nom, obs, res = captured[k]
        h0 = float(barrier.h_now(obs))
        bound = (1.0 - barrier.gamma) * h0
        print(
            f"\nstep {k} (t = {k / 10:.1f} s): u_nom ({u_nom[0]:+.3f}, {u_nom[1]:+.3f}), sent ({res.u[0]:+.3f}, "
            f"{res.u[1]:+.3f}), {res.status.name.lower()}; last command ({obs.last_command[0]:+.3f}, "
            f"{obs.last_command[1]:+.3f}); h_now {h0:+.3f}, the condition asks h_next ≥ {bound:+.3f}"
        )
        for w in (float(u_nom[1]), 0.0):
            cells = []
            for v in speeds:
                h = h_next(obs, [v, w])
                cells.append(f"{v:+.1f}:{h:+.3f}{'*' if h >= bound else ''}")
            print(f"  h_next(v, ω = {w:+.2f}): " + " ".join(cells))
        ok = [a for a in np.linspace(0.0, 1.0, 101) if h_next(obs, a * u_nom) >= bound]
        print(f"  largest fraction a of u_nom meeting the true condition: {max(ok) if ok else 'none'}")


if __name__ == "__main__":
    main()
