"""The closed loop's time budget: planner step time and the filter's share of a control step.

Drives :class:`~safefilter.nominal.GoalStabilityMPC` (K = 800, T = 10 by
default, planning on the local map) in the MuJoCo world
(:class:`~safefilter.sim.TerrainEnv`, default 360 × 360 local map) on medium
testbeds of the eval split, through :func:`~safefilter.loop.episode.run_episode`,
one torch thread (``torch.set_num_threads(1)``). Episodes restart on the next
testbed until ``--steps`` control steps are collected. Two configurations, in
the same process:

* ``unfiltered``: planner → env;
* ``filtered``: planner → ``SafetyFilter([TCBFBarrier(load_default())])`` → env
  (``--barrier roll_pitch`` uses the analytic RollPitchBarrier instead).

Per configuration, median and p99 [ms] of each part of a control step —
observe (local map → TerrainObservation), planner, filter (and inside it:
barrier calls and QP solves), env step (physics + camera model) — and the
whole step. Ratios: planner median / 30 ms target; the filter's share of a
step, median(filter) / median(step) and the median of the per-step ratios;
filter / planner; and the loop rate 1 / median(step) against 20 Hz.

Run: ``python benchmarks/closed_loop.py`` (``--K``, ``--T``, ``--steps``,
``--barrier``). ``run()`` returns the rows as dicts.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from tqdm import tqdm

from safefilter.filter import SafetyFilter
from safefilter.loop.episode import run_episode
from safefilter.nominal import GoalStabilityMPC
from safefilter.sim import TerrainEnv
from safefilter.terrain.generate import generate, testbed_seeds

TARGET_PLANNER_MS = 30.0
TARGET_RATE_HZ = 20.0
U_MIN = (-0.8, -1.5)  # v [m/s], ω [rad/s]
U_MAX = (1.0, 1.5)
PARTS = ("observe", "planner", "filter", "filter_barrier", "filter_qp", "env", "step")


def make_barrier(kind: str):
    if kind == "tcbf":
        from safefilter.barriers.tcbf import load_default
        from safefilter.barriers.tcbf.barrier import TCBFBarrier

        return TCBFBarrier(load_default())
    if kind == "roll_pitch":
        from safefilter.barriers.terrain import RollPitchBarrier

        return RollPitchBarrier(roll_max=0.5, pitch_max=0.5)
    raise ValueError(f"unknown barrier {kind!r}")


def _collect(make_filter, *, K: int, T: int, steps: int, seed: int, progress: bool) -> dict[str, np.ndarray]:
    """Per-step times [s] of ``steps`` control steps over consecutive medium eval testbeds.

    The first step of every episode is left out (it builds the caches and warms torch up).
    """
    parts: dict[str, list] = {p: [] for p in PARTS}
    episodes = 0
    bar = tqdm(total=steps, desc="control steps", unit="step", disable=not progress, leave=False)
    for tb_seed in testbed_seeds("medium", 1000):
        left = steps - len(parts["step"])
        if left <= 0:
            break
        tb = generate("medium", seed=tb_seed)
        env = TerrainEnv(heightmap=tb.heightmap, start=tb.start, goal=tb.goal, timeout=30.0)
        planner = GoalStabilityMPC(samples=K, horizon=T, u_min=U_MIN, u_max=U_MAX)
        r = run_episode(env, planner, make_filter(), seed=seed, max_steps=left + 1)
        episodes += 1
        keep = slice(1, None)
        for name, a in (("observe", r.observe_s), ("planner", r.planner_s), ("filter", r.filter_s),
                        ("filter_barrier", r.filter_barrier_s), ("filter_qp", r.filter_qp_s), ("env", r.env_s)):
            parts[name].extend(a[keep])
        parts["step"].extend((r.observe_s + r.planner_s + r.filter_s + r.env_s)[keep])
        bar.update(max(r.n_steps - 1, 0))
    bar.close()
    out = {p: np.array(v) for p, v in parts.items()}
    out["episodes"] = np.array(episodes)
    return out


def run(*, K: int = 800, T: int = 10, steps: int = 200, barrier: str = "tcbf", seed: int = 0,
        progress: bool = True) -> list[dict]:
    """Measure both configurations; one dict per configuration (times in ms)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        configs = {
            "unfiltered": lambda: None,
            f"filtered ({barrier})": lambda: SafetyFilter([make_barrier(barrier)], U_MIN, U_MAX, on_infeasible="slack"),
        }
        rows = []
        for name, make_filter in configs.items():
            t = _collect(make_filter, K=K, T=T, steps=steps, seed=seed, progress=progress)
            row = {"config": name, "K": K, "T": T, "steps": int(t["step"].size), "episodes": int(t["episodes"])}
            for p in PARTS:
                row[f"{p}_median_ms"] = float(np.median(t[p]) * 1e3)
                row[f"{p}_p99_ms"] = float(np.percentile(t[p], 99) * 1e3)
            row["planner_over_target"] = row["planner_median_ms"] / TARGET_PLANNER_MS
            row["filter_share_of_medians"] = row["filter_median_ms"] / row["step_median_ms"]
            row["filter_share_median"] = float(np.median(t["filter"] / t["step"]))
            row["filter_over_planner"] = row["filter_median_ms"] / row["planner_median_ms"]
            row["loop_rate_hz"] = 1e3 / row["step_median_ms"]
            row["rate_over_target"] = row["loop_rate_hz"] / TARGET_RATE_HZ
            rows.append(row)
        return rows
    finally:
        torch.set_num_threads(threads)


def format_table(rows: list[dict]) -> str:
    lines = []
    head = f"{'part':<16}" + "".join(f"{r['config'] + ' med / p99 ms':>34}" for r in rows)
    lines += [head, "-" * len(head)]
    for p in PARTS:
        lines.append(f"{p:<16}" + "".join(
            f"{r[f'{p}_median_ms']:>22.2f} / {r[f'{p}_p99_ms']:>9.2f}" for r in rows))
    lines.append("")
    for r in rows:
        lines.append(
            f"{r['config']}: {r['steps']} steps over {r['episodes']} episode(s); planner median / 30 ms target = "
            f"{r['planner_over_target']:.2f}; loop {r['loop_rate_hz']:.1f} Hz ({r['rate_over_target']:.2f} × 20 Hz)"
        )
        if r["filter_median_ms"] > 0:
            lines.append(
                f"  filter share of a step: {r['filter_share_of_medians']:.1%} (ratio of medians), "
                f"{r['filter_share_median']:.1%} (median of per-step ratios); filter / planner = "
                f"{r['filter_over_planner']:.2f}"
            )
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--K", type=int, default=800)
    p.add_argument("--T", type=int, default=10)
    p.add_argument("--steps", type=int, default=200, help="control steps per configuration")
    p.add_argument("--barrier", default="tcbf", choices=["tcbf", "roll_pitch"])
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    torch.set_num_threads(1)
    rows = run(K=a.K, T=a.T, steps=a.steps, barrier=a.barrier, seed=a.seed)
    print(f"closed loop on medium eval testbeds, GoalStabilityMPC K = {a.K}, T = {a.T}, 1 torch thread, "
          f"local map 360 × 360 at 0.008 m, MuJoCo env at 10 Hz")
    print(format_table(rows))


if __name__ == "__main__":
    main()
