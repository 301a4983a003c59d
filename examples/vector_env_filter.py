"""Filter the actions of a gymnasium vector env: N crawlers on N testbeds, one batch filter call per step.

:class:`safefilter.sim.VectorSafetyFilterWrapper` wraps a
:class:`gymnasium.vector.SyncVectorEnv` of :class:`safefilter.sim.TerrainEnv`\\ s.
A random policy acts for all of them at once (actions of shape (N, 2)); every
step the wrapper makes one ``filter_batch`` call with the shipped T-CBF barrier,
each row against its own robot's local map, and the vector ``infos`` say per
robot what the filter did. Sub-environments whose episode ends are reset by the
vector env on the next step (gymnasium's next-step autoreset); their ignored
actions are masked out of ``infos``.

Run::

    python examples/vector_env_filter.py
    python examples/vector_env_filter.py --envs 4 --steps 100 --difficulty high
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
import torch

from safefilter import SafetyFilter
from safefilter.barriers.tcbf.barrier import TCBFBarrier
from safefilter.sim import TerrainEnv, VectorSafetyFilterWrapper

U_MIN = (-0.8, -1.5)  # v [m/s], ω [rad/s]
U_MAX = (1.0, 1.5)


def main(argv: list[str] | None = None, *, steps: int = 20, envs: int = 2) -> dict:
    """Run the wrapped vector env; returns per step the applied mask, statuses and commands."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--difficulty", default="medium", choices=["low", "medium", "high"])
    p.add_argument("--envs", type=int, default=envs, help="number of sub-environments")
    p.add_argument("--seed", type=int, default=0, help="sub-environment i is seeded seed + i")
    p.add_argument("--steps", type=int, default=steps, help="vector steps")
    args = p.parse_args(argv)
    torch.set_num_threads(1)

    venv = gym.vector.SyncVectorEnv([lambda: TerrainEnv(args.difficulty)] * args.envs)
    # "slack": where no command satisfies the linearized barrier, the least violating one (per robot)
    env = VectorSafetyFilterWrapper(venv, SafetyFilter([TCBFBarrier.from_file()], U_MIN, U_MAX, on_infeasible="slack"))
    rng = np.random.default_rng(args.seed)
    env.reset(seed=args.seed)
    applied, statuses, commands, nominals, episodes = [], [], [], [], 0
    for _ in range(args.steps):
        actions = np.column_stack([rng.uniform(0.2, 1.0, args.envs), rng.normal(0.0, 0.8, args.envs)])
        _, _, terminated, truncated, infos = env.step(actions)
        s = infos["safety_filter"]
        applied.append(infos["_safety_filter"])
        statuses.append(s["status"])
        commands.append(s["command"])
        nominals.append(s["nominal"])
        episodes += int(np.sum(terminated | truncated))
    env.close()
    applied_a, status_a = np.array(applied), np.array(statuses)
    changed = applied_a & (status_a != "passed")
    print(f"{args.envs} crawlers on {args.difficulty} testbeds, {args.steps} steps, {episodes} episode(s) ended")
    for i in range(args.envs):
        counts: dict[str, int] = {}
        for st in status_a[applied_a[:, i], i]:
            counts[st] = counts.get(st, 0) + 1
        print(
            f"robot {i}: the filter changed {int(changed[:, i].sum())} of {int(applied_a[:, i].sum())} actions; {counts}"
        )
    return {
        "applied": applied_a,
        "status": status_a,
        "command": np.array(commands),
        "nominal": np.array(nominals),
        "episodes": episodes,
    }


if __name__ == "__main__":
    main()
