"""``safefilter ensemble``: an ensemble of trained T-CBF models, calibrated and scored on their common split.

Steps: read the members' split from their metrics files (the members must have been trained on the
same held-out and selection testbeds, e.g. ``safefilter train --seed K --split-seed 0``: otherwise a
sample held out for one member was trained on by another, and no score would be held out); load the
data and cut it by those testbeds; with ``--calibrate-false-safe`` move the ensemble's zero level on
the selection testbeds (:func:`~safefilter.barriers.tcbf.calibrate_offset`); score it on the held-out
testbeds as ``safefilter train`` scores a model (balanced and all samples, per difficulty, trade-off
curve, each member on the same samples beside it); write the ensemble file
(:func:`~safefilter.barriers.tcbf.save_ensemble`) and its metrics, which ``safefilter model-card``
reads like a model's.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path
from typing import Any

from safefilter.cli import register_subcommand


def _add_arguments(p: argparse.ArgumentParser) -> None:
    # fmt: off
    p.add_argument("members", type=Path, nargs="+", help="model files (.json) written by `safefilter train` on one split")
    p.add_argument("--data", type=Path, nargs="+", required=True, help="the data the members were trained on (as for `safefilter train`)")
    p.add_argument("--out", type=Path, required=True, help="the ensemble's JSON (a .metrics.json is written beside it)")
    p.add_argument("--calibrate-false-safe", type=float, default=None, metavar="RATE", help="raise the ensemble's zero level until the false-safe rate on the selection testbeds is at most RATE")
    p.add_argument("--baseline-model", type=Path, default=None, help="a model scored on the same held-out samples")
    p.add_argument("--workers", type=int, default=1, help="processes rebuilding patches from branch logs")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    # fmt: on


def _member_split(path: Path) -> tuple[dict[str, Any], Any]:
    """A member's split (from its metrics or provenance) and the γ it was trained with."""
    from safefilter.barriers.tcbf import read_model_info
    from safefilter.errors import InputError

    info = read_model_info(path)
    split = ((info.metrics or {}).get("split")) or ((info.provenance or {}).get("split")) or {}
    if "held_out_testbeds" not in split or "selection_testbeds" not in split:
        raise InputError(f"{path} records no held-out and selection testbeds (a model of `safefilter train`?)")
    gamma = (((info.provenance or {}).get("train_config") or {}).get("loss") or {}).get("gamma")
    return split, gamma


def _run(args: argparse.Namespace) -> int:
    import numpy as np
    import torch

    from safefilter._version import __version__
    from safefilter.barriers.tcbf import TCBFEnsemble, evaluate_tcbf, load_model, save_ensemble
    from safefilter.barriers.tcbf.train import calibrate_offset, with_offset
    from safefilter.commands.train import _balance, _by_difficulty, _fmt, _sha256, load_data
    from safefilter.data.sources import join_sources

    t0 = time.perf_counter()
    torch.set_num_threads(args.threads)
    read = [_member_split(p) for p in args.members]
    splits = [s for s, _ in read]
    keys = ("held_out_testbeds", "selection_testbeds", "balance")
    for p, s in zip(args.members[1:], splits[1:]):
        if any(s.get(k) != splits[0].get(k) for k in keys):
            print(
                f"safefilter ensemble: {p} was trained on another split than {args.members[0]} (held-out or "
                "selection testbeds differ): no sample would be held out for every member; train the members "
                "with one --split-seed",
                file=sys.stderr,
            )
            return 2
    if args.calibrate_false_safe is not None and not 0.0 <= args.calibrate_false_safe < 1.0:
        print("safefilter ensemble: --calibrate-false-safe must be in [0, 1)", file=sys.stderr)
        return 2
    split = splits[0]
    gammas = {g for _, g in read}
    gamma = float(next(iter(gammas)) or 0.1) if len(gammas) == 1 else None
    if gamma is None:
        print(
            f"safefilter ensemble: the members were trained with different γ {sorted(map(str, gammas))}",
            file=sys.stderr,
        )
        return 2
    members = [load_model(p) for p in args.members]
    parts = load_data(args.data, workers=args.workers, progress=not args.no_progress)
    full, _ = join_sources(parts)
    held, selection = list(split["held_out_testbeds"]), list(split["selection_testbeds"])
    missing = sorted(set(held + selection) - set(full.testbed_id.tolist()))
    if missing:
        print(
            f"safefilter ensemble: the data lacks the members' testbeds {missing[:5]}...: not their data",
            file=sys.stderr,
        )
        return 2
    how, seed = str(split.get("balance", "none")), int(split.get("seed", 0))
    held_full = full.subset(np.isin(full.testbed_id, held))
    select_ds = _balance(full.subset(np.isin(full.testbed_id, selection)), how, seed) if selection else None
    val_ds = _balance(held_full, how, seed)
    model: Any = TCBFEnsemble(members).eval()
    offset = 0.0
    if args.calibrate_false_safe is not None:
        if select_ds is None:
            print("safefilter ensemble: --calibrate-false-safe needs members with selection testbeds", file=sys.stderr)
            return 2
        offset = calibrate_offset(model, select_ds, max_false_safe=args.calibrate_false_safe)
        model = with_offset(model, offset)
        print(
            f"calibrated on the selection testbeds: output offset +{offset:.4f} for false-safe ≤ {args.calibrate_false_safe:.3f} there"
        )
    held_metrics = evaluate_tcbf(model, val_ds, gamma=gamma)
    unbalanced = evaluate_tcbf(model, held_full, gamma=gamma)
    tradeoff = None
    if 0 < unbalanced.n_unsafe < unbalanced.n:
        from safefilter.barriers.tcbf.tradeoff import tradeoff_curve

        tradeoff = tradeoff_curve(model, held_full)
    baseline = None
    if args.baseline_model is not None:
        base = load_model(args.baseline_model)
        baseline = {
            "model": str(args.baseline_model),
            "held_out_unbalanced": evaluate_tcbf(base, held_full, gamma=gamma).to_dict(),
            "held_out_by_difficulty": _by_difficulty(base, held_full, gamma),
        }
    metrics: dict[str, Any] = {
        "held_out": held_metrics.to_dict(),
        "selection": evaluate_tcbf(model, select_ds, gamma=gamma).to_dict() if select_ds is not None else None,
        "held_out_unbalanced": unbalanced.to_dict(),
        "held_out_by_difficulty": _by_difficulty(model, held_full, gamma),
        "members_held_out_unbalanced": [
            {"model": str(p), **evaluate_tcbf(m, held_full, gamma=gamma).to_dict()}
            for p, m in zip(args.members, members)
        ],
        "baseline": baseline,
        "tradeoff_held_out": tradeoff.to_dict() if tradeoff is not None else None,
        "split": {**split, "calibrate_false_safe": args.calibrate_false_safe, "output_offset": offset},
        "targets": {
            "false_safe_rate_max": 0.05,
            "balanced_accuracy_min": 0.90,
            "cbf_satisfied_min": 0.95,
            "command_ranking_min": 0.90,
        },
    }
    command = "safefilter " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:2] == ["ensemble"] else None
    provenance = {
        "command": command,
        "data": [str(p) for p in args.data],
        "data_sha256": [_sha256(p) for p in args.data],
        "split": metrics["split"],
        "seconds": time.perf_counter() - t0,
        "library": f"safefilter {__version__}",
        "torch": torch.__version__,
    }
    out = save_ensemble(args.members, args.out, output_offset=offset, metrics=metrics, provenance=provenance)
    m, u = held_metrics, unbalanced
    print(f"ensemble of {len(members)} ({model.num_parameters} parameters)")
    print(
        f"held out (balanced, {m.n} samples): accuracy {m.accuracy:.3f}, false-safe {m.false_safe_rate:.3f}, "
        f"CBF condition {m.cbf_satisfied:.3f}; balanced accuracy {_fmt(m.balanced_accuracy)}, ROC AUC {_fmt(m.roc_auc)}, "
        f"command ranking {_fmt(m.command_ranking)}"
    )
    print(
        f"held out (all samples, {u.n}): accuracy {u.accuracy:.3f}, false-safe {u.false_safe_rate:.3f}, CBF condition {u.cbf_satisfied:.3f}"
    )
    for r in metrics["members_held_out_unbalanced"]:
        print(
            f"  member {r['model']} on the same samples: balanced accuracy {_fmt(r['balanced_accuracy'])}, false-safe "
            f"{_fmt(r['false_safe_rate'])}, CBF {_fmt(r['cbf_satisfied'])}, AUC {_fmt(r['roc_auc'])}, ranking {_fmt(r['command_ranking'])}"
        )
    if tradeoff is not None:
        from safefilter.barriers.tcbf.tradeoff import plot_tradeoff

        png = plot_tradeoff(
            tradeoff,
            out.with_name(out.name.removesuffix(".json") + ".tradeoff.png"),
            title=f"{out.stem}: held-out testbeds, all samples",
            chosen=u.false_safe_rate,
        )
        print(f"trade-off curve: {png}")
    print(f"wrote {out}")
    return 0


register_subcommand(
    "ensemble",
    "Combine T-CBF models trained on one split: calibrate on its selection testbeds, score on its held-out ones.",
    _add_arguments,
    _run,
)
