"""Pictures of episodes: a top view of the terrain with trajectories and events.

Figures are built with :class:`matplotlib.figure.Figure` and drawn by the Agg
canvas directly, so nothing here touches pyplot or the global backend.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping

import numpy as np

from safefilter.errors import InputError
from safefilter.terrain.heightmap import HeightMap

__all__ = ["plot_top_view"]

UNKNOWN_COLOR = "#ff00ff"
"""Colour of unknown (NaN) cells in the top view."""

_EVENT_MARKERS = {
    "goal": ("*", "gold"),
    "rollover": ("X", "red"),
    "immobilized": ("s", "darkorange"),
    "off_map": ("D", "purple"),
    "timeout": ("P", "grey"),
}


def _as_points(a, name: str, min_cols: int = 2, allow_single: bool = False) -> np.ndarray:
    p = np.asarray(a, dtype=np.float64)
    if p.ndim == 1 and allow_single:
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] < min_cols:
        raise InputError(f"{name} must have shape (N, ≥{min_cols}) as (x [m], y [m], ...), got {np.shape(a)}")
    return p


def plot_top_view(
    heightmap: HeightMap,
    *,
    trajectories: Mapping[str, Iterable] | None = None,
    events: Iterable[tuple[float, float, str]] | None = None,
    start=None,
    goal=None,
    interventions=None,
    hazards: Iterable | None = None,
    ax=None,
    path: str | os.PathLike | None = None,
    title: str | None = None,
    shade: bool = True,
    dpi: int = 120,
):
    """Top view of a height map with trajectories, events, start and goal.

    Parameters
    ----------
    heightmap : HeightMap
        Terrain; unknown cells are drawn in :data:`UNKNOWN_COLOR`.
    trajectories : dict name → array (T, ≥2), optional
        World (x, y, …) [m] of each run; one coloured line each, in the legend.
    events : iterable of (x, y, label), optional
        Marked points, e.g. where an episode ended ("rollover", "goal", …).
    start : (x, y[, yaw]), optional
        Drawn as a triangle (an arrow shows the yaw when given).
    goal : (x, y), optional
        Drawn as a star.
    interventions : array (N, ≥2), optional
        Points where the safety filter changed the command.
    hazards : iterable of objects with ``x``, ``y``, ``size``, ``kind``, optional
        e.g. ``Testbed.hazards``; drawn as dashed circles.
    ax : matplotlib Axes, optional
        Draw into it; otherwise a new Figure is made.
    path : str or PathLike, optional
        Save the figure there (PNG by extension).
    title : str, optional
    shade : bool
        Hill-shade the heights (relief reads better); the colour bar still gives metres.
    dpi : int
        Resolution of the saved file.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib import colormaps, colors
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.cm import ScalarMappable
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Patch

    if not isinstance(heightmap, HeightMap):
        raise InputError(f"heightmap must be a HeightMap, got {type(heightmap).__name__}")
    if ax is None:
        sx, sy = heightmap.size
        aspect = sy / sx if sx > 0 else 1.0
        fig = Figure(figsize=(9.0, max(3.0, 9.0 * aspect * 0.9 + 1.0)))
        FigureCanvasAgg(fig)
        ax = fig.add_subplot(1, 1, 1)
    else:
        fig = ax.figure

    h = heightmap.heights
    known = heightmap.known
    res = heightmap.resolution
    x0, x1, y0, y1 = heightmap.extent
    extent = (x0 - res / 2, x1 + res / 2, y0 - res / 2, y1 + res / 2)
    vmin, vmax = (float(np.min(h[known])), float(np.max(h[known]))) if known.any() else (0.0, 1.0)
    if vmax <= vmin:
        vmax = vmin + 1e-3
    norm = colors.Normalize(vmin=vmin, vmax=vmax)
    cmap = colormaps["terrain"]
    # image rows are y, columns x: transpose the (x, y) array, origin at the bottom left
    if shade:
        ls = colors.LightSource(azdeg=315, altdeg=45)
        # LightSource works in image orientation: row 0 on top (largest y), columns along x
        top_down = heightmap.filled_view().T[::-1]
        rgb = np.array(ls.shade(top_down, cmap=cmap, norm=norm, blend_mode="soft", vert_exag=1.0, dx=res, dy=res))
        rgb[~known.T[::-1], :3] = colors.to_rgb(UNKNOWN_COLOR)
        ax.imshow(rgb, origin="upper", extent=extent, interpolation="nearest")
    else:
        masked = np.ma.masked_invalid(h.T)
        ax.imshow(
            masked,
            origin="lower",
            extent=extent,
            cmap=cmap.with_extremes(bad=UNKNOWN_COLOR),
            norm=norm,
            interpolation="nearest",
        )
    cbar = fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=ax, fraction=0.035, pad=0.02)
    cbar.set_label("height [m]")

    handles = []
    if not known.all():
        handles.append(Patch(color=UNKNOWN_COLOR, label="unknown"))
    if hazards is not None:
        for hz in hazards:
            ax.add_patch(Circle((hz.x, hz.y), hz.size, fill=False, ls="--", lw=0.8, color="k", alpha=0.6))
    if trajectories:
        for k, (name, traj) in enumerate(trajectories.items()):
            t = _as_points(traj, f"trajectory {name!r}")
            (line,) = ax.plot(t[:, 0], t[:, 1], lw=1.8, color=f"C{k % 10}", label=str(name))
            handles.append(line)
    if interventions is not None:
        iv = _as_points(interventions, "interventions", allow_single=True)
        if len(iv):
            handles.append(ax.scatter(iv[:, 0], iv[:, 1], s=10, c="orangered", zorder=4, label="filter intervened"))
    if start is not None:
        s = np.asarray(start, dtype=np.float64).ravel()
        handles.append(ax.scatter([s[0]], [s[1]], marker="^", s=90, c="lime", edgecolors="k", zorder=5, label="start"))
        if s.size >= 3:
            ax.annotate(
                "",
                xy=(s[0] + 0.3 * np.cos(s[2]), s[1] + 0.3 * np.sin(s[2])),
                xytext=(s[0], s[1]),
                arrowprops=dict(arrowstyle="->", color="k", lw=1.2),
                zorder=5,
            )
    if goal is not None:
        g = np.asarray(goal, dtype=np.float64).ravel()
        handles.append(
            ax.scatter([g[0]], [g[1]], marker="*", s=180, c="yellow", edgecolors="k", zorder=5, label="goal")
        )
    if events is not None:
        seen: set[str] = set()
        for ev in events:
            if len(ev) != 3:
                raise InputError(f"events must be (x, y, label) triples, got {ev!r}")
            ex, ey, label = float(ev[0]), float(ev[1]), str(ev[2])
            marker, color = _EVENT_MARKERS.get(label, ("o", "white"))
            sc = ax.scatter(
                [ex],
                [ey],
                marker=marker,
                s=80,
                c=color,
                edgecolors="k",
                zorder=6,
                label=label if label not in seen else None,
            )
            ax.annotate(label, (ex, ey), xytext=(4, 4), textcoords="offset points", fontsize=8, zorder=6)
            if label not in seen:
                handles.append(sc)
                seen.add(label)
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if title:
        ax.set_title(title)
    if handles:
        ax.legend(handles=handles, loc="upper left", fontsize=8, framealpha=0.8)
    if path is not None:
        fig.savefig(os.fspath(path), dpi=dpi, bbox_inches="tight")
    return fig
