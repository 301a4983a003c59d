"""Rerun committed benchmark episodes and compare them with their records.

Every field of a record except the wall-time ones (``TIMING_KEYS``) and the
per-step trace is a deterministic function of its spec (seeded episode, one
torch thread), so a rerun on any machine must give the same record — the
check that a refactor left the closed loop's behaviour unchanged.

Run ``python benchmarks/reproduce_records.py EPISODES.jsonl [--planners tcbf,mppi] [--limit N] [--save FILE]``;
it prints one line per episode (same / differs, and the first differing fields)
and exits 1 if any differs. ``--save`` writes the reruns' records, so two
versions of the code can be compared on one machine (rerun the file one version
saved with the other).

Renamed planners (Table I v2): ``tcbf`` now means ``tal`` filtered by T-CBF on
the learned forward model; what it meant before is ``tcbf_analytic``. Likewise
``tcbf_planner`` now checks the condition inside ``tal``; what it meant before is
``tcbf_planner_analytic``. A
record's planner version is its ``planner_version`` field, and a record
without one predates the change (every record committed before Table I v2:
none has the field), so such a ``tcbf`` record is rerun as ``tcbf_analytic`` (a
``tcbf_planner`` one as ``tcbf_planner_analytic``)
— under its recorded name, so its episode seed (a hash of the name) and key
stay the record's (:func:`safefilter.eval.planners.planner_as_recorded`;
the mapping is :data:`~safefilter.eval.planners.RENAMED_PLANNERS`). The line
printed for it says ``(as tcbf_analytic)``, and ``--planners tcbf_analytic``
selects it as well as ``--planners tcbf`` does. Records are never edited.

Machine dependence: MuJoCo's and torch's floating point differ between machines
and library builds, and a closed loop amplifies the last bit, so the committed
records of ``benchmarks/results/`` reproduce only on a machine like the one that
made them; compare two versions of the code on the same machine instead.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path

from safefilter.eval.benchmark import (  # the names every version of the package has there
    EpisodeSpec,
    TestbedSpec,
    append_record,
    deterministic_view,
    load_records,
    run_episode_spec,
)

_SKIP = {"trace"}
_NEWER_FIELDS = {"plan_checked_steps", "dynamics_weights_sha256"}
"""Record fields added after records were first committed (2026-12-22): compared only where a record has them."""


def _as_recorded(record: dict):
    """Context in which the record's planner name builds the configuration it was recorded with.

    Package versions without planner versions (before Table I v2) have nothing to map.
    """
    try:
        from safefilter.eval.planners import planner_as_recorded
    except ImportError:
        return contextlib.nullcontext(record["planner"])
    return planner_as_recorded(record)


def current_planner(record: dict) -> str:
    """The planner that builds a record's configuration today (``tcbf`` made before Table I v2: ``tcbf_analytic``)."""
    try:
        from safefilter.eval.planners import current_planner as current
    except ImportError:
        return str(record["planner"])
    return current(record)


def _version_view(record: dict) -> dict:
    """:func:`deterministic_view` with ``planner_version`` made explicit (absent: 1), so a record and its rerun compare."""
    view = {k: v for k, v in deterministic_view(record).items() if k not in _SKIP}
    view["planner_version"] = record.get("planner_version", 1)
    return view


def spec_of(record: dict, tcbf_model: str | None = None) -> EpisodeSpec | None:
    """The spec a record of a generated testbed was produced from (None for DEM testbeds).

    ``tcbf_model`` replaces the record's model (records with none used the model shipped then:
    ``tcbf_v1`` for every record made before 2026-12-17).
    """
    difficulty, _, seed = record["testbed"].rpartition("-")
    if difficulty not in ("low", "medium", "high") or not seed.isdigit():
        return None
    terrain = {"kind": "generated", "difficulty": difficulty, "seed": int(seed)}
    testbed = TestbedSpec(record["testbed"], difficulty, int(seed), terrain)
    model = tcbf_model if tcbf_model is not None else record.get("tcbf_model")
    return EpisodeSpec(record["planner"], testbed, float(record["timeout_s"]), record["map"], model)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("episodes", type=Path, help="a JSON Lines file of episode records (episodes.jsonl)")
    ap.add_argument("--planners", default="", help="comma-separated planners to rerun (default: all)")
    ap.add_argument("--limit", type=int, default=0, help="at most this many episodes per planner (0: all)")
    ap.add_argument("--save", type=Path, default=None, help="append the reruns' records to this file")
    ap.add_argument(
        "--tcbf-model",
        default=None,
        help="the T-CBF model to rerun with: a .json or a shipped name (records made before 2026-12-17: tcbf_v1)",
    )
    args = ap.parse_args(argv)
    tcbf_model = args.tcbf_model
    if tcbf_model is not None and not Path(tcbf_model).exists():
        from safefilter.barriers.tcbf.io import shipped_model_path

        tcbf_model = str(shipped_model_path(tcbf_model))
    records = load_records(args.episodes)
    wanted = {p for p in args.planners.split(",") if p}
    counts: dict[str, int] = {}
    differs = 0
    for rec in records:
        now = current_planner(rec)
        if wanted and rec["planner"] not in wanted and now not in wanted:
            continue
        if rec.get("event") == "error":  # an episode that raised: nothing was measured to compare
            print(f"{rec['planner']:>22} {rec['testbed']:<14} skipped (recorded as an error: {rec.get('error')})")
            continue
        if args.limit and counts.get(rec["planner"], 0) >= args.limit:
            continue
        counts[rec["planner"]] = counts.get(rec["planner"], 0) + 1
        label = rec["planner"] if now == rec["planner"] else f"{rec['planner']} (as {now})"
        with _as_recorded(rec):  # an old `tcbf` record: its name builds tcbf_analytic, seed and key unchanged
            spec = spec_of(rec, tcbf_model)
            if spec is None:
                print(f"{label:>22} {rec['testbed']:<14} skipped (not a generated testbed)")
                continue
            recorded_key = spec.key if "dynamics_weights_sha256" in rec else (spec.legacy_key or spec.key)
            if (
                recorded_key != rec["key"] and args.tcbf_model is None
            ):  # with --tcbf-model the model is the caller's word
                print(f"{label:>22} {rec['testbed']:<14} skipped (the spec's key differs: model or policy changed)")
                continue
            new = run_episode_spec(spec)
        if args.save is not None:
            append_record(args.save, new)
        a, b = _version_view(rec), _version_view(new)
        if "dynamics_weights_sha256" not in rec:  # made before the learned model entered the keys (checked above)
            b.pop("key", None)
            a.pop("key", None)
        for k in _NEWER_FIELDS - rec.keys():  # fields records gained later: nothing recorded to compare
            b.pop(k, None)
        diff = sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))
        differs += bool(diff)
        what = "same" if not diff else "DIFFERS in " + ", ".join(diff[:6])
        print(f"{label:>22} {rec['testbed']:<14} {rec['event']:>12} → {new['event']:<12} {what}", flush=True)
    return 1 if differs else 0


if __name__ == "__main__":
    sys.exit(main())
