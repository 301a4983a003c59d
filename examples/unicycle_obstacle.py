"""A unicycle driven to a goal past a circular obstacle, with and without the safety filter.

The go-to-goal controller heads straight for the goal, and the obstacle lies on
that straight line: unfiltered, the robot drives through it. Filtered by a
distance barrier (``h = ‖q − c‖² − (r + l)²`` of a look-ahead point ``q``,
evaluated at the Euler-predicted next state), it steers around and still
reaches the goal.

Run::

    python examples/unicycle_obstacle.py            # prints a summary
    python examples/unicycle_obstacle.py --out out  # also writes out/unicycle_obstacle.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

from safefilter import SafetyFilter, UnicycleCircleBarrier
from safefilter.loop.unicycle import UnicycleRun, simulate_unicycle

START = (0.0, 0.0, 0.0)  # x [m], y [m], heading [rad]
GOAL = (4.0, 0.0)  # [m]
OBSTACLE = (2.0, 0.1)  # centre [m]: on the straight start→goal line
RADIUS = 0.5  # [m] the robot's centre must stay this far from the centre
DT = 0.05  # [s]
U_MIN = (0.0, -2.0)  # v [m/s], ω [rad/s]
U_MAX = (1.0, 2.0)


def make_filter(**kwargs) -> SafetyFilter:
    """The filter of this example: one distance barrier, turning 100× cheaper than slowing."""
    barrier = UnicycleCircleBarrier(OBSTACLE, RADIUS, dt=DT, lookahead=0.2, gamma=0.2, name="rock")
    return SafetyFilter([barrier], U_MIN, U_MAX, weights=[1.0, 0.01], **kwargs)


def plot_runs(runs: dict[str, UnicycleRun], path: Path) -> Path:
    """Draw both trajectories, the obstacle and the goal into a PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.add_patch(plt.Circle(OBSTACLE, RADIUS, color="tab:red", alpha=0.3, label="obstacle (+ robot radius)"))
    for label, run in runs.items():
        ax.plot(run.states[:, 0], run.states[:, 1], label=f"{label} (min dist {run.min_distance:.2f} m)")
    ax.plot(*START[:2], "ko", label="start")
    ax.plot(*GOAL, "k*", markersize=12, label="goal")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> dict[str, UnicycleRun]:
    """Run both drives; returns ``{"filtered": UnicycleRun, "unfiltered": UnicycleRun}``."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=None, help="folder for the PNG (none: no plot)")
    parser.add_argument("--steps", type=int, default=600, help="maximum steps per run")
    args = parser.parse_args(argv)

    runs = {
        "unfiltered": simulate_unicycle(START, GOAL, OBSTACLE, dt=DT, steps=args.steps),
        "filtered": simulate_unicycle(START, GOAL, OBSTACLE, dt=DT, steps=args.steps, safety_filter=make_filter()),
    }
    for label, run in runs.items():
        entered = "ENTERS the obstacle" if run.min_distance < RADIUS else "stays clear"
        print(
            f"{label:>10}: {len(run.commands)} steps, min distance {run.min_distance:.3f} m "
            f"(radius {RADIUS} m, {entered}), final distance to goal {run.goal_distance:.3f} m"
        )
    statuses = runs["filtered"].statuses
    print("filter statuses:", {s: statuses.count(s) for s in sorted(set(statuses))})
    if args.out is not None:
        print("wrote", plot_runs(runs, args.out / "unicycle_obstacle.png"))
    return runs


if __name__ == "__main__":
    main()
