"""``safefilter evaluate``: the benchmark of the T-CBF paper's Table I under MuJoCo physics.

Every chosen planner drives every testbed (by default 10 low, 10 medium and 10
high testbeds from the eval seed split, 60 s each); the episodes go to
``DIR/episodes.jsonl`` as they finish (a rerun skips those already there), the
table to ``DIR/results.md`` (also printed), aggregates to ``DIR/summary.json``
and the plots to ``DIR/success_by_difficulty.png`` and ``DIR/trajectories/``.
See :mod:`safefilter.eval.planners` for the planners and :mod:`safefilter.eval.runner` for the record.
With ``--ray [ADDRESS]`` the episodes run as tasks on a Ray cluster (a local one without an address;
:mod:`safefilter.parallel`, ``docs/cluster.md``), streamed to the same files and resumed the same way.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shlex
import sys
import time
from pathlib import Path
from typing import TypedDict

from safefilter.cli import register_subcommand


class _QuickPreset(TypedDict):
    testbeds: int
    timeout: float


_QUICK = _QuickPreset(testbeds=1, timeout=30.0)


def _planners_help() -> str:
    """The --planners help, from the registry (every registered planner, the table's first)."""
    from safefilter.eval.planners import PLANNER_ORDER, PLANNERS, QUICK_PLANNERS

    ablations = sorted(set(PLANNERS) - set(PLANNER_ORDER))
    return (
        f"comma-separated planners ({', '.join(PLANNER_ORDER)}, and the ablations {', '.join(ablations)}; "
        f"default the first {len(PLANNER_ORDER)}, or {','.join(QUICK_PLANNERS)} with --quick)"
    )


def _difficulties_help() -> str:
    """The --difficulties help: every terrain kind the generator knows (rock difficulties, natural families)."""
    from safefilter.terrain.generate import NATURAL_FAMILIES, TERRAIN_KINDS

    rocks = [k for k in TERRAIN_KINDS if k not in NATURAL_FAMILIES]
    return (
        f"comma-separated terrain kinds: the rock difficulties {', '.join(rocks)} and the natural "
        f"families {', '.join(NATURAL_FAMILIES)} (default low,medium,high)"
    )


def _arguments(p: argparse.ArgumentParser) -> None:
    # one option per line: they read as a table
    # fmt: off
    p.add_argument("--planners", default=None, help=_planners_help())
    p.add_argument("--out", type=Path, default=Path("out/evaluate"), help="output folder (default out/evaluate)")
    p.add_argument("--testbeds", type=int, default=None, help="testbeds per difficulty (default 10; 1 with --quick)")
    p.add_argument("--testbed-offset", type=int, default=0, help="skip the eval split's first seeds of each difficulty, e.g. 10 for a second, fresh set " "(default 0: seeds 10000-10009)")
    p.add_argument("--split", choices=("eval", "train"), default="eval", help="seed split of the generated testbeds: eval (default; final runs only) or train (for choices: models, gamma, thresholds)")
    p.add_argument("--difficulties", default="low,medium,high", help=_difficulties_help())
    p.add_argument("--timeout", type=float, default=None, help="episode time limit [s] (default 60; 30 with --quick)")
    p.add_argument("--workers", type=int, default=None, help="episodes in parallel over processes (default 1); with --ray and no address, the local Ray's CPUs (default all)")
    p.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS", help="run the episodes as tasks on the Ray cluster at ADDRESS (host:port, ray://host:10001 or auto); without ADDRESS on a local Ray started for the run (needs the 'cluster' extra; see docs/cluster.md)")
    p.add_argument("--quick", action="store_true", help="a small subset: 1 testbed per difficulty, 3 planners, 30 s timeout")
    p.add_argument("--map", choices=("local", "full"), default="local", help="what planners and barriers read: the robot's local map (default) or the whole testbed")
    p.add_argument("--terrain", type=Path, default=None, help="evaluate on your own DEM (.npz with 'heights' [m] and 'resolution' [m/cell], or GeoTIFF)")
    p.add_argument("--scale", type=float, default=1.0, help="factor on the DEM's lengths (default 1)")
    p.add_argument("--vertical-scale", type=float, default=None, help="factor on the DEM's heights (default --scale)")
    p.add_argument("--resolution", type=float, default=0.02, help="physics cell size for the DEM [m] (default 0.02)")
    p.add_argument("--pairs", type=int, default=3, help="start/goal pairs chosen on the DEM's safe ground (default 3)")
    p.add_argument("--pair-seed", type=int, default=0, help="seed of the pair choice (default 0)")
    p.add_argument("--start", type=float, nargs=3, metavar=("X", "Y", "YAW"), default=None, help="start pose on the DEM [m, m, rad] (with --goal)")
    p.add_argument("--goal", type=float, nargs=2, metavar=("X", "Y"), default=None, help="goal on the DEM [m]")
    p.add_argument("--tcbf-model", type=Path, default=None, help="a saved T-CBF model (.json) or the name of a shipped one (e.g. tcbf_v1) for tcbf and tcbf_planner (default: the shipped tcbf_default)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNGs")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    # fmt: on


def _command_line(args: argparse.Namespace, planners: list[str], n_tb: int, timeout: float) -> str:
    """The equivalent command line of this run (for the report)."""
    parts = [
        "safefilter",
        "evaluate",
        "--planners",
        ",".join(planners),
        "--timeout",
        f"{timeout:g}",
        "--map",
        args.map,
    ]
    if args.workers is not None:
        parts += ["--workers", str(args.workers)]
    if args.ray is not None:
        parts += ["--ray", args.ray] if args.ray else ["--ray"]
    parts += ["--out", str(args.out)]
    if args.tcbf_model is not None:
        parts += ["--tcbf-model", str(args.tcbf_model)]
    if args.terrain is not None:
        parts += ["--terrain", str(args.terrain), "--scale", f"{args.scale:g}", "--resolution", f"{args.resolution:g}"]
        if args.vertical_scale is not None:
            parts += ["--vertical-scale", f"{args.vertical_scale:g}"]
        if args.start is not None:
            parts += ["--start", *(f"{v:g}" for v in args.start), "--goal", *(f"{v:g}" for v in args.goal)]
        else:
            parts += ["--pairs", str(args.pairs), "--pair-seed", str(args.pair_seed)]
    else:
        parts += ["--testbeds", str(n_tb), "--difficulties", args.difficulties]
        if args.testbed_offset:
            parts += ["--testbed-offset", str(args.testbed_offset)]
        if args.split != "eval":
            parts += ["--split", args.split]
    return " ".join(shlex.quote(p) for p in parts)


def _fail(msg: str) -> int:
    print(f"safefilter evaluate: error: {msg}", file=sys.stderr)
    return 2


def _run(args: argparse.Namespace) -> int:
    import torch

    from safefilter.eval.planners import PLANNER_ORDER, PLANNERS, QUICK_PLANNERS, planner_available
    from safefilter.eval.report import write_report
    from safefilter.eval.runner import episode_specs, run_benchmark
    from safefilter.eval.testbeds import TestbedSpec, generated_testbeds, load_testbed

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    explicit = args.planners is not None
    if explicit:
        planners = [p.strip() for p in args.planners.split(",") if p.strip()]
    else:
        planners = list(QUICK_PLANNERS if args.quick else PLANNER_ORDER)
    unknown = [p for p in planners if p not in PLANNERS]
    if unknown or not planners:
        return _fail(f"unknown planner(s) {unknown}; choose from {sorted(PLANNERS)}")
    if len(set(planners)) != len(planners):
        return _fail(f"--planners lists a planner twice: {planners}")
    n_tb = args.testbeds if args.testbeds is not None else (_QUICK["testbeds"] if args.quick else 10)
    timeout = args.timeout if args.timeout is not None else (_QUICK["timeout"] if args.quick else 60.0)
    if n_tb < 1:
        return _fail(f"--testbeds must be >= 1, got {n_tb}")
    if args.testbed_offset < 0:
        return _fail(f"--testbed-offset must be >= 0, got {args.testbed_offset}")
    if not timeout > 0:
        return _fail(f"--timeout must be positive, got {timeout}")
    if args.ray is None and args.workers is None:
        args.workers = 1
    if args.workers is not None and args.workers < 1:
        return _fail(f"--workers must be >= 1, got {args.workers}")
    if args.ray and args.workers is not None:
        print(
            "safefilter evaluate: note: --workers is not used with --ray ADDRESS (the cluster's CPUs run the episodes)",
            file=sys.stderr,
        )
    if (args.start is None) != (args.goal is None):
        return _fail("give both --start and --goal, or neither")
    if args.start is not None and args.terrain is None:
        return _fail("--start/--goal need --terrain (generated testbeds have their own)")

    notes = []
    tcbf_model = None if args.tcbf_model is None else str(args.tcbf_model)
    if tcbf_model is not None and not Path(tcbf_model).exists() and Path(tcbf_model).name == tcbf_model:
        from safefilter.barriers.tcbf.io import shipped_model_path
        from safefilter.errors import FileFormatError

        try:  # a shipped model by name, e.g. tcbf_v1
            tcbf_model = str(shipped_model_path(tcbf_model))
        except FileFormatError as exc:
            return _fail(str(exc))
    unavailable = {p: why for p in planners if (why := planner_available(p, tcbf_model=tcbf_model)) is not None}
    if unavailable:
        if explicit:
            return _fail("; ".join(f"planner {p!r} cannot be built: {why}" for p, why in unavailable.items()))
        for p, why in unavailable.items():
            print(f"safefilter evaluate: skipping planner {p!r}: {why}", file=sys.stderr)
            notes.append(f"skipped planner `{p}`: {why}")
        planners = [p for p in planners if p not in unavailable]
        if not planners:
            return _fail("no planner can be built")

    if args.terrain is not None:
        from safefilter.eval.custom_terrain import dem_testbeds

        testbeds = dem_testbeds(
            args.terrain,
            scale=args.scale,
            vertical_scale=args.vertical_scale,
            resolution=args.resolution,
            n_pairs=args.pairs,
            seed=args.pair_seed,
            start=args.start,
            goal=args.goal,
        )
    else:
        diffs = [d.strip() for d in args.difficulties.split(",") if d.strip()]
        testbeds = generated_testbeds(n_tb, diffs, offset=args.testbed_offset, split=args.split)
    specs = episode_specs(testbeds, planners, timeout_s=timeout, map=args.map, tcbf_model=tcbf_model)

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    command = _command_line(args, planners, n_tb, timeout)
    run_info = {
        "command": command,
        "planners": planners,
        "testbeds": [t.id for t in testbeds],
        "timeout_s": timeout,
        "map": args.map,
        "workers": args.workers,
        "episodes": len(specs),
    }
    if args.ray is not None:
        run_info["ray"] = args.ray or "local"
    invocations = _write_run_info(out / "run.json", run_info)
    with contextlib.ExitStack() as stack:
        executor = None
        where = f"{args.workers} worker(s)"
        if args.ray is not None:
            from safefilter.parallel import make_executor

            executor = stack.enter_context(make_executor("ray", address=args.ray or None, workers=args.workers))
            where = f"on {executor.describe()}"
        print(
            f"{len(specs)} episodes: {len(planners)} planners × {len(testbeds)} testbeds, timeout {timeout:g} s, "
            f"{where}; results in {out}"
        )
        run = run_benchmark(
            specs,
            out / "episodes.jsonl",
            workers=1 if args.workers is None else args.workers,
            progress=not args.no_progress,
            executor=executor,
        )
    for label, err in run.errors.items():
        notes.append(
            f"episode {label} raised (recorded as event 'error', counted as a failure; a rerun retries it): {err}"
        )

    by_id = {t.id: t for t in testbeds}
    records = folder_records(out / "episodes.jsonl", run.records)
    for r in records:  # testbeds of earlier invocations: generated ones are rebuilt from their id
        tb = r.get("testbed")
        if tb not in by_id and tb == f"{r.get('difficulty')}-{r.get('seed')}":
            terrain = {"kind": "generated", "difficulty": r["difficulty"], "seed": int(r["seed"])}
            by_id[tb] = TestbedSpec(tb, r["difficulty"], int(r["seed"]), terrain)
    order = list(dict.fromkeys([*planners, *(r["planner"] for r in records)]))

    def load_map(tb_id: str):
        hm, _, _, hazards = load_testbed(by_id[tb_id])
        return hm, hazards

    earlier = len(records) - len(run.records)
    header = (
        f"# Benchmark results\n\n`{command}`\n\n{len(records)} episodes: every record in episodes.jsonl, "
        f"from {invocations} invocation(s) of `safefilter evaluate` in this folder (their commands: run.json). "
        f"This one: {len(run.records)} episodes ({run.ran} run now, {run.skipped} resumed), timeout {timeout:g} s, "
        f"map: {args.map}, wall time {run.wall_s:.0f} s; {earlier} record(s) from earlier invocations."
    )
    paths = write_report(
        records,
        out,
        planners=order,
        load_map=None if args.no_plots else load_map,
        header=header,
        notes=notes,
        plot_records=[r for r in records if r.get("testbed") in by_id],
    )
    print(paths["markdown"].read_text(encoding="utf-8"))
    print(f"wrote {', '.join(str(p) for p in paths.values())} ({time.perf_counter() - t0:.0f} s)")
    return 1 if run.errors else 0


def folder_records(path: Path, current: list[dict]) -> list[dict]:
    """Every episode in the results file ``path``, the last record of each key, in file order, with
    ``current`` (this invocation's records) taking the place of theirs: what the report summarizes."""
    from safefilter.eval.records import load_records

    latest: dict[str, dict] = {}
    for r in load_records(path):
        latest[r["key"]] = r
    for r in current:
        latest[r["key"]] = r
    return list(latest.values())


def _write_run_info(path: Path, info: dict) -> int:
    """Write ``run.json``: this invocation's fields at the top and every invocation so far under
    ``"invocations"`` (a run.json written before that list existed counts as one). Returns their count."""
    history: list = []
    if path.exists():
        try:
            old = json.loads(path.read_text(encoding="utf-8"))
        except ValueError:
            old = None
        if isinstance(old, dict):
            history = old.get("invocations") or [{k: v for k, v in old.items() if k != "invocations"}]
    history = [*history, info]
    path.write_text(json.dumps({**info, "invocations": history}, indent=1) + "\n", encoding="utf-8")
    return len(history)


register_subcommand("evaluate", "benchmark planners on testbeds (the T-CBF paper's Table I)", _arguments, _run)
