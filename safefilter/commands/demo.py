"""``safefilter demo``: drive a robot with and without the safety filter.

Currently the analytic unicycle past a circular obstacle (prints a table, writes a PNG).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from safefilter.cli import register_subcommand

_DEMO = dict(
    start=(0.0, 0.0, 0.0),  # x [m], y [m], heading [rad]
    goal=(4.0, 0.0),  # [m]
    obstacle=(2.0, 0.1),  # [m], on the straight start→goal line
    radius=0.5,  # [m]
    dt=0.05,  # [s]
    u_min=(0.0, -2.0),  # v [m/s], ω [rad/s]
    u_max=(1.0, 2.0),
)


def _demo_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=Path("out"), help="output folder for the PNG (default ./out)")
    p.add_argument("--steps", type=int, default=600, help="maximum steps per run (default 600)")
    p.add_argument("--solver", default="closed_form", help="QP backend (default closed_form)")


def _demo_run(args: argparse.Namespace) -> int:
    from safefilter.barriers.analytic import UnicycleCircleBarrier, simulate_unicycle
    from safefilter.filter import SafetyFilter

    d = _DEMO
    if args.steps < 1:
        print("safefilter demo: --steps must be ≥ 1", file=sys.stderr)
        return 2
    barrier = UnicycleCircleBarrier(d["obstacle"], d["radius"], dt=d["dt"], lookahead=0.2, gamma=0.2, name="rock")
    flt = SafetyFilter([barrier], d["u_min"], d["u_max"], weights=[1.0, 0.01], solver=args.solver)
    runs = {
        "without filter": simulate_unicycle(d["start"], d["goal"], d["obstacle"], dt=d["dt"], steps=args.steps),
        "with filter": simulate_unicycle(
            d["start"], d["goal"], d["obstacle"], dt=d["dt"], steps=args.steps, safety_filter=flt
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

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.add_patch(plt.Circle(d["obstacle"], d["radius"], color="tab:red", alpha=0.3, label="keep-out disc"))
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
    plt.close(fig)
    print(f"wrote {path}")
    return 0


register_subcommand("demo", "drive a robot with and without the safety filter", _demo_arguments, _demo_run)


