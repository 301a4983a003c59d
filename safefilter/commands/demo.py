"""``safefilter demo``: drive the crawler over a rock testbed with and without the T-CBF filter.

What it does
------------
One medium-difficulty testbed of the evaluation split
(:func:`~safefilter.terrain.generate` ``("medium", seed=DEMO_TESTBED_SEED)``;
its straight start–goal line crosses a hazard) in the MuJoCo world
(:class:`~safefilter.sim.TerrainEnv`). The nominal planner is
:class:`~safefilter.nominal.GoalStabilityMPC` (goal + stability cost, K
samples, planning on the robot's local elevation map). It drives the testbed
twice through :func:`~safefilter.loop.episode.run_episode`:

* **without filter**: the planner's commands go straight to the robot;
* **with filter**: every command goes through
  ``SafetyFilter([TCBFBarrier.from_file()], ...)``: the T-CBF model shipped
  with the package (:func:`~safefilter.barriers.tcbf.load_default`), with the
  γ it was trained with.

Infeasibility policy: ``"slack"`` (the minimum-violation QP) by default. The
learned barrier saturates where it is sure that terrain is unsafe, so at a
nominal command deep in such a region its gradient nearly vanishes and the
linearized QP has no solution in the command box. With ``"brake"`` the
robot then stops, and since the planner keeps proposing the same command it
stays stopped: on 6 medium eval testbeds (10000–10005, K = 800, 30 s) every
drive timed out, braking on 51–99 % of its steps; with ``"slack"`` 2 of the 6
reached the goal (10000, 10002), and 10006–10008 did too. The slack policy returns
the command with the least linearized violation instead, which keeps the
robot moving along the barrier's safest direction (status ``"relaxed"``,
counted as an intervention; its margin can be negative).

It prints a side-by-side table (reached the goal, time, mean and max |roll|
and |pitch|, the unsafe event, filter interventions) and writes
``demo.png`` (terrain, both trajectories, where the filter intervened, and
roll/pitch over time) and ``demo.json`` (both episodes' summaries) to ``--out``.

The testbed was chosen because it shows the difference; one testbed says
little about the rates — those come from the benchmark.

``safefilter demo --analytic`` runs the older analytic demo instead (a
unicycle past a circular obstacle, distance barrier; no MuJoCo, no model).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, TypedDict

from safefilter.cli import register_subcommand

DEMO_TESTBED_SEED = 10_008
"""Eval-split seed of the demo's medium testbed."""

DEMO_DIFFICULTY = "medium"
U_MIN = (-0.8, -1.5)  # v [m/s], ω [rad/s]: the planner's box
U_MAX = (1.0, 1.5)


class _AnalyticScene(TypedDict):
    start: tuple[float, float, float]
    goal: tuple[float, float]
    obstacle: tuple[float, float]
    radius: float
    dt: float
    u_min: tuple[float, float]
    u_max: tuple[float, float]


_ANALYTIC = _AnalyticScene(
    start=(0.0, 0.0, 0.0),  # x [m], y [m], heading [rad]
    goal=(4.0, 0.0),  # [m]
    obstacle=(2.0, 0.1),  # [m], on the straight start→goal line
    radius=0.5,  # [m]
    dt=0.05,  # [s]
    u_min=(0.0, -2.0),  # v [m/s], ω [rad/s]
    u_max=(1.0, 2.0),
)


def _demo_arguments(p: argparse.ArgumentParser) -> None:
    # one option per line: they read as a table
    # fmt: off
    p.add_argument("--out", type=Path, default=Path("out"), help="output folder (default ./out)")
    p.add_argument("--analytic", action="store_true", help="run the analytic unicycle demo instead (no physics, no model)")
    p.add_argument("--seed", type=int, default=DEMO_TESTBED_SEED, help=f"testbed seed (default {DEMO_TESTBED_SEED}, eval split)")
    p.add_argument("--samples", type=int, default=800, help="planner samples K (default 800)")
    p.add_argument("--timeout", type=float, default=40.0, help="simulated seconds per drive (default 40)")
    p.add_argument("--steps", type=int, default=None, help="stop each drive after this many control steps (default: until the episode ends; analytic demo: 600)")
    p.add_argument("--solver", default="closed_form", help="QP backend (default closed_form)")
    p.add_argument("--on-infeasible", default="slack", help="the filter's infeasibility policy (default slack; see the module docstring)")
    p.add_argument("--planner-seed", type=int, default=0, help="seed of the planner's sampler (default 0)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    # fmt: on


def _demo_run(args: argparse.Namespace) -> int:
    if args.analytic:
        return _analytic(args)
    return _terrain(args)


# ---------------------------------------------------------------------- the T-CBF demo
def _yes(b: bool) -> str:
    return "yes" if b else "no"


def format_table(runs: dict[str, Any]) -> str:
    """The side-by-side table of :class:`~safefilter.loop.episode.EpisodeResult` by label."""
    labels = list(runs)
    rows = [
        ("reached the goal", lambda r: _yes(r.success)),
        ("end event", lambda r: r.event or "max_steps"),
        ("time [s]", lambda r: f"{r.time_s:.1f}"),
        ("path length [m]", lambda r: f"{r.path_length:.2f}"),
        ("final distance [m]", lambda r: f"{r.final_distance:.2f}"),
        ("mean |roll| [rad]", lambda r: f"{r.mean_abs_roll:.3f}"),
        ("max |roll| [rad]", lambda r: f"{r.max_abs_roll:.3f}"),
        ("mean |pitch| [rad]", lambda r: f"{r.mean_abs_pitch:.3f}"),
        ("max |pitch| [rad]", lambda r: f"{r.max_abs_pitch:.3f}"),
        ("unsafe event", lambda r: r.event if r.unsafe else "none"),
        ("filter interventions", lambda r: f"{r.n_interventions} / {r.n_steps}" if r.filtered else "-"),
        (
            "  relaxed (slack) / braked",
            lambda r: (
                (f"{r.status.count('relaxed')} / {sum(s.startswith('fallback') for s in r.status)}")
                if r.filtered
                else "-"
            ),
        ),
    ]
    w0 = max(len(name) for name, _ in rows) + 2
    w = max(16, *(len(label) + 2 for label in labels))
    lines = [f"{'':<{w0}}" + "".join(f"{label:>{w}}" for label in labels)]
    lines.append("-" * len(lines[0]))
    for name, cell in rows:
        lines.append(f"{name:<{w0}}" + "".join(f"{cell(runs[label]):>{w}}" for label in labels))
    return "\n".join(lines)


def plot_demo(testbed: Any, runs: dict[str, Any], path: Path, *, title: str | None = None) -> Path:
    """Top view (terrain, trajectories, interventions, end events) above roll/pitch over time."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from safefilter.eval.plots import plot_top_view

    fig = Figure(figsize=(9.0, 9.5))
    FigureCanvasAgg(fig)
    ax_map = fig.add_axes((0.08, 0.36, 0.86, 0.6))
    ax_t = fig.add_axes((0.08, 0.06, 0.78, 0.23))
    # where each run ended (the goal itself has its own marker)
    events = [(r.states[-1, 0], r.states[-1, 1], r.event) for r in runs.values() if r.event not in (None, "goal")]
    filtered = [r for r in runs.values() if r.filtered]
    interventions = np.concatenate([r.intervention_points for r in filtered]) if filtered else None
    plot_top_view(
        testbed.heightmap,
        trajectories={label: r.states for label, r in runs.items()},
        events=events,
        start=testbed.start,
        goal=testbed.goal,
        interventions=interventions,
        hazards=testbed.hazards,
        ax=ax_map,
        title=title,
    )
    for k, (label, r) in enumerate(runs.items()):
        c = f"C{k % 10}"
        ax_t.plot(r.time, np.abs(r.roll), color=c, lw=1.4, label=f"|roll|, {label}")
        ax_t.plot(r.time, np.abs(r.pitch), color=c, lw=1.0, ls="--", label=f"|pitch|, {label}")
        if r.filtered and r.n_interventions:
            t_iv = r.time[:-1][r.intervened]
            ax_t.plot(t_iv, np.zeros_like(t_iv), "|", color="orangered", ms=8, label="filter intervened")
    ax_t.set_xlabel("time [s]")
    ax_t.set_ylabel("[rad]")
    ax_t.legend(loc="upper left", fontsize=7, ncol=3, framealpha=0.8)
    ax_t.grid(alpha=0.3)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def _terrain(args: argparse.Namespace) -> int:
    import numpy as np
    import torch

    from safefilter.barriers.tcbf import load_default
    from safefilter.barriers.tcbf.barrier import TCBFBarrier
    from safefilter.errors import FileFormatError
    from safefilter.filter import SafetyFilter
    from safefilter.loop.episode import run_episode
    from safefilter.nominal import GoalStabilityMPC
    from safefilter.sim import TerrainEnv
    from safefilter.terrain.generate import generate, seed_split

    if args.samples < 3:
        print("safefilter demo: --samples must be ≥ 3", file=sys.stderr)
        return 2
    if args.steps is not None and args.steps < 1:
        print("safefilter demo: --steps must be ≥ 1", file=sys.stderr)
        return 2
    if not (math.isfinite(args.timeout) and args.timeout > 0):
        print("safefilter demo: --timeout must be a positive number of seconds", file=sys.stderr)
        return 2
    t_start = time.perf_counter()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small batches: one thread is fastest and leaves the other cores alone
    try:
        try:
            barrier = TCBFBarrier.from_file()  # the shipped model, with the γ it was trained with
        except FileFormatError:
            load_default()  # says that no model is shipped, when that is why
            raise
        testbed = generate(DEMO_DIFFICULTY, seed=args.seed)
        env = TerrainEnv(heightmap=testbed.heightmap, start=testbed.start, goal=testbed.goal, timeout=args.timeout)
        split = seed_split(args.seed) or "no"
        start, goal = (tuple(round(float(v), 2) for v in p) for p in (testbed.start[:2], testbed.goal))
        print(
            f"T-CBF demo: {DEMO_DIFFICULTY} testbed, seed {args.seed} ({split} split), "
            f"{testbed.heightmap.size[0]:.1f} m × {testbed.heightmap.size[1]:.1f} m, start {start} → goal {goal}"
        )
        print(
            f"planner: GoalStabilityMPC (goal + stability cost, K = {args.samples}, T = 10, local map); "
            f"filter: SafetyFilter([TCBFBarrier(shipped model, gamma={barrier.gamma:g})], "
            f"solver={args.solver!r}, on_infeasible={args.on_infeasible!r})"
        )
        flt = SafetyFilter([barrier], U_MIN, U_MAX, solver=args.solver, on_infeasible=args.on_infeasible)
        runs = {}
        for label, safety_filter in (("without filter", None), ("with T-CBF filter", flt)):
            planner = GoalStabilityMPC(samples=args.samples, u_min=U_MIN, u_max=U_MAX)
            if not args.no_progress:
                print(f"driving {label} ...", flush=True)
            t0 = time.perf_counter()
            runs[label] = run_episode(
                env,
                planner,
                safety_filter,
                seed=args.planner_seed,
                max_steps=args.steps,
                progress=not args.no_progress,
                meta={"label": label, "testbed_seed": args.seed, "samples": args.samples},
            )
            runs[label].meta["wall_s"] = time.perf_counter() - t0
    finally:
        torch.set_num_threads(threads)

    print()
    print(format_table(runs))
    print()
    args.out.mkdir(parents=True, exist_ok=True)
    png = plot_demo(
        testbed,
        runs,
        args.out / "demo.png",
        title=f"{DEMO_DIFFICULTY} testbed {args.seed}: with and without the T-CBF filter",
    )
    record = {label: r.to_dict(arrays=False) for label, r in runs.items()}
    (args.out / "demo.json").write_text(json.dumps(record, indent=2))
    for label, r in runs.items():
        print(
            f"{label}: {r.n_steps} steps in {r.meta['wall_s']:.1f} s wall "
            f"(median per step: planner {np.median(r.planner_s) * 1e3:.1f} ms, "
            f"filter {np.median(r.filter_s) * 1e3:.1f} ms, physics {np.median(r.env_s) * 1e3:.1f} ms)"
        )
    print(f"wrote {png} and {args.out / 'demo.json'} ({time.perf_counter() - t_start:.0f} s in all)")
    return 0


# ---------------------------------------------------------------------- the analytic demo
def _analytic(args: argparse.Namespace) -> int:
    from safefilter.barriers.analytic import UnicycleCircleBarrier
    from safefilter.filter import SafetyFilter
    from safefilter.loop.unicycle import simulate_unicycle

    d = _ANALYTIC
    steps = 600 if args.steps is None else args.steps
    if steps < 1:
        print("safefilter demo: --steps must be ≥ 1", file=sys.stderr)
        return 2
    barrier = UnicycleCircleBarrier(d["obstacle"], d["radius"], dt=d["dt"], lookahead=0.2, gamma=0.2, name="rock")
    flt = SafetyFilter([barrier], d["u_min"], d["u_max"], weights=[1.0, 0.01], solver=args.solver)
    runs = {
        "without filter": simulate_unicycle(d["start"], d["goal"], d["obstacle"], dt=d["dt"], steps=steps),
        "with filter": simulate_unicycle(
            d["start"], d["goal"], d["obstacle"], dt=d["dt"], steps=steps, safety_filter=flt
        ),
    }
    print("Unicycle to a goal past a circular obstacle (analytic distance barrier)")
    print(f"obstacle centre {d['obstacle']} m, keep-out radius {d['radius']} m, goal {d['goal']} m, dt {d['dt']} s")
    header = f"{'run':<16}{'steps':>7}{'min dist [m]':>14}{'collision':>11}{'goal dist [m]':>15}{'filter steps':>14}"
    print(header)
    print("-" * len(header))
    for label, run in runs.items():
        modified = sum(s != "passed" for s in run.statuses) if run.statuses else 0
        print(
            f"{label:<16}{len(run.commands):>7}{run.min_distance:>14.3f}"
            f"{'yes' if run.min_distance < d['radius'] else 'no':>11}{run.goal_distance:>15.3f}"
            f"{(str(modified) + ' modified') if run.statuses else '-':>14}"
        )

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    fig = Figure(figsize=(7, 3.5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.add_patch(Circle(d["obstacle"], d["radius"], color="tab:red", alpha=0.3, label="keep-out disc"))
    for label, run in runs.items():
        ax.plot(run.states[:, 0], run.states[:, 1], label=label)
    ax.plot(*d["start"][:2], "ko", label="start")
    ax.plot(*d["goal"], "k*", markersize=12, label="goal")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "demo_unicycle.png"
    fig.savefig(path, dpi=120)
    print(f"wrote {path}")
    return 0


register_subcommand(
    "demo", "drive the crawler over rocks with and without the T-CBF safety filter", _demo_arguments, _demo_run
)
