"""The false-safe / accuracy trade-off of a trained T-CBF: what moving its zero level buys.

A model is one curve: raising its output offset δ (``h' = h − δ``) calls fewer samples safe,
lowering the false-safe rate and the accuracy on safe samples together. :func:`tradeoff_curve`
traces that curve on a labelled set; ``safefilter train`` stores it with the metrics (held-out
testbeds, all samples) and plots it next to the model (``<name>.tradeoff.png``), with the
offset the calibration chose marked.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from safefilter.barriers.tcbf.network import TCBF
from safefilter.data.dataset import TransitionDataset
from safefilter.errors import InputError

__all__ = ["TradeoffCurve", "tradeoff_curve", "plot_tradeoff"]


@dataclass(frozen=True)
class TradeoffCurve:
    """Rates at extra offsets δ (``h − δ ≥ 0`` is "safe").

    Attributes
    ----------
    delta : ndarray
        Extra offsets [h units], increasing (0 is the model as it is).
    false_safe, safe_accuracy, balanced_accuracy : ndarray
        Fraction of unsafe samples called safe; of safe samples called safe; their balanced accuracy.
    """

    delta: np.ndarray
    false_safe: np.ndarray
    safe_accuracy: np.ndarray
    balanced_accuracy: np.ndarray

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready lists."""
        return {k: [float(v) for v in getattr(self, k)] for k in self.__dataclass_fields__}

    def at_false_safe(self, rate: float) -> tuple[float, float]:
        """(δ, balanced accuracy) of the smallest δ whose false-safe rate is at most ``rate``."""
        ok = np.flatnonzero(self.false_safe <= rate + 1e-12)
        if ok.size == 0:
            return float("nan"), float("nan")
        return float(self.delta[ok[0]]), float(self.balanced_accuracy[ok[0]])


def tradeoff_curve(
    model: TCBF, dataset: TransitionDataset, *, deltas: np.ndarray | None = None, batch_size: int = 256
) -> TradeoffCurve:
    """The curve of :class:`TradeoffCurve` on ``dataset`` (it must hold safe and unsafe samples)."""
    from safefilter.barriers.tcbf.train import _predict_dataset

    data, h_t, _ = _predict_dataset(model, dataset, batch_size)
    h = h_t.detach().cpu().double().numpy()
    unsafe = data.unsafe.cpu().numpy()
    if unsafe.all() or not unsafe.any():
        raise InputError("a trade-off curve needs both safe and unsafe samples")
    if deltas is None:
        lo, hi = np.quantile(h, [0.01, 0.99])
        deltas = np.linspace(min(lo, 0.0) - 0.05, max(hi, 0.0) + 0.05, 81)
    deltas = np.sort(np.asarray(deltas, dtype=np.float64))
    safe_called = h[None, :] - deltas[:, None] >= 0
    fs = safe_called[:, unsafe].mean(axis=1)
    sa = safe_called[:, ~unsafe].mean(axis=1)
    return TradeoffCurve(deltas, fs, sa, 0.5 * (sa + 1.0 - fs))


def plot_tradeoff(curve: TradeoffCurve, path: str | Path, *, title: str = "", chosen: float | None = None) -> Path:
    """Save the curve (false-safe rate against accuracy on safe samples) as a PNG."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5.5, 4.2))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(curve.false_safe, curve.safe_accuracy, "-", color="tab:blue", label="moving the zero level")
    i0 = int(np.argmin(np.abs(curve.delta)))
    ax.plot(curve.false_safe[i0], curve.safe_accuracy[i0], "o", color="tab:blue", label="the model as saved (δ = 0)")
    if chosen is not None:
        ax.axvline(chosen, color="tab:red", ls="--", lw=1, label=f"false-safe {chosen:.3f} (model as shipped)")
    ax.axvline(0.05, color="0.5", ls=":", lw=1, label="target 0.05")
    ax.set_xlabel("false-safe rate (unsafe samples called safe)")
    ax.set_ylabel("safe samples called safe")
    ax.set_xlim(0, 0.5)
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    if title:
        ax.set_title(title, fontsize=9)
    out = Path(path)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    return out
