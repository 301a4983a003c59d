"""Filter a hand-written controller with the shipped T-CBF on a generated rock testbed.

A pure-pursuit go-to-goal controller (:class:`safefilter.nominal.GoToGoalController`)
knows nothing about terrain: it drives straight at the goal. Wrapped in a
:class:`safefilter.SafetyFilter` with the T-CBF barrier shipped in the
package, every command it proposes is replaced by the closest command the
barrier considers traversable. The script drives a generated testbed once
without and once with the filter and prints what happened.

Run::

    python examples/filter_handwritten_controller.py
    python examples/filter_handwritten_controller.py --seed 10003 --difficulty high
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from safefilter import SafetyFilter
from safefilter.barriers.tcbf.barrier import TCBFBarrier
from safefilter.loop.episode import EpisodeResult, run_episode
from safefilter.nominal import GoToGoalController
from safefilter.sim import TerrainEnv
from safefilter.terrain import generate

U_MIN = (-0.8, -1.5)  # v [m/s], ω [rad/s]
U_MAX = (1.0, 1.5)


def main(argv: list[str] | None = None, *, steps: int | None = None) -> dict[str, EpisodeResult]:
    """Drive both runs; returns ``{"unfiltered": ..., "filtered": ...}``.

    ``steps`` (or ``--steps``) caps each drive at that many control steps.
    """
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--difficulty", default="medium", choices=["low", "medium", "high"])
    p.add_argument("--seed", type=int, default=10_000, help="testbed seed (eval split: 10000-19999)")
    p.add_argument("--steps", type=int, default=steps, help="max control steps per drive")
    p.add_argument("--timeout", type=float, default=30.0, help="simulated seconds per drive")
    args = p.parse_args(argv)
    torch.set_num_threads(1)

    testbed = generate(args.difficulty, seed=args.seed)
    env = TerrainEnv(heightmap=testbed.heightmap, start=testbed.start, goal=testbed.goal, timeout=args.timeout)
    controller = GoToGoalController(u_min=U_MIN, u_max=U_MAX)
    barrier = TCBFBarrier.from_file()  # the model shipped in safefilter/models/, its training γ
    # "slack": when no command satisfies the linearized barrier, take the least violating one
    # (the default "brake" stops the robot, and a controller that keeps asking for the same
    # command keeps it stopped)
    safety_filter = SafetyFilter([barrier], U_MIN, U_MAX, on_infeasible="slack")

    runs = {
        "unfiltered": run_episode(env, controller, seed=0, max_steps=args.steps),
        "filtered": run_episode(env, controller, safety_filter, seed=0, max_steps=args.steps),
    }
    start, goal = (tuple(round(float(v), 2) for v in p) for p in (testbed.start[:2], testbed.goal))
    print(f"GoToGoalController on the {args.difficulty} testbed {args.seed}, start {start} -> goal {goal}")
    for label, r in runs.items():
        print(
            f"{label:>10}: {r.event or 'stopped'} after {r.time_s:.1f} s, {r.path_length:.2f} m driven, "
            f"{r.final_distance:.2f} m from the goal, max |roll| {r.max_abs_roll:.2f} rad, "
            f"max |pitch| {r.max_abs_pitch:.2f} rad, {r.n_interventions} of {r.n_steps} commands changed"
        )
    r = runs["filtered"]
    h = r.h_now[barrier.name]
    print(f"T-CBF h along the filtered drive: min {h.min():.3f}, median {np.median(h):.3f}")
    return runs


if __name__ == "__main__":
    main()
