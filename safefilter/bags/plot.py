"""The replay figure: the run over the map with the filter's interventions, and the barrier over time.

Drawn on a :class:`matplotlib.figure.Figure` with the Agg canvas (no global
backend is set, no window opens).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["plot_replay"]


def plot_replay(result: Any, path: str | Path, *, title: str | None = None) -> Path:
    """Top: the mosaic of the maps (height colour), the driven path, start, and the steps where the
    filter intervened. Bottom: ``h_now``, ``h_next`` of the sent and of the filtered command per barrier,
    over time, with the interventions marked.

    Parameters
    ----------
    result : ReplayResult
    path : str or Path
        A ``.png`` (or any format matplotlib writes).
    title : str, optional
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    path = Path(path)
    fig = Figure(figsize=(8.5, 9.0))
    FigureCanvasAgg(fig)
    ax_map = fig.add_axes((0.1, 0.4, 0.8, 0.55))
    ax_h = fig.add_axes((0.1, 0.06, 0.8, 0.26))
    mosaic = result.mosaic
    if mosaic is not None and np.isfinite(mosaic.heights).any():
        x0, x1, y0, y1 = mosaic.extent
        r = mosaic.resolution / 2
        im = ax_map.imshow(
            mosaic.heights.T, origin="lower", extent=(x0 - r, x1 + r, y0 - r, y1 + r), cmap="terrain", aspect="equal"
        )
        fig.colorbar(im, ax=ax_map, fraction=0.04, pad=0.02, label="height [m]")
    xy = result.state[:, :2]
    for s in np.unique(result.segment):
        m = result.segment == s
        ax_map.plot(
            xy[m, 0], xy[m, 1], color="black", lw=1.3, label="recorded path" if s == result.segment[0] else None
        )
    if len(xy):
        ax_map.plot(xy[0, 0], xy[0, 1], "o", color="white", mec="black", ms=7, label="start")
    iv = result.intervened
    if iv.any():
        ax_map.plot(xy[iv, 0], xy[iv, 1], "x", color="orangered", ms=6, mew=1.6, label="filter would intervene")
    ax_map.set_xlabel("x [m]")
    ax_map.set_ylabel("y [m]")
    ax_map.set_aspect("equal")
    ax_map.legend(loc="upper left", fontsize=7, framealpha=0.8)
    ax_map.set_title(title or f"replay: {result.n_interventions} of {result.n_steps} commands changed")
    t = result.time
    for k, name in enumerate(result.barrier_names):
        c = f"C{k % 10}"
        ax_h.plot(t, result.h_now[name], color=c, lw=1.4, label=f"h_now [{name}]")
        ax_h.plot(t, result.h_next_sent[name], color=c, lw=1.0, ls="--", label=f"h_next(sent) [{name}]")
        ax_h.plot(t, result.h_next_filtered[name], color=c, lw=1.0, ls=":", label=f"h_next(filtered) [{name}]")
    if iv.any():
        ax_h.plot(t[iv], np.zeros(int(iv.sum())), "|", color="orangered", ms=9, label="intervened")
    ax_h.axhline(0.0, color="grey", lw=0.8)
    ax_h.set_xlabel("time [s]")
    ax_h.set_ylabel("h")
    ax_h.legend(loc="best", fontsize=7, ncol=2, framealpha=0.8)
    ax_h.grid(alpha=0.3)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path
