"""``safefilter safe-region``: the T-CBF paper's Figure 2 — where h ≥ 0 from a fixed pose.

From a pose on a generated testbed, sweep the commands (v, ω) on a grid, evaluate
``h_next(u)`` of :class:`~safefilter.barriers.tcbf.TCBFBarrier` with the shipped (or a
given) model and draw

* left: the robot's local elevation map (top view; grey = unknown), the predicted
  next positions of every command of the grid and, for a coarser subset, the arc the
  command would drive over ``--arc`` seconds, green where h_next ≥ 0, red where < 0;
* right: h_next over the (v, ω) plane with its zero contour.

The local map is built like the training data's (:mod:`safefilter.data.collect`):
what the robot's camera saw on a straight ``lead_in`` approach to the pose and from
the pose itself (:class:`~safefilter.sim.localmap.LocalMapper`; no physics needed);
the robot's z, roll and pitch are those of the analytic model standing on the terrain.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from safefilter.cli import register_subcommand

if TYPE_CHECKING:
    from safefilter.terrain.heightmap import HeightMap

__all__ = ["SafeRegion", "safe_region", "plot_safe_region", "default_pose"]


@dataclass(frozen=True)
class SafeRegion:
    """h_next over a command grid from one pose.

    Attributes
    ----------
    v, omega : ndarray (nv,), (nw,)
        Grid axes [m/s], [rad/s].
    h : ndarray (nv, nw)
        h_next(v_i, ω_j).
    next_states : ndarray (nv, nw, 6)
        The dynamics model's next states.
    h_now : float
    state : ndarray (6,)
    heightmap : HeightMap
        The local map the barrier read.
    """

    v: np.ndarray
    omega: np.ndarray
    h: np.ndarray
    next_states: np.ndarray
    h_now: float
    state: np.ndarray
    heightmap: HeightMap


def default_pose(testbed) -> tuple[float, float, float]:
    """0.8 m before the edge of the first hazard on the start–goal line, facing it (else the start)."""
    x0, y0, yaw = testbed.start
    on_line = [hz for hz in testbed.hazards if hz.on_line]
    if not on_line:
        return float(x0), float(y0), float(yaw)
    hz = min(on_line, key=lambda h: math.hypot(h.x - x0, h.y - y0))
    d = hz.size + 0.8
    return float(hz.x - d * math.cos(yaw)), float(hz.y - d * math.sin(yaw)), float(yaw)


def _local_map(testbed, pose, lead_in: float = 1.2, step: float = 0.3):
    import torch

    from safefilter.dynamics import KinodynamicModel, rotation_matrix_from_rpy
    from safefilter.sim.localmap import LocalMapConfig, LocalMapper, local_heightmap

    hm = testbed.heightmap
    cfg = LocalMapConfig()
    x, y, yaw = pose
    kin = KinodynamicModel()
    t = lambda v: torch.tensor(float(v), dtype=torch.float64)  # noqa: E731
    state = kin.pose_on_terrain(t(x), t(y), t(yaw), hm).numpy()
    mapper = LocalMapper(cfg, hm)
    c, s = math.cos(yaw), math.sin(yaw)
    for k in range(int(math.floor(lead_in / step + 1e-9)), 0, -1):
        bx, by = x - k * step * c, y - k * step * s
        if bool(hm.contains(bx, by)):
            ground = float(hm.height_at(bx, by))
            mapper.observe(
                (bx + cfg.camera_forward * c, by + cfg.camera_forward * s, ground + cfg.camera_height), yaw=yaw
            )
    R = np.asarray(rotation_matrix_from_rpy(state[3], state[4], state[5]))
    r = kin.robot.wheel_radius
    mapper.observe(state[:3] + R @ np.array([cfg.camera_forward, 0.0, cfg.camera_height - r]), yaw=yaw, pitch=state[4])
    elev, known, origin = mapper.window(x, y)
    return state, local_heightmap({"elevation": elev, "known": known, "map_origin": origin}, cfg.resolution)


def safe_region(
    barrier,
    testbed,
    pose,
    *,
    v_range: tuple[float, float] = (-0.8, 2.1),
    omega_range: tuple[float, float] = (-2.7, 2.7),
    n_v: int = 30,
    n_omega: int = 31,
    last_command=(0.0, 0.0),
    dt: float = 0.1,
) -> SafeRegion:
    """Evaluate ``barrier.h_next`` on a (v, ω) grid from ``pose`` on ``testbed`` (see the module docstring)."""
    import torch

    from safefilter.barriers.observation import TerrainObservation

    state, local = _local_map(testbed, pose)
    obs = TerrainObservation(state=state, heightmap=local, last_command=np.asarray(last_command, float), dt=dt)
    v = np.linspace(*v_range, n_v)
    w = np.linspace(*omega_range, n_omega)
    U = np.stack(np.meshgrid(v, w, indexing="ij"), axis=-1).reshape(-1, 2)
    with torch.no_grad():
        h = barrier.h_next(obs, torch.as_tensor(U, dtype=barrier.dtype)).numpy().astype(np.float64)
    nxt = barrier.predicted_poses(obs, U)
    return SafeRegion(
        v, w, h.reshape(n_v, n_omega), nxt.reshape(n_v, n_omega, 6), float(barrier.h_now(obs)), state, local
    )


def _arc(state: np.ndarray, u: np.ndarray, seconds: float, kin, steps: int = 12) -> np.ndarray:
    """Planar Ackermann arc (x, y) of a command held for ``seconds`` (speed and steering limits applied)."""
    import torch

    lim = kin.limit_command(torch.as_tensor(u, dtype=torch.float64)).numpy()
    t = np.linspace(0.0, seconds, steps)
    v, w = lim
    yaw = state[5] + w * t
    if abs(w) < 1e-9:
        return np.stack([state[0] + v * t * math.cos(state[5]), state[1] + v * t * math.sin(state[5])], axis=1)
    return np.stack(
        [state[0] + v / w * (np.sin(yaw) - math.sin(state[5])), state[1] - v / w * (np.cos(yaw) - math.cos(state[5]))],
        axis=1,
    )


def plot_safe_region(region: SafeRegion, path, *, arc_seconds: float = 1.0, title: str | None = None, dpi: int = 120):
    """Draw the two panels (module docstring) into a new Figure and save it; returns the Figure."""
    from matplotlib import colormaps, colors
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from safefilter.dynamics import KinodynamicModel

    fig = Figure(figsize=(12.5, 5.2))
    FigureCanvasAgg(fig)
    ax, ax2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    st = region.state
    hm = region.heightmap
    half = 1.1
    res = hm.resolution
    i0 = max(int((st[0] - half - hm.origin[0]) / res), 0)
    i1 = min(int((st[0] + half - hm.origin[0]) / res) + 1, hm.shape[0])
    j0 = max(int((st[1] - half - hm.origin[1]) / res), 0)
    j1 = min(int((st[1] + half - hm.origin[1]) / res) + 1, hm.shape[1])
    crop = hm.heights[i0:i1, j0:j1]
    ext = (
        hm.origin[0] + (i0 - 0.5) * res,
        hm.origin[0] + (i1 - 0.5) * res,
        hm.origin[1] + (j0 - 0.5) * res,
        hm.origin[1] + (j1 - 0.5) * res,
    )
    cmap = colormaps["terrain"].with_extremes(bad="0.7")
    im = ax.imshow(np.ma.masked_invalid(crop.T), origin="lower", extent=ext, cmap=cmap, interpolation="nearest")
    fig.colorbar(im, ax=ax, label="elevation [m] (grey: unknown)", shrink=0.85)
    kin = KinodynamicModel()
    nv, nw = region.h.shape
    for i in range(0, nv, max(nv // 10, 1)):
        for j in range(0, nw, max(nw // 10, 1)):
            xy = _arc(st, np.array([region.v[i], region.omega[j]]), arc_seconds, kin)
            ax.plot(xy[:, 0], xy[:, 1], color="tab:green" if region.h[i, j] >= 0 else "tab:red", lw=0.8, alpha=0.7)
    nxt = region.next_states.reshape(-1, 6)
    safe = region.h.reshape(-1) >= 0
    ax.scatter(nxt[safe, 0], nxt[safe, 1], s=5, c="tab:green", label="next position, h ≥ 0")
    ax.scatter(nxt[~safe, 0], nxt[~safe, 1], s=5, c="tab:red", label="next position, h < 0")
    c, s = math.cos(st[5]), math.sin(st[5])
    ax.arrow(st[0], st[1], 0.25 * c, 0.25 * s, width=0.012, color="k", length_includes_head=True, label="robot")
    ax.set_xlim(ext[0], ext[1])
    ax.set_ylim(ext[2], ext[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="upper left", fontsize=7)
    ax.set_title(f"arcs of (v, ω) held {arc_seconds:g} s; h_now = {region.h_now:.3f}", fontsize=9)
    lim = float(np.max(np.abs(region.h))) or 1.0
    im2 = ax2.imshow(
        region.h.T,
        origin="lower",
        aspect="auto",
        cmap=colormaps["RdYlGn"],
        norm=colors.TwoSlopeNorm(vcenter=0.0, vmin=-lim, vmax=lim),
        extent=(region.v[0], region.v[-1], region.omega[0], region.omega[-1]),
    )
    if region.h.min() < 0 < region.h.max():
        ax2.contour(region.v, region.omega, region.h.T, levels=[0.0], colors="k", linewidths=1.2)
    fig.colorbar(im2, ax=ax2, label="h_next (≥ 0 safe)", shrink=0.85)
    ax2.set_xlabel("v [m/s]")
    ax2.set_ylabel("ω [rad/s]")
    ax2.set_title(f"h_next over the commands: {safe.mean() * 100:.0f} % with h ≥ 0", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    return fig


def _add_arguments(p: argparse.ArgumentParser) -> None:
    # one option per line: they read as a table
    # fmt: off
    p.add_argument("--out", type=Path, required=True, help="output folder for safe_region.png")
    p.add_argument("--testbed", default="medium", help="difficulty of the generated testbed (default medium)")
    p.add_argument("--seed", type=int, default=10_002, help="testbed seed (default 10002, an evaluation testbed)")
    p.add_argument("--pose", type=float, nargs=3, metavar=("X", "Y", "YAW"), help="robot pose [m, m, rad] (default 0.8 m before the first hazard on the start–goal line)")
    p.add_argument("--model", type=Path, help="T-CBF model JSON (default: the shipped model)")
    p.add_argument("--grid", type=int, nargs=2, default=(30, 31), metavar=("NV", "NW"), help="grid size (default 30 31)")
    p.add_argument("--arc", type=float, default=1.0, help="arc length in seconds of each drawn command (default 1)")
    # fmt: on


def _run(args: argparse.Namespace) -> int:
    from safefilter.barriers.tcbf.barrier import TCBFBarrier
    from safefilter.terrain import generate

    barrier = TCBFBarrier.from_file(args.model)
    testbed = generate(args.testbed, seed=args.seed)
    pose = tuple(args.pose) if args.pose is not None else default_pose(testbed)
    region = safe_region(barrier, testbed, pose, n_v=args.grid[0], n_omega=args.grid[1])
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "safe_region.png"
    plot_safe_region(
        region,
        path,
        arc_seconds=args.arc,
        title=f"T-CBF safe commands, {args.testbed} testbed seed {args.seed}, pose "
        f"({pose[0]:.2f}, {pose[1]:.2f}, {pose[2]:.2f})",
    )
    print(
        f"h_now {region.h_now:.3f}; h_next ≥ 0 for {(region.h >= 0).mean() * 100:.1f} % of "
        f"{region.h.size} commands; h_next in [{region.h.min():.3f}, {region.h.max():.3f}]"
    )
    print(f"wrote {path}")
    return 0


register_subcommand(
    "safe-region", "draw the commands T-CBF deems safe from a pose (the paper's Figure 2)", _add_arguments, _run
)
