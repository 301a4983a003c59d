"""Wrap a gymnasium policy with the safety filter: every action it takes is made traversable first.

:class:`safefilter.loop.SafetyFilterWrapper` is a
:class:`gymnasium.ActionWrapper`: a safe-RL agent (here a random policy that
mostly drives forward) keeps calling ``env.step(action)``, and the wrapper
projects each action through a :class:`safefilter.SafetyFilter` with the
shipped T-CBF barrier before the physics sees it. ``info["safety_filter"]``
tells the agent what changed.

Run::

    python examples/gymnasium_wrapper.py
    python examples/gymnasium_wrapper.py --steps 300 --difficulty high
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from safefilter import SafetyFilter
from safefilter.barriers.tcbf.barrier import TCBFBarrier
from safefilter.loop import SafetyFilterWrapper
from safefilter.sim import TerrainEnv

U_MIN = (-0.8, -1.5)  # v [m/s], ω [rad/s]
U_MAX = (1.0, 1.5)


def random_policy(rng: np.random.Generator):
    """A policy that drives forward at a random speed with random turns."""

    def act(obs: dict) -> np.ndarray:
        return np.array([rng.uniform(0.2, 1.0), rng.normal(0.0, 0.8)])

    return act


def main(argv: list[str] | None = None, *, steps: int = 150) -> dict:
    """Run one episode of the wrapped env; returns counts and the per-step filter summaries."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--difficulty", default="medium", choices=["low", "medium", "high"])
    p.add_argument("--seed", type=int, default=0, help="env seed (draws the testbed)")
    p.add_argument("--steps", type=int, default=steps, help="max steps")
    args = p.parse_args(argv)
    torch.set_num_threads(1)

    env = SafetyFilterWrapper(
        TerrainEnv(args.difficulty),
        # "slack": when no command satisfies the linearized barrier, the least violating one
        SafetyFilter([TCBFBarrier.from_file()], U_MIN, U_MAX, on_infeasible="slack"),
    )
    policy = random_policy(np.random.default_rng(args.seed))
    obs, info = env.reset(seed=args.seed)
    summaries, total_reward, event = [], 0.0, None
    for _ in range(args.steps):
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        summaries.append(info["safety_filter"])
        total_reward += reward
        if terminated or truncated:
            event = info["event"]
            break
    changed = sum(s["intervened"] for s in summaries)
    statuses = {}
    for s in summaries:
        statuses[s["status"]] = statuses.get(s["status"], 0) + 1
    print(f"{len(summaries)} steps on a {args.difficulty} testbed, episode end: {event or 'step limit'}, "
          f"return {total_reward:.2f}")
    print(f"the filter changed {changed} of {len(summaries)} actions; statuses {statuses}")
    if changed:
        d = [np.abs(s["command"] - s["nominal"]) for s in summaries if s["intervened"]]
        print(f"mean change of the changed actions: |dv| {np.mean([x[0] for x in d]):.3f} m/s, "
              f"|dw| {np.mean([x[1] for x in d]):.3f} rad/s")
    return {"steps": len(summaries), "changed": changed, "event": event, "summaries": summaries,
            "total_reward": total_reward}


if __name__ == "__main__":
    main()
