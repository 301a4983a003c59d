"""``safefilter model-card``: the numbers of a T-CBF model card, regenerated from the model's own files.

Reads ``<model>.json`` (config, provenance) and ``<model>.metrics.json`` (the metrics ``safefilter train``
computed on the held-out testbeds), runs the probes of :mod:`safefilter.barriers.tcbf.probes` on the
weights, and prints Markdown tables (or writes them with ``--out``). Every figure in
``safefilter/models/MODEL_CARD.md`` comes from this command.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from safefilter.cli import register_subcommand

_COLUMNS = (
    ("n", "samples", "{:d}"),
    ("n_unsafe", "unsafe", "{:d}"),
    ("balanced_accuracy", "balanced acc.", "{:.3f}"),
    ("accuracy", "accuracy", "{:.3f}"),
    ("false_safe_rate", "false-safe", "{:.3f}"),
    ("cbf_satisfied", "CBF condition", "{:.3f}"),
    ("roc_auc", "ROC AUC", "{:.3f}"),
    ("command_ranking", "command ranking", "{:.3f}"),
    ("n_rank_states", "ranked states", "{:d}"),
)


def _add_arguments(p: argparse.ArgumentParser) -> None:
    # fmt: off
    p.add_argument("model", type=Path, nargs="?", default=None, help="the model's .json (default: the shipped tcbf_default)")
    p.add_argument("--out", type=Path, default=None, help="write the Markdown here instead of printing it")
    # fmt: on


def _cell(d: dict[str, Any] | None, key: str, fmt: str) -> str:
    if not d or d.get(key) is None:
        return "—"
    v = d[key]
    if isinstance(v, float) and math.isnan(v):
        return "—"
    return fmt.format(int(v) if fmt.endswith("d}") else float(v))


def _row(name: str, d: dict[str, Any] | None) -> str:
    return "| " + " | ".join([name] + [_cell(d, k, f) for k, _, f in _COLUMNS]) + " |"


def metrics_table(metrics: dict[str, Any]) -> list[str]:
    """Markdown rows of every set in a metrics JSON written by ``safefilter train``."""
    lines = ["| set | " + " | ".join(title for _, title, _ in _COLUMNS) + " |", "|---" * (len(_COLUMNS) + 1) + "|"]
    for key, name in (
        ("train", "train"),
        ("selection", "selection (chooses the epoch, calibrates)"),
        ("held_out", "held-out testbeds, as trained (balanced or not)"),
        ("held_out_unbalanced", "held-out testbeds, all samples"),
    ):
        if metrics.get(key) is not None:
            lines.append(_row(name, metrics[key]))
    for fam, d in (metrics.get("held_out_by_difficulty") or {}).items():
        lines.append(_row(f"— held out, {fam}", d))
    base = metrics.get("baseline")
    if base:
        lines.append(_row(f"baseline `{Path(base['model']).name}`, same held-out samples", base["held_out_unbalanced"]))
        for fam, d in (base.get("held_out_by_difficulty") or {}).items():
            lines.append(_row(f"— baseline, held out, {fam}", d))
    test = metrics.get("test")
    if test:
        lines.append(_row(f"test testbeds ({test.get('testbeds')}), all samples", test.get("all")))
        for fam, d in (test.get("by_difficulty") or {}).items():
            lines.append(_row(f"— test, {fam}", d))
    return lines


def targets_lines(metrics: dict[str, Any]) -> list[str]:
    """Whether the held-out (all samples) figures meet the targets stored with the metrics."""
    t = metrics.get("targets") or {}
    m = metrics.get("held_out_unbalanced") or {}
    checks = [
        ("false-safe", "false_safe_rate", t.get("false_safe_rate_max"), "≤"),
        ("balanced accuracy", "balanced_accuracy", t.get("balanced_accuracy_min", t.get("accuracy_min")), "≥"),
        ("CBF condition", "cbf_satisfied", t.get("cbf_satisfied_min"), "≥"),
        ("command ranking", "command_ranking", t.get("command_ranking_min"), "≥"),
    ]
    out = []
    for name, key, target, op in checks:
        if target is None:
            continue
        v = m.get(key)
        if v is None:
            out.append(f"- {name}: target {op} {target}, not measured")
            continue
        ok = v <= target if op == "≤" else v >= target
        out.append(f"- {name}: {v:.3f} (target {op} {target}) — {'met' if ok else 'not met'}")
    return out


def probe_lines(model) -> list[str]:
    """Markdown table of :func:`~safefilter.barriers.tcbf.probes.run_probes` on ``model``."""
    from safefilter.barriers.tcbf.probes import run_probes

    results = run_probes(model)
    lines = ["| probe | commands (v, ω) | expected | h | right |", "|---|---|---|---|---|"]
    keys = list(dict.fromkeys((r.probe, r.expect) for r in results))
    for probe, expect in keys:
        rs = [r for r in results if r.probe == probe and r.expect == expect]
        # one row per (probe, expectation): few commands are listed, many are summarized as a range
        if len(rs) <= 3:
            for r in rs:
                right = "yes" if r.ok else "**no**"
                lines.append(f"| {probe} | ({r.v:g}, {r.omega:g}) | {expect} | {r.h:+.3f} | {right} |")
        else:
            hs = [r.h for r in rs]
            n_ok = sum(r.ok for r in rs)
            right = f"{n_ok} of {len(rs)}" if n_ok < len(rs) else f"all {len(rs)}"
            lines.append(f"| {probe} | {len(rs)} over the box | {expect} | {min(hs):+.3f} … {max(hs):+.3f} | {right} |")
    return lines


def _run(args: argparse.Namespace) -> int:
    from safefilter.barriers.tcbf.io import default_model_path, load_model

    path = args.model or default_model_path()
    info = json.loads(Path(path).read_text())
    model = load_model(path)
    metrics_path = Path(path).with_name(info.get("metrics_file") or Path(path).stem + ".metrics.json")
    metrics = json.loads(metrics_path.read_text()).get("metrics", {}) if metrics_path.is_file() else {}
    prov = info.get("provenance") or {}
    split = metrics.get("split") or prov.get("split") or {}
    lines = [
        f"## `{Path(path).stem}`",
        "",
        f"{model.num_parameters:,} parameters; γ = {(prov.get('train_config') or {}).get('loss', {}).get('gamma')}; "
        f"output offset {model.config.output_offset:+.4f}; created {info.get('created_utc')}.",
        "",
        f"Trained by: `{prov.get('command')}`",
        "",
        f"Data: {prov.get('data')} — {split.get('n_full')} samples, split by testbed "
        f"({len(split.get('held_out_testbeds') or [])} held out), balance {split.get('balance')}; "
        f"training took {prov.get('train_seconds', float('nan')):.0f} s.",
    ]
    for c in prov.get("data_creation") or []:
        if c.get("source") == "branch log":
            lines.append(
                f"Branch log: {c.get('chunks')} chunks, collection {c.get('collection_seconds', 0):.0f} s with "
                f"{c.get('collection_workers')} worker(s); branch config {json.dumps(c.get('branch_config'))}."
            )
    lines += ["", "### Metrics", ""] + metrics_table(metrics)
    lines += ["", "### Targets (held-out testbeds, all samples)", ""] + targets_lines(metrics)
    curve = metrics.get("tradeoff_held_out")
    if curve:
        lines += ["", "### Trade-off (held-out testbeds, all samples; extra offset δ on the model as shipped)", ""]
        lines += ["| δ | false-safe | safe called safe | balanced accuracy |", "|---|---|---|---|"]
        fs = curve["false_safe"]
        for target in (0.20, 0.10, 0.05, 0.02, 0.01):
            ok = [i for i, v in enumerate(fs) if v <= target + 1e-12]
            if ok:
                i = ok[0]
                lines.append(
                    f"| {curve['delta'][i]:+.3f} | {fs[i]:.3f} | {curve['safe_accuracy'][i]:.3f} | "
                    f"{curve['balanced_accuracy'][i]:.3f} |"
                )
    lines += ["", "### Probes", ""] + probe_lines(model)
    text = "\n".join(lines) + "\n"
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
        print(f"wrote {args.out}")
    else:
        print(text, end="")
    return 0


register_subcommand("model-card", "print a T-CBF model's metrics, targets and probes as Markdown", _add_arguments, _run)
