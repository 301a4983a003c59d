"""``safefilter train``: train T-CBF (and the learned forward dynamics) on a collected dataset.

Steps: load the dataset; hold out ``--holdout`` of it by testbed
(:func:`~safefilter.data.split_by_testbed`) and, with ``--val-fraction``, a
selection set of the training testbeds; balance each part 50/50 safe/unsafe
(:func:`~safefilter.data.balance`, inside each difficulty by default:
``--balance``); train T-CBF with Adam on the three-term loss; write ``<out>/<name>.safetensors``,
``<name>.json`` (config + provenance) and ``<name>.metrics.json`` (held-out metrics).
Datasets of several sources (:mod:`safefilter.data.sources`: simulated drives, branch logs,
robot logs imported by ``safefilter import-bag``) can be mixed; the metrics then hold
per-source scores too (``held_out_by_source``, ``train_by_source``, ``test_by_source``).
With ``--dynamics-epochs`` > 0 it also trains the learned forward dynamics on the
*unbalanced* samples of the same training testbeds and writes ``<out>/<dynamics-name>.*``
with its held-out one-step errors next to the analytic model's.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shlex
import sys
import time
from pathlib import Path
from typing import Any

from safefilter.cli import register_subcommand


def _three_floats(text: str, name: str) -> tuple[float, float, float]:
    parts = [p for p in text.split(",") if p.strip()]
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"{name} needs 3 comma-separated numbers, got {text!r}")
    a, b, c = (float(p) for p in parts)
    return (a, b, c)


def _add_arguments(p: argparse.ArgumentParser) -> None:
    # one option per line: they read as a table
    # fmt: off
    p.add_argument("--data", type=Path, nargs="+", required=True, help="dataset file(s) written by `safefilter collect` or `safefilter import-bag`, or branch-log folders of `collect --branches` (several are joined; scores per source)")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--test-data", type=Path, nargs="*", default=[], help="dataset file(s) on testbeds no training run saw, scored at the end (all samples and balanced)")
    p.add_argument("--epochs", type=int, default=150, help="T-CBF epochs (default 150)")
    p.add_argument("--seed", type=int, default=0, help="seed of the balance, the split and the training (default 0)")
    p.add_argument("--split-seed", type=int, default=None, help="seed of the held-out and selection split alone (default: --seed): several training seeds on one split give comparable held-out scores")
    p.add_argument("--holdout", type=float, default=0.2, help="share held out by testbed (default 0.2)")
    p.add_argument("--val-fraction", type=float, default=0.0, help="share of the training testbeds set aside (by testbed) to choose the epoch by; " "0: none, the last epoch is kept (default 0)")
    p.add_argument("--select", default=None, help="epoch selection on that validation set: last, val_loss or val_score " "(default val_score with --val-fraction, else last)")
    p.add_argument("--calibrate-false-safe", type=float, default=None, metavar="RATE", help="raise the model's zero level until the false-safe rate on the selection testbeds " "is at most RATE (needs --val-fraction > 0)")
    p.add_argument("--balance", choices=("difficulty", "testbed_id", "global", "none"), default="difficulty", help="balance safe/unsafe inside each difficulty (default), each testbed, over the whole set, or not at all")
    p.add_argument("--rank-weight", type=float, default=0.0, help="weight of the command-ranking term over commands branched from one state (default 0: off)")
    p.add_argument("--rank-margin", type=float, default=0.1, help="margin of the ranking term (default 0.1)")
    p.add_argument("--next-weight", type=float, default=0.0, help="weight of the safe/unsafe terms on the t+1 pair (default 0: off)")
    p.add_argument("--repeat", default="", metavar="NAME=K,...", help="oversample training samples by difficulty: each sample of NAME counts K times per epoch (e.g. medium=2,high=2; default: every sample once)")
    p.add_argument("--workers", type=int, default=1, help="processes rebuilding patches from branch logs (default 1)")
    p.add_argument("--baseline-model", type=Path, default=None, help="a saved T-CBF (.json) scored on the same held-out and test samples, for comparison (e.g. the shipped model)")
    p.add_argument("--name", default="tcbf", help="file name of the T-CBF model (default tcbf)")
    p.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate (default 1e-3)")
    p.add_argument("--batch-size", type=int, default=64, help="batch size (default 64)")
    p.add_argument("--weight-decay", type=float, default=1e-5, help="Adam L2 coefficient (default 1e-5)")
    p.add_argument("--c", default="1,1,1", help="loss weights c1,c2,c3 (default 1,1,1)")
    p.add_argument("--eps", default="0.1,0.1,0.01", help="loss margins eps1,eps2,eps3 (default 0.1,0.1,0.01)")
    p.add_argument("--gamma", type=float, default=0.1, help="CBF decay rate (default 0.1)")
    p.add_argument("--model-config", default="{}", help="JSON of TCBFConfig fields to change, e.g. '{\"feature_dim\": 32}' (default: the defaults)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    p.add_argument("--dynamics-epochs", type=int, default=0, help="epochs of the learned dynamics (0: skip)")
    p.add_argument("--dynamics-name", default="dynamics", help="file name of the learned dynamics (default dynamics)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    # fmt: on


def _sha256(path: Path) -> str:
    """sha256 of a file, or of a branch-log folder's chunk files in order."""
    h = hashlib.sha256()
    files = sorted(path.glob("chunk_*.npz")) if path.is_dir() else [path]
    for f in files:
        with open(f, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()


def load_data(paths: list[Path], *, workers: int = 1, progress: bool = True):
    """Datasets from files written by ``collect`` and/or branch logs (folders or log files, patches rebuilt)."""
    from safefilter.data.branch_log import BranchLog
    from safefilter.data.counterfactual import build_dataset, load_logs
    from safefilter.data.dataset import TransitionDataset

    out = []
    for path in paths:
        if path.is_dir() or BranchLog.is_log(path):
            out.append(build_dataset(load_logs([path]), workers=workers, progress=progress))
        else:
            out.append(TransitionDataset.load(path))
    return out


def _balance(ds, how: str, seed: int):
    from safefilter.data.dataset import balance

    if how == "none":
        return ds
    return balance(ds, seed=seed, by=None if how == "global" else how)


def _fmt(v) -> str:
    return "—" if v is None else f"{v:.3f}"


def _by_difficulty(model, ds, gamma: float) -> dict:
    """Metrics on all samples of each difficulty (where the balanced scores hide over-caution)."""
    import numpy as np

    from safefilter.barriers.tcbf import evaluate_tcbf

    names = ds.metadata.difficulty_names
    out = {}
    for code in np.unique(ds.difficulty):
        name = names[int(code)] if int(code) < len(names) else str(int(code))
        out[name] = evaluate_tcbf(model, ds.subset(ds.difficulty == code), gamma=gamma).to_dict()
    return out


def _by_source(model, ds, source_of_drive: dict, gamma: float) -> dict:
    """Metrics on the samples of each source (:mod:`safefilter.data.sources`) present in ``ds``."""
    import numpy as np

    from safefilter.barriers.tcbf import evaluate_tcbf

    src = np.array([source_of_drive[int(d)] for d in ds.drive_id.tolist()], dtype=str)
    return {str(name): evaluate_tcbf(model, ds.subset(src == name), gamma=gamma).to_dict() for name in np.unique(src)}


def _sources(full, sample_source, held: list[int]) -> dict:
    """Per source: samples, unsafe samples, testbeds, held-out testbeds."""
    import numpy as np

    out = {}
    for name in np.unique(sample_source):
        m = sample_source == name
        tb = set(full.testbed_id[m].tolist())
        out[str(name)] = {
            "samples": int(m.sum()),
            "unsafe": int(full.label_unsafe[m].sum()),
            "testbeds": len(tb),
            "held_out_testbeds": len(tb & set(held)),
        }
    return out


def _repeat_arg(text: str) -> dict[str, int]:
    """``--repeat`` as a dict: ``"medium=2,high=2"`` -> ``{"medium": 2, "high": 2}`` (ConfigError on bad text)."""
    from safefilter.errors import ConfigError

    out: dict[str, int] = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        name, sep, k = part.partition("=")
        try:
            times = int(k)
        except ValueError:
            times = 0
        if not sep or not name.strip() or times < 1:
            raise ConfigError(f"--repeat takes NAME=K pairs with integer K >= 1, got {part!r}")
        out[name.strip()] = times
    return out


def _run(args: argparse.Namespace) -> int:
    import numpy as np
    import torch

    from safefilter._version import __version__
    from safefilter.barriers.tcbf import LossConfig, TCBFConfig, TrainConfig, evaluate_tcbf, save_model, train_tcbf
    from safefilter.barriers.tcbf.train import SELECTIONS, calibrate_offset, with_offset
    from safefilter.data.dataset import split_by_testbed
    from safefilter.data.sources import join_sources
    from safefilter.errors import ConfigError

    try:
        c = _three_floats(args.c, "--c")
        eps = _three_floats(args.eps, "--eps")
        model_config = TCBFConfig.from_dict({**TCBFConfig().to_dict(), **json.loads(args.model_config)})
    except (argparse.ArgumentTypeError, ValueError, ConfigError) as exc:
        print(f"safefilter train: {exc}", file=sys.stderr)
        return 2
    select = args.select or ("val_score" if args.val_fraction > 0 else "last")
    if not 0.0 <= args.val_fraction < 1.0:
        print(f"safefilter train: --val-fraction must be in [0, 1), got {args.val_fraction}", file=sys.stderr)
        return 2
    if args.calibrate_false_safe is not None and (args.val_fraction == 0 or not 0.0 <= args.calibrate_false_safe < 1.0):
        print("safefilter train: --calibrate-false-safe needs --val-fraction > 0 and a rate in [0, 1)", file=sys.stderr)
        return 2
    if select not in SELECTIONS or (select != "last" and args.val_fraction == 0):
        print(
            f"safefilter train: --select must be one of {sorted(SELECTIONS)}, and all but 'last' need "
            f"--val-fraction > 0 (got {select!r}, --val-fraction {args.val_fraction})",
            file=sys.stderr,
        )
        return 2
    command = "safefilter " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:2] == ["train"] else None
    t0 = time.perf_counter()
    parts = load_data(args.data, workers=args.workers, progress=not args.no_progress)
    full, sample_source = join_sources(parts)  # without a robot log: concat, as always
    source_of_drive = dict(zip(full.drive_id.tolist(), sample_source.tolist()))
    by_source = len(set(sample_source.tolist())) > 1 or "robot_log" in sample_source  # per-source scores
    split_seed = args.seed if args.split_seed is None else args.split_seed
    train_full, held_full = split_by_testbed(full, args.holdout, seed=split_seed)
    held = sorted(set(held_full.testbed_id.tolist()))
    select_ds = None
    if args.val_fraction > 0:
        # the selection set comes from the training testbeds: the held-out ones stay unseen
        train_full, select_full = split_by_testbed(train_full, args.val_fraction, seed=split_seed + 1)
        select_ds = _balance(select_full, args.balance, args.seed)
    train_ds = _balance(train_full, args.balance, args.seed)
    val_ds = _balance(held_full, args.balance, args.seed)
    balanced_n = len(train_ds) + len(val_ds) + (len(select_ds) if select_ds is not None else 0)
    print(
        f"{', '.join(map(str, args.data))}: {len(full)} samples ({full.n_unsafe} unsafe); balanced ({args.balance}) "
        f"{balanced_n}; "
        f"train {len(train_ds)} ({train_ds.n_unsafe} unsafe), held out {len(val_ds)} ({val_ds.n_unsafe} unsafe) "
        f"on {len(held)} of {len(np.unique(full.testbed_id))} testbeds"
    )
    config = TrainConfig(
        epochs=args.epochs,
        lr=args.lr,
        batch_size=args.batch_size,
        weight_decay=args.weight_decay,
        seed=args.seed,
        loss=LossConfig(c=c, eps=eps, gamma=args.gamma),
        model=model_config,
        num_threads=args.threads,
        select=select,
        rank_weight=args.rank_weight,
        rank_margin=args.rank_margin,
        next_weight=args.next_weight,
        repeat=_repeat_arg(args.repeat),
    )
    result = train_tcbf(train_ds, select_ds if select_ds is not None else val_ds, config, progress=not args.no_progress)
    model = result.model
    offset = 0.0
    if args.calibrate_false_safe is not None:
        # the zero level is moved on the selection testbeds, never on the reported ones
        assert select_ds is not None  # --calibrate-false-safe needs --val-fraction > 0 (checked above)
        offset = calibrate_offset(model, select_ds, max_false_safe=args.calibrate_false_safe)
        model = with_offset(model, offset)
        print(
            f"calibrated on the selection testbeds: output offset +{offset:.4f} for false-safe "
            f"≤ {args.calibrate_false_safe:.3f} there"
        )
    held_metrics = evaluate_tcbf(model, val_ds, gamma=args.gamma)
    held_full = full.subset(np.isin(full.testbed_id, held))
    unbalanced = evaluate_tcbf(model, held_full, gamma=args.gamma)
    test_metrics: dict[str, Any] | None = None
    if args.test_data:
        tparts = load_data(args.test_data, workers=args.workers, progress=not args.no_progress)
        test, test_source = join_sources(tparts)
        shared = sorted(set(test.testbed_id.tolist()) & set(full.testbed_id.tolist()))
        if shared:
            print(
                f"safefilter train: the test data shares testbeds {shared[:5]}... with the training data",
                file=sys.stderr,
            )
            return 2
        test_metrics = {
            "all": evaluate_tcbf(model, test, gamma=args.gamma).to_dict(),
            "balanced": evaluate_tcbf(model, _balance(test, args.balance, args.seed), gamma=args.gamma).to_dict(),
            "by_difficulty": _by_difficulty(model, test, args.gamma),
            **(
                {
                    "by_source": _by_source(
                        model, test, dict(zip(test.drive_id.tolist(), test_source.tolist())), args.gamma
                    )
                }
                if len(set(test_source.tolist())) > 1 or "robot_log" in test_source
                else {}
            ),
            "data": [str(p) for p in args.test_data],
            "data_sha256": [_sha256(p) for p in args.test_data],
            "testbeds": len(np.unique(test.testbed_id)),
        }
    tradeoff = None
    if 0 < unbalanced.n_unsafe < unbalanced.n:
        from safefilter.barriers.tcbf.tradeoff import tradeoff_curve

        tradeoff = tradeoff_curve(model, held_full)
    baseline: dict[str, Any] | None = None
    if args.baseline_model is not None:
        from safefilter.barriers.tcbf import load_model

        base = load_model(args.baseline_model)
        baseline = {
            "model": str(args.baseline_model),
            "held_out_unbalanced": evaluate_tcbf(base, held_full, gamma=args.gamma).to_dict(),
            "held_out_by_difficulty": _by_difficulty(base, held_full, args.gamma),
        }
        if args.test_data:
            baseline["test"] = {"all": evaluate_tcbf(base, test, gamma=args.gamma).to_dict()}
    seconds = time.perf_counter() - t0
    split = {
        "seed": split_seed,
        "holdout": args.holdout,
        "held_out_testbeds": held,
        "n_full": len(full),
        "n_balanced": balanced_n,
        "balance": args.balance,
        "n_train": len(train_ds),
        "n_held_out": len(val_ds),
        "val_fraction": args.val_fraction,
        "select": select,
        "selection_testbeds": sorted(set(select_ds.testbed_id.tolist())) if select_ds is not None else [],
        "n_selection": len(select_ds) if select_ds is not None else 0,
        "best_epoch": result.best_epoch,
        "calibrate_false_safe": args.calibrate_false_safe,
        "output_offset": offset,
    }
    # the trainer already scored its own model on the selection and train sets; rescore only a calibrated copy
    selection_metrics = None
    if select_ds is not None:
        if model is result.model:
            assert result.metrics is not None  # the trainer scores the validation set it is given
            selection_metrics = result.metrics.to_dict()
        else:
            selection_metrics = evaluate_tcbf(model, select_ds, gamma=args.gamma).to_dict()
    metrics: dict[str, Any] = {
        "held_out": held_metrics.to_dict(),
        "selection": selection_metrics,
        "train": (
            result.train_metrics if model is result.model else evaluate_tcbf(model, train_ds, gamma=args.gamma)
        ).to_dict(),
        "held_out_unbalanced": unbalanced.to_dict(),
        "held_out_by_difficulty": _by_difficulty(model, held_full, args.gamma),
        **(
            {
                "sources": _sources(full, sample_source, held),
                "held_out_by_source": _by_source(model, held_full, source_of_drive, args.gamma),
                "train_by_source": _by_source(model, train_ds, source_of_drive, args.gamma),
            }
            if by_source
            else {}
        ),
        "test": test_metrics,
        "baseline": baseline,
        "tradeoff_held_out": tradeoff.to_dict() if tradeoff is not None else None,
        "split": split,
        "targets": {
            "false_safe_rate_max": 0.05,
            "balanced_accuracy_min": 0.90,
            "cbf_satisfied_min": 0.95,
            "command_ranking_min": 0.90,
        },
    }
    provenance = {
        "command": command,
        "data": [str(p) for p in args.data],
        "data_sha256": [_sha256(p) for p in args.data],
        "data_seeds": [p.metadata.seeds for p in parts],
        "data_creation": [{k: v for k, v in p.metadata.creation.items() if k != "config"} for p in parts],
        "collect_config": [p.metadata.creation.get("config") for p in parts],
        "labels": full.metadata.criteria,
        "patch": {
            "shape": list(full.metadata.patch_shape),
            "resolution": full.metadata.patch_resolution,
            **full.metadata.patch_extra,
        },
        "control_dt": full.metadata.control_dt,
        "train_config": config.to_dict(),
        "split": split,
        "train_seconds": seconds,
        "library": f"safefilter {__version__}",
        "torch": torch.__version__,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    files = save_model(model, args.out / args.name, metrics=metrics, provenance=provenance)
    m = held_metrics
    print(
        f"T-CBF ({model.num_parameters} parameters) trained in {seconds:.0f} s; "
        f"kept epoch {result.best_epoch} ({select})"
    )
    print(
        f"held out (balanced, {m.n} samples): accuracy {m.accuracy:.3f}, safe {m.accuracy_safe:.3f}, "
        f"unsafe {m.accuracy_unsafe:.3f}, false-safe {m.false_safe_rate:.3f}, "
        f"CBF condition {m.cbf_satisfied:.3f} of {m.n_safe_transitions} safe transitions"
    )
    print(
        f"held out: balanced accuracy {m.balanced_accuracy:.3f}, ROC AUC {m.roc_auc:.3f}, command ranking "
        f"{m.command_ranking:.3f} over {m.n_rank_pairs} pairs in {m.n_rank_states} states"
    )
    u = unbalanced
    print(
        f"held out (all samples of those testbeds, {u.n}): accuracy {u.accuracy:.3f}, "
        f"false-safe {u.false_safe_rate:.3f}, CBF condition {u.cbf_satisfied:.3f}"
    )
    for name, d in metrics["held_out_by_difficulty"].items():
        print(
            f"  held out, {name}: {d['n']} samples ({d['n_unsafe']} unsafe): safe acc. "
            f"{_fmt(d['accuracy_safe'])}, unsafe acc. {_fmt(d['accuracy_unsafe'])}, CBF {_fmt(d['cbf_satisfied'])}, "
            f"AUC {_fmt(d.get('roc_auc'))}, ranking {_fmt(d.get('command_ranking'))}"
        )
    if by_source:
        for name, info in metrics["sources"].items():
            h = metrics["held_out_by_source"].get(name)
            tr = metrics["train_by_source"].get(name)
            where = (
                f"held out (all samples): {h['n']}, accuracy {_fmt(h['accuracy'])}, "
                f"false-safe {_fmt(h['false_safe_rate'])}, CBF {_fmt(h['cbf_satisfied'])}"
                if h
                else "no testbed held out: the scores are on its training samples only"
            )
            fit = (
                f"trained on {tr['n']} samples (accuracy {_fmt(tr['accuracy'])})"
                if tr
                else "no sample left after balancing"
            )
            print(
                f"  source {name}: {info['samples']} samples ({info['unsafe']} unsafe) on {info['testbeds']} testbeds, "
                f"{info['held_out_testbeds']} held out; {fit}; {where}"
            )
    if test_metrics is not None:
        for kind in ("balanced", "all"):
            t = test_metrics[kind]
            print(
                f"test ({kind}, {t['n']} samples on {test_metrics['testbeds']} unseen testbeds): accuracy "
                f"{t['accuracy']:.3f} (balanced {_fmt(t['balanced_accuracy'])}), false-safe {t['false_safe_rate']:.3f}, "
                f"CBF condition {t['cbf_satisfied']:.3f}, AUC {_fmt(t['roc_auc'])}, ranking {_fmt(t['command_ranking'])}"
            )
    if tradeoff is not None:
        from safefilter.barriers.tcbf.tradeoff import plot_tradeoff

        png = plot_tradeoff(
            tradeoff,
            args.out / f"{args.name}.tradeoff.png",
            title=f"{args.name}: held-out testbeds, all samples",
            chosen=unbalanced.false_safe_rate,
        )
        d5, b5 = tradeoff.at_false_safe(0.05)
        print(f"trade-off (held out): at false-safe ≤ 0.05 (extra offset {d5:+.3f}) balanced accuracy {b5:.3f}; {png}")
    if baseline is not None:
        b = baseline["held_out_unbalanced"]
        print(
            f"baseline {args.baseline_model} on the same held-out samples: balanced accuracy "
            f"{_fmt(b['balanced_accuracy'])}, false-safe {_fmt(b['false_safe_rate'])}, CBF {_fmt(b['cbf_satisfied'])}, "
            f"AUC {_fmt(b['roc_auc'])}, ranking {_fmt(b['command_ranking'])}"
        )
    print(f"wrote {files.weights}, {files.config}, {files.metrics}")

    if args.dynamics_epochs > 0:
        from safefilter.dynamics.learned import DynamicsTrainConfig, save_learned_dynamics, train_learned_dynamics

        dyn_train = full.subset(~np.isin(full.testbed_id, held))  # the selection testbeds included
        dcfg = DynamicsTrainConfig(epochs=args.dynamics_epochs, seed=args.seed, num_threads=args.threads)
        dres = train_learned_dynamics(dyn_train, held_full, dcfg, progress=not args.no_progress)
        dprov = {
            **provenance,
            "train_config": dcfg.to_dict(),
            "train_seconds": dres.seconds,
            "split": {**split, "n_train": len(dyn_train), "n_held_out": len(held_full), "balanced": False},
        }
        dmetrics: dict[str, Any] = {
            "held_out": dres.metrics.to_dict() if dres.metrics else None,
            "train": dres.train_metrics.to_dict(),
        }
        if test_metrics is not None:
            from safefilter.dynamics.learned import evaluate_dynamics

            dmetrics["test"] = evaluate_dynamics(dres.model, test).to_dict()
        w, j = save_learned_dynamics(dres.model, args.out / args.dynamics_name, metrics=dmetrics, provenance=dprov)
        dm = dres.metrics
        if dm is not None:
            print(
                f"learned dynamics, held out ({dm.n} transitions), RMSE learned / analytic: "
                f"position {dm.position_rmse * 1e3:.1f} / {dm.analytic_position_rmse * 1e3:.1f} mm, "
                f"roll {dm.roll_rmse:.4f} / {dm.analytic_roll_rmse:.4f} rad, "
                f"pitch {dm.pitch_rmse:.4f} / {dm.analytic_pitch_rmse:.4f} rad"
            )
        if "test" in dmetrics:
            dt_ = dmetrics["test"]
            print(
                f"learned dynamics, test ({dt_['n']} transitions), RMSE learned / analytic: "
                f"position {dt_['position_rmse'] * 1e3:.1f} / {dt_['analytic_position_rmse'] * 1e3:.1f} mm, "
                f"roll {dt_['roll_rmse']:.4f} / {dt_['analytic_roll_rmse']:.4f} rad, "
                f"pitch {dt_['pitch_rmse']:.4f} / {dt_['analytic_pitch_rmse']:.4f} rad"
            )
        print(f"wrote {w}, {j}")
    print(json.dumps({"seconds": round(time.perf_counter() - t0, 1)}))
    return 0


register_subcommand("train", "train T-CBF (and the learned dynamics) on a collected dataset", _add_arguments, _run)
