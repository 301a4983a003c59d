"""``safefilter collect``: scripted drives in the MuJoCo world → a T-CBF transition dataset (.npz).

With ``--branches`` the drives are branched (:mod:`safefilter.data.counterfactual`): ``--out`` is then a
folder of resumable chunk files of a compact branch log (run the same command again to resume), from
which ``safefilter train --data FOLDER`` derives the patches.

With ``--ray [ADDRESS]`` the drives run as tasks on a Ray cluster (a local one without an address;
:mod:`safefilter.parallel`, ``docs/cluster.md``); the dataset (or, with ``--branches``, the chunk files) is the
one ``--workers 1`` writes.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import shlex
import sys
from pathlib import Path
from typing import Any

from safefilter.cli import register_subcommand


def _add_arguments(p: argparse.ArgumentParser) -> None:
    # one option per line: they read as a table
    # fmt: off
    p.add_argument("--out", type=Path, required=True, help="dataset file to write (.npz); with --branches a folder of chunk files")
    p.add_argument("--drives", type=int, required=True, help="number of drives")
    p.add_argument("--seed", type=int, default=0, help="collection seed (default 0)")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default 1; the result does not depend on it); with --ray and no address, the local Ray's CPUs (default all)")
    p.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS", help="run the drives as tasks on the Ray cluster at ADDRESS (host:port, ray://host:10001 or auto); without ADDRESS on a local Ray started for the run (needs the 'cluster' extra; see docs/cluster.md)")
    p.add_argument("--difficulties", default="low,medium,high", help="comma-separated testbed difficulties")
    p.add_argument("--testbeds", type=int, default=12, help="training testbeds per difficulty (default 12)")
    p.add_argument("--testbed-offset", type=int, default=0, help="skip the train split's first seeds (default 0), e.g. for a test set on unused testbeds")
    p.add_argument("--max-steps", type=int, default=100, help="control steps per drive at most (default 100 = 10 s)")
    p.add_argument("--hazard-share", type=float, default=0.6, help="share of drives aimed at hazards (default 0.6)")
    p.add_argument("--safe-keep", type=float, default=1.0, help="share of safe samples kept (default 1: all)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--branches", action="store_true", help="counterfactual labels: branch the drives, hold several commands from each branched state")
    p.add_argument("--branch-every", type=int, default=4, help="branch every N-th control instant (default 4)")
    p.add_argument("--branch-random", type=int, default=3, help="random commands per branched state besides stop, the drive's and a reverse (default 3)")
    p.add_argument("--chunk-size", type=int, default=20, help="drives per chunk file with --branches (default 20)")
    # fmt: on


def _run(args: argparse.Namespace) -> int:
    from safefilter.data.collect import CollectConfig, collect
    from safefilter.data.dataset import REASON_FLAGS

    diffs = tuple(d.strip() for d in args.difficulties.split(",") if d.strip())
    config = CollectConfig(
        difficulties=diffs,
        testbeds_per_difficulty=args.testbeds,
        testbed_offset=args.testbed_offset,
        max_steps=args.max_steps,
        hazard_share=args.hazard_share,
        safe_keep=args.safe_keep,
    )
    command = "safefilter " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:2] == ["collect"] else None
    if args.ray and args.workers is not None:
        print(
            "safefilter collect: note: --workers is not used with --ray ADDRESS (the cluster's CPUs run the drives)",
            file=sys.stderr,
        )
    if args.ray is None and args.workers is None:
        args.workers = 1
    with contextlib.ExitStack() as stack:
        executor = None
        if args.ray is not None:
            from safefilter.parallel import make_executor

            executor = stack.enter_context(make_executor("ray", address=args.ray or None, workers=args.workers))
            print(f"drives run on {executor.describe()}")
        if args.branches:
            return _run_branches(args, config, command, executor)
        result = collect(
            args.drives,
            seed=args.seed,
            config=config,
            workers=1 if args.workers is None else args.workers,
            progress=not args.no_progress,
            creation={"command": command} if command else None,
            executor=executor,
        )
    ds = result.dataset
    args.out.parent.mkdir(parents=True, exist_ok=True)
    path = ds.save(args.out)
    ends = collections.Counter(d.end for d in result.drives)
    kinds = collections.Counter(d.kind for d in result.drives)
    print(f"{len(result.drives)} drives ({dict(kinds)}) in {result.seconds:.1f} s; ends: {dict(ends)}")
    print(
        f"{len(ds)} samples: {ds.n_safe} safe, {ds.n_unsafe} unsafe; {int(ds.safe_transition.sum())} safe transitions"
    )
    for name, bit in REASON_FLAGS.items():
        print(f"  unsafe by {name:<12} {int(((ds.unsafe_reason & bit) != 0).sum())}")
    for code, name in enumerate(ds.metadata.difficulty_names):
        m = ds.difficulty == code
        print(f"  {name:<7} {int(m.sum()):>7} samples, {int(ds.label_unsafe[m].sum()):>6} unsafe")
    print(f"wrote {path}")
    return 0


def _run_branches(args: argparse.Namespace, config, command: str | None, executor: Any = None) -> int:
    from safefilter.data.branches import BranchConfig
    from safefilter.data.counterfactual import collect_branches, load_logs

    branch = BranchConfig(every=args.branch_every, n_random=args.branch_random)
    paths = collect_branches(
        args.drives,
        seed=args.seed,
        out_dir=args.out,
        config=config,
        branch=branch,
        workers=1 if args.workers is None else args.workers,
        chunk_size=args.chunk_size,
        progress=not args.no_progress,
        creation={"command": command} if command else None,
        executor=executor,
    )
    log = load_logs(paths)
    a = log.arrays
    kept = a["branch_certain"].all(axis=1)
    unsafe = a["branch_unsafe"][kept]
    print(f"{log.n_drives} drives, {log.n_branches} branches in {len(paths)} chunks under {args.out}")
    print(
        f"{int(kept.sum())} kept (labels of t and t+1 certain): {int(unsafe[:, 0].sum())} unsafe at t, "
        f"{int(unsafe[:, 1].sum())} at t+1; {float(a['branch_steps'].mean()):.1f} control steps per branch"
    )
    seconds = sum(float(p.get("seconds", 0.0)) for p in log.metadata.get("parts", []))
    print(f"collection time in the chunks: {seconds:.0f} s")
    return 0


register_subcommand(
    "collect", "drive scripted runs in the MuJoCo world and write a T-CBF dataset", _add_arguments, _run
)
