"""``safefilter export --onnx DIR``: the T-CBF network (and the learned dynamics) as ONNX for deployment.

Writes ``DIR/<model>.onnx``, ``DIR/<model>.jvp.onnx``, ``DIR/<dynamics>.onnx``, one JSON sidecar per
graph (``<file>.onnx.json``: input names, shapes, dtypes and conventions, γ and the guard, provenance
with every sha256) and a copy of the model's guard, after checking every graph's onnxruntime output
against torch (:mod:`safefilter.barriers.tcbf.onnx_export`). Read them back with
:meth:`OnnxTCBFBarrier.from_dir(DIR) <safefilter.barriers.tcbf.onnx_barrier.OnnxTCBFBarrier.from_dir>`;
``docs/deploy.md`` walks through it. Needs the ``onnx`` extra (``pip install 'safefilter[onnx]'``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from safefilter.cli import register_subcommand


def _add_arguments(p: argparse.ArgumentParser) -> None:
    # fmt: off
    p.add_argument("--onnx", type=Path, required=True, metavar="DIR", help="folder the ONNX files and their sidecars are written to (created)")
    p.add_argument("--model", default=None, metavar="NAME_OR_FILE", help="a shipped T-CBF name (e.g. tcbf_v1) or a model .json (default: the shipped tcbf_default)")
    p.add_argument("--dynamics", default=None, metavar="NAME_OR_FILE", help="a shipped learned dynamics name or a .json (default: the shipped dynamics_default)")
    p.add_argument("--no-dynamics", action="store_true", help="export the T-CBF only (the ONNX barrier then predicts poses with the analytic model)")
    p.add_argument("--check-rows", type=int, default=64, help="random rows each graph is checked on against torch (default 64)")
    p.add_argument("--seed", type=int, default=0, help="seed of the check inputs (default 0)")
    # fmt: on


def _model_path(value: str | None) -> Path:
    from safefilter.barriers.tcbf.io import default_model_path, shipped_model_path

    if value is None:
        return default_model_path()
    path = Path(value)
    return path if path.suffix in (".json", ".safetensors") or path.exists() else shipped_model_path(value)


def _dynamics_path(value: str | None) -> Path:
    from safefilter.dynamics.learned.io import default_dynamics_path
    from safefilter.errors import FileFormatError

    if value is None:
        return default_dynamics_path()
    path = Path(value)
    if path.suffix in (".json", ".safetensors") or path.exists():
        return path
    shipped = default_dynamics_path().with_name(f"{value}.json")
    if not shipped.is_file():
        names = sorted(p.stem for p in shipped.parent.glob("dynamics*.json"))
        raise FileFormatError(f"no shipped learned dynamics model named {value!r}; shipped: {names}")
    return shipped


def _run(args: argparse.Namespace) -> int:
    from safefilter.barriers.tcbf.onnx_export import export_onnx

    if args.no_dynamics and args.dynamics is not None:
        print("safefilter export: --dynamics and --no-dynamics exclude each other", file=sys.stderr)
        return 2
    dynamics = None if args.no_dynamics else _dynamics_path(args.dynamics)
    result = export_onnx(args.onnx, _model_path(args.model), dynamics, check_rows=args.check_rows, seed=args.seed)
    for graph in (result.tcbf, result.tcbf_jvp, result.dynamics):
        if graph is not None:
            print(
                f"wrote {graph.onnx} (sha256 {graph.sha256[:16]}…, onnxruntime vs torch {graph.max_abs_diff:.1e} "
                f"on {graph.n_checked} rows) and {graph.sidecar.name}"
            )
    if result.guard is not None:
        print(f"wrote {result.guard}")
    return 0


register_subcommand(
    "export", "export the T-CBF (and the learned dynamics) as ONNX with JSON sidecars", _add_arguments, _run
)
