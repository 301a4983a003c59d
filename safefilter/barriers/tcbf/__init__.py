"""T-CBF: the learned traversability barrier — network, loss, training and model files.

:class:`TCBFBarrier` plugs the network into the filter (a
:class:`~safefilter.barriers.base.Barrier` over
:class:`~safefilter.barriers.observation.TerrainObservation` s); this package has no
dependency on the simulator. :func:`export_onnx` writes the network (and the learned
dynamics) as ONNX, and :class:`OnnxTCBFBarrier` runs them on onnxruntime with NumPy around
them (the ``onnx`` extra; ``docs/deploy.md``).
"""

from safefilter.barriers.tcbf.barrier import TCBFBarrier
from safefilter.barriers.tcbf.ensemble import TCBFEnsemble
from safefilter.barriers.tcbf.guard import PatchGuard
from safefilter.barriers.tcbf.io import (
    DEFAULT_MODEL_NAME,
    MODEL_SCHEMA_VERSION,
    ModelFiles,
    ModelInfo,
    default_model_path,
    load_default,
    load_model,
    read_model_info,
    save_ensemble,
    save_model,
    shipped_model_path,
)
from safefilter.barriers.tcbf.loss import LossConfig, LossTerms, tcbf_loss
from safefilter.barriers.tcbf.network import TCBF, TCBFConfig
from safefilter.barriers.tcbf.onnx_barrier import OnnxTCBFBarrier
from safefilter.barriers.tcbf.onnx_export import ExportedGraph, OnnxExport, export_onnx
from safefilter.barriers.tcbf.onnx_io import GuardLimits, OnnxNetwork
from safefilter.barriers.tcbf.train import (
    EpochRecord,
    Metrics,
    TrainConfig,
    TrainResult,
    calibrate_offset,
    evaluate_tcbf,
    train_tcbf,
    with_offset,
)

__all__ = [
    "TCBFBarrier",
    "PatchGuard",
    "OnnxTCBFBarrier",
    "OnnxNetwork",
    "GuardLimits",
    "export_onnx",
    "OnnxExport",
    "ExportedGraph",
    "TCBF",
    "TCBFConfig",
    "TCBFEnsemble",
    "save_ensemble",
    "LossConfig",
    "LossTerms",
    "tcbf_loss",
    "TrainConfig",
    "TrainResult",
    "EpochRecord",
    "Metrics",
    "train_tcbf",
    "evaluate_tcbf",
    "calibrate_offset",
    "with_offset",
    "ModelFiles",
    "ModelInfo",
    "MODEL_SCHEMA_VERSION",
    "DEFAULT_MODEL_NAME",
    "save_model",
    "load_model",
    "read_model_info",
    "default_model_path",
    "shipped_model_path",
    "load_default",
]
