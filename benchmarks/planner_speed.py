"""Time one ``GoalStabilityMPC.act`` call (K = 800, T = 10) on one CPU thread.

The planner drives a generated medium testbed in closed loop with the
kinodynamic model as the plant (so every call sees a new state and a warm
plan, as in an episode; an episode that reaches the goal restarts). Modes:

* ``unconstrained``     : goal + stability costs only;
* ``reject/analytic``   : barrier-constrained (rejecting samples whose first
  command violates the barrier), with a cheap closed-form barrier
  (:class:`~safefilter.barriers.UnicycleCircleBarrier` around a disc on the
  start–goal line, evaluated through its numpy batch path);
* ``reject/function``   : the same with a :class:`~safefilter.barriers.FunctionBarrier`
  (a speed limit written in torch).

Reported per mode: median and p99 of the call [ms], the ratio of the median to
the 30 ms target, the median time inside the kinodynamic rollout [ms] and its
share of the call, and the mean number of rejected samples (of those the barrier checked:
``PlanInfo.n_rejected``). Reference measured
in the same process: one bare ``rollout`` of K × T commands (no planner).

Run: ``python benchmarks/planner_speed.py`` (``--K``, ``--T``, ``--calls``).
``run()`` returns the rows as a list of dicts.

Learned model: ``python benchmarks/planner_speed.py --model learned`` times the
benchmark's ``mppi`` (analytic model, K = 800, T = 10) and ``tal`` (the same
MPPI rolling out the shipped learned forward model at its own K and T,
:data:`~safefilter.nominal.registry.TAL_SAMPLES`,
:data:`~safefilter.nominal.registry.TAL_HORIZON`; ``--tal-K``/``--tal-T``
override them) as the planner registry builds them, unconstrained, in the same
process on the same *training-split* medium testbeds (``--testbed-seeds``,
default 0,1,2; eval-split seeds are refused), alternating planners per
testbed so a busy machine affects both alike. The map's outer ring of cells is
marked unknown (NaN; ``--no-unknown-ring`` keeps the map whole): the closed
loop's local map has unknown cells, and on such a map every terrain-patch
lookup of the learned model also checks its cells' validity (≈ 1.3× the
patch time), so a whole map would understate ``tal``'s step; the analytic
model's HeightField fills the ring (no effect on ``mppi``'s cost). Printed per planner: median and
p99 of the call [ms], the median's ratio to the 30 ms target and the ratio of
the medians (tal / mppi). ``run_models()`` returns those rows.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from tqdm import tqdm

from safefilter.barriers import FunctionBarrier, UnicycleCircleBarrier
from safefilter.dynamics import HeightField, KinodynamicModel, rollout
from safefilter.nominal import GoalStabilityMPC
from safefilter.terrain.generate import TRAIN_SEEDS, generate
from safefilter.terrain.heightmap import HeightMap

TARGET_MS = 30.0
DT = 0.1  # [s]


def _barriers(start, goal) -> dict[str, tuple[object, object]]:
    """Mode name → (barrier or None, barrier_obs)."""
    mid = (0.5 * (start[0] + goal[0]), 0.5 * (start[1] + goal[1]))
    disc = UnicycleCircleBarrier(mid, 0.35, dt=DT, lookahead=0.2, gamma=0.3, name="disc")
    speed = FunctionBarrier(h_now=lambda obs: 0.8, h_next=lambda obs, u: 0.8 - u[..., 0], gamma=0.5, name="speed")
    return {
        "unconstrained": (None, None),
        "reject/analytic": (disc, lambda s, hf: s[[0, 1, 5]]),
        "reject/function": (speed, None),
    }


def _time_rollout(K: int, T: int, hf: HeightField, start_state: torch.Tensor, repeats: int, seed: int) -> np.ndarray:
    g = torch.Generator().manual_seed(seed)
    U = torch.stack([0.8 + 0.2 * torch.randn(K, T, generator=g), 0.5 * torch.randn(K, T, generator=g)], -1)
    model = KinodynamicModel()
    for _ in range(3):
        rollout(model, start_state, U, hf, DT, grad=False)
    out = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter()
        rollout(model, start_state, U, hf, DT, grad=False)
        out[i] = time.perf_counter() - t0
    return out * 1e3


def run(*, K: int = 800, T: int = 10, calls: int = 100, warmup: int = 5, seed: int = 0,
        difficulty: str = "medium", testbed_seed: int = 10_000) -> list[dict]:
    """Measure ``act`` per mode; one dict per mode.

    Keys: ``mode``, ``K``, ``T``, ``calls``, ``median_ms``, ``p99_ms``, ``target_ms``,
    ``median_over_target``, ``rollout_median_ms`` (inside the planner),
    ``rollout_share`` (median of rollout time / call time), ``mean_rejected``,
    ``bare_rollout_ms`` (reference: ``rollout`` alone, same K and T),
    ``median_over_bare_rollout``. Sets torch to one thread for the measurement and
    restores the previous setting.
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        tb = generate(difficulty, seed=testbed_seed)
        hf = HeightField(tb.heightmap)
        model = KinodynamicModel()
        x0, y0, yaw0 = tb.start
        start = model.pose_on_terrain(torch.tensor(x0), torch.tensor(y0), torch.tensor(yaw0), hf)
        bare = float(np.median(_time_rollout(K, T, hf, start, max(calls, 30), seed)))
        rows = []
        for mode, (barrier, obs_fn) in tqdm(_barriers(tb.start, tb.goal).items(), desc="planner modes", leave=False):
            ctrl = GoalStabilityMPC(samples=K, horizon=T, dt=DT, barrier=barrier, barrier_obs=obs_fn, seed=seed)
            s = start.clone()
            total, roll, rejected = [], [], []
            for i in range(warmup + calls):
                t0 = time.perf_counter()
                u = ctrl.act(s.numpy(), hf, tb.goal)
                elapsed = time.perf_counter() - t0
                info = ctrl.last_info
                if info.done:  # restart the episode; the 'done' call is not a planning step
                    ctrl.reset()
                    s = start.clone()
                    continue
                if i >= warmup:
                    total.append(elapsed)
                    roll.append(info.rollout_time_s)
                    rejected.append(info.n_rejected)
                s = model.step(s, torch.tensor(u, dtype=s.dtype), hf, DT)
            ms = np.array(total) * 1e3
            med = float(np.median(ms))
            rows.append({
                "mode": mode,
                "K": K,
                "T": T,
                "calls": len(ms),
                "median_ms": med,
                "p99_ms": float(np.percentile(ms, 99)),
                "target_ms": TARGET_MS,
                "median_over_target": med / TARGET_MS,
                "rollout_median_ms": float(np.median(roll)) * 1e3,
                "rollout_share": float(np.median(np.array(roll) / np.array(total))),
                "mean_rejected": float(np.mean(rejected)),
                "bare_rollout_ms": bare,
                "median_over_bare_rollout": med / bare,
            })
        return rows
    finally:
        torch.set_num_threads(threads)


def _closed_loop_times(ctrl, tb, hf: HeightField, plant: KinodynamicModel, calls: int, warmup: int) -> list[float]:
    """Wall times [s] of ``calls`` planning steps (after ``warmup``), driving the analytic plant."""
    x0, y0, yaw0 = tb.start
    start = plant.pose_on_terrain(torch.tensor(x0), torch.tensor(y0), torch.tensor(yaw0), hf)
    s = start.clone()
    out: list[float] = []
    i = 0
    while len(out) < calls:
        t0 = time.perf_counter()
        u = ctrl.act(s.numpy(), hf, tb.goal)
        elapsed = time.perf_counter() - t0
        if ctrl.last_info.done:  # restart the episode; the 'done' call is not a planning step
            ctrl.reset()
            s = start.clone()
            continue
        if i >= warmup:
            out.append(elapsed)
        i += 1
        s = plant.step(s, torch.tensor(u, dtype=s.dtype), hf, DT)
    return out


def run_models(*, calls: int = 60, warmup: int = 3, seed: int = 0, difficulty: str = "medium",
               testbed_seeds: tuple[int, ...] = (0, 1, 2), tal_K: int | None = None,
               tal_T: int | None = None, unknown_ring: bool = True) -> list[dict]:
    """``mppi`` next to ``tal`` (the registry's planners), ``calls`` steps each per testbed; one dict per planner.

    Keys: ``planner``, ``K``, ``T``, ``calls``, ``median_ms``, ``p99_ms``, ``target_ms``,
    ``median_over_target``, ``median_over_mppi`` (ratio of the medians). Only
    training-split testbed seeds (:data:`~safefilter.terrain.generate.TRAIN_SEEDS`).
    One torch thread for the measurement (the previous setting is restored).
    """
    from safefilter.nominal.registry import PlannerContext, mppi_controller, tal_controller

    bad = [s for s in testbed_seeds if s not in TRAIN_SEEDS]
    if bad:
        raise SystemExit(f"testbed seeds {bad} are not in the training split {TRAIN_SEEDS}: time the planners there")
    ctx = PlannerContext(seed=seed, dt=DT)
    tal_opts = {k: v for k, v in (("samples", tal_K), ("horizon", tal_T)) if v is not None}
    makers = {"mppi": lambda: mppi_controller(ctx), "tal": lambda: tal_controller(ctx, **tal_opts)}
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        plant = KinodynamicModel()
        times: dict[str, list[float]] = {name: [] for name in makers}
        sizes: dict[str, tuple[int, int]] = {}
        for tseed in tqdm(testbed_seeds, desc="testbeds", leave=False):
            tb = generate(difficulty, seed=int(tseed))
            hm = tb.heightmap
            if unknown_ring:
                h = np.array(hm.heights, dtype=np.float64)
                h[[0, -1], :] = np.nan
                h[:, [0, -1]] = np.nan
                hm = HeightMap(h, hm.resolution, origin=hm.origin)
            hf = HeightField(hm)
            for name, make in makers.items():
                ctrl = make()
                sizes[name] = (ctrl.samples, ctrl.horizon)
                times[name] += _closed_loop_times(ctrl, tb, hf, plant, calls, warmup)
        med = {name: float(np.median(t)) * 1e3 for name, t in times.items()}
        return [
            {
                "planner": name,
                "K": sizes[name][0],
                "T": sizes[name][1],
                "calls": len(t),
                "median_ms": med[name],
                "p99_ms": float(np.percentile(np.array(t) * 1e3, 99)),
                "target_ms": TARGET_MS,
                "median_over_target": med[name] / TARGET_MS,
                "median_over_mppi": med[name] / med["mppi"],
            }
            for name, t in times.items()
        ]
    finally:
        torch.set_num_threads(threads)


def format_models(rows: list[dict]) -> str:
    head = f"{'planner':<8} {'K':>4} {'T':>3} {'calls':>5} {'median ms':>10} {'p99 ms':>8} {'/target':>8} {'/mppi':>7}"
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r['planner']:<8} {r['K']:>4} {r['T']:>3} {r['calls']:>5} {r['median_ms']:>10.2f} {r['p99_ms']:>8.2f} "
            f"{r['median_over_target']:>8.2f} {r['median_over_mppi']:>7.2f}"
        )
    return "\n".join(lines)


def format_table(rows: list[dict]) -> str:
    head = (f"{'mode':<16} {'K':>4} {'T':>3} {'calls':>5} {'median ms':>10} {'p99 ms':>8} {'/target':>8} "
            f"{'rollout ms':>10} {'share':>6} {'rejected':>8} {'/bare':>6}")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r['mode']:<16} {r['K']:>4} {r['T']:>3} {r['calls']:>5} {r['median_ms']:>10.2f} {r['p99_ms']:>8.2f} "
            f"{r['median_over_target']:>8.2f} {r['rollout_median_ms']:>10.2f} {r['rollout_share']:>6.0%} "
            f"{r['mean_rejected']:>8.1f} {r['median_over_bare_rollout']:>6.2f}"
        )
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--K", type=int, default=800)
    p.add_argument("--T", type=int, default=10)
    p.add_argument("--calls", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--model", choices=["analytic", "learned"], default="analytic",
                   help="analytic: the barrier modes above; learned: time tal (learned model) next to mppi")
    p.add_argument("--testbed-seeds", default="0,1,2",
                   help="--model learned: training-split medium testbed seeds (comma-separated)")
    p.add_argument("--tal-K", type=int, default=None, help="--model learned: override tal's K")
    p.add_argument("--tal-T", type=int, default=None, help="--model learned: override tal's T")
    p.add_argument("--no-unknown-ring", action="store_true",
                   help="--model learned: keep the whole map known (default: its outer ring of cells is NaN)")
    a = p.parse_args()
    torch.set_num_threads(1)
    if a.model == "learned":
        calls = a.calls if a.calls != 100 else 60
        seeds = tuple(int(v) for v in a.testbed_seeds.split(",") if v)
        rows = run_models(calls=calls, seed=a.seed, testbed_seeds=seeds, tal_K=a.tal_K, tal_T=a.tal_T,
                          unknown_ring=not a.no_unknown_ring)
        print(f"mppi vs tal, act() per step, dt = {DT} s, 1 thread, medium training-split testbeds {list(seeds)}, "
              f"{calls} closed-loop calls per testbed each")
        print(f"target: median ≤ {TARGET_MS:g} ms; '/mppi' = median / mppi's median (same process)")
        print(format_models(rows))
        return
    rows = run(K=a.K, T=a.T, calls=a.calls, seed=a.seed)
    print(f"GoalStabilityMPC.act, K = {a.K}, T = {a.T}, dt = {DT} s, 1 thread, medium testbed, closed loop")
    print(f"target: median ≤ {TARGET_MS:g} ms; '/bare' = median / one bare rollout of K × T "
          f"({rows[0]['bare_rollout_ms']:.2f} ms, same process)")
    print(format_table(rows))


if __name__ == "__main__":
    main()
