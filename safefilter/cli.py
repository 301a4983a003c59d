"""The ``safefilter`` command.

Subcommands live in a registry (:data:`SUBCOMMANDS`, name → :class:`Subcommand`);
add one with :func:`register_subcommand` (its ``add_arguments`` fills the
sub-parser, its ``run`` gets the parsed arguments and returns the exit code).

``safefilter demo`` currently drives the analytic unicycle past a circular
obstacle with and without the safety filter, prints a table and writes a PNG.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

__all__ = ["Subcommand", "SUBCOMMANDS", "register_subcommand", "build_parser", "main"]


@dataclass(frozen=True)
class Subcommand:
    """One ``safefilter <name>`` subcommand."""

    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


SUBCOMMANDS: dict[str, Subcommand] = {}


def register_subcommand(
    name: str,
    help: str,
    add_arguments: Callable[[argparse.ArgumentParser], None],
    run: Callable[[argparse.Namespace], int],
) -> None:
    """Add (or replace) the subcommand ``name``."""
    SUBCOMMANDS[name] = Subcommand(help=help, add_arguments=add_arguments, run=run)


# ---------------------------------------------------------------------------------- demo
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


# ---------------------------------------------------------------------------------- entry
def build_parser() -> argparse.ArgumentParser:
    """The argument parser with one sub-parser per registered subcommand."""
    parser = argparse.ArgumentParser(prog="safefilter", description="Safety filters for robot commands.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, cmd in SUBCOMMANDS.items():
        cmd.add_arguments(sub.add_parser(name, help=cmd.help, description=cmd.help))
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the ``safefilter`` command; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    from safefilter.errors import SafeFilterError

    try:
        return SUBCOMMANDS[args.command].run(args)
    except SafeFilterError as exc:
        print(f"safefilter {args.command}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
