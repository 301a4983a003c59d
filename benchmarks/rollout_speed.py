"""Time one planner rollout batch through the kinodynamic model.

K = 800 command sequences × T = 10 steps on a 3.1 m × 5 m map at 0.02 m cells
(random smooth rocks made here), on one CPU thread, in float32 and float64,

* ``no_grad``   : ``rollout(..., grad=False)`` — the sampling planner's path;
* ``grad``      : the autograd graph is built (forward only);
* ``grad+bwd``  : forward and backward of a scalar cost (what a gradient user pays);
* ``next_pose+bwd`` : one pose (K = 1, T = 1, float64) and its gradient with
  respect to the command — what a barrier pays per linearization.

Reported: median and p99 over the repeats [ms], the ratio of the median to the
20 ms target, and the speed-up over a reference measured in the same process:
the same model stepped one sequence at a time in a Python loop without grad
(timed on a few sequences and scaled to K; one reference per dtype).

Run: ``python benchmarks/rollout_speed.py`` (``--repeats``, ``--K``, ``--T``).
``run()`` returns the rows as a list of dicts (``benchmarks/sim_speed.py`` imports it).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from tqdm import tqdm

from safefilter.dynamics import HeightField, KinodynamicModel, rollout
from safefilter.terrain import HeightMap

TARGET_MS = 20.0
SIZE = (3.1, 5.0)  # [m] x, y
RESOLUTION = 0.02  # [m]
DT = 0.1  # [s]


def random_rocks(*, seed: int = 0, n_rocks: int = 60) -> HeightMap:
    """Smooth random terrain: Gaussian rocks up to ≈ 0.3 m on gentle undulation."""
    rng = np.random.default_rng(seed)
    nx, ny = int(round(SIZE[0] / RESOLUTION)) + 1, int(round(SIZE[1] / RESOLUTION)) + 1
    X, Y = np.meshgrid(RESOLUTION * np.arange(nx), RESOLUTION * np.arange(ny), indexing="ij")
    h = 0.03 * np.sin(1.3 * X) * np.cos(0.9 * Y)
    for cx, cy, r, a in zip(
        rng.uniform(0, SIZE[0], n_rocks), rng.uniform(0, SIZE[1], n_rocks), rng.uniform(0.05, 0.25, n_rocks),
        rng.uniform(0.02, 0.3, n_rocks),
    ):
        h += a * np.exp(-((X - cx) ** 2 + (Y - cy) ** 2) / (2 * r * r))
    return HeightMap(h, RESOLUTION)


def _commands(K: int, T: int, dtype: torch.dtype, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    v = 0.8 + 0.2 * torch.randn(K, T, generator=g, dtype=torch.float64)
    w = 0.5 * torch.randn(K, T, generator=g, dtype=torch.float64)
    return torch.stack([v, w], -1).to(dtype)


def _time(fn, repeats: int, warmup: int = 3) -> np.ndarray:
    for _ in range(warmup):
        fn()
    out = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t0
    return out * 1e3


def run(*, K: int = 800, T: int = 10, repeats: int = 50, loop_sequences: int = 10, seed: int = 0) -> list[dict]:
    """Measure the rollout batch; one dict per (dtype, mode).

    Keys: ``dtype``, ``mode``, ``K``, ``T``, ``median_ms``, ``p99_ms``,
    ``target_ms``, ``median_over_target``, ``loop_ms`` (reference: per-sequence
    Python loop scaled to K), ``speedup_vs_loop`` (the last four are ``None``
    for the ``next_pose+bwd`` row). Sets torch to one thread for
    the measurement and restores the previous setting.
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        model = KinodynamicModel()
        hm = random_rocks(seed=seed)
        rows: list[dict] = []
        loop_ms_by_dtype: dict[torch.dtype, float] = {}
        configs = [(dt, mode) for dt in (torch.float32, torch.float64) for mode in ("no_grad", "grad", "grad+bwd")]
        for dtype, mode in tqdm(configs, desc="rollout configs", leave=False):
            hf = HeightField(hm, dtype=dtype)
            U = _commands(K, T, dtype, seed)
            s0 = torch.tensor([1.55, 0.5, 0.0, 0.0, 0.0, 1.5708], dtype=dtype)
            if mode == "no_grad":
                fn = lambda: rollout(model, s0, U, hf, DT, grad=False)  # noqa: E731
            elif mode == "grad":
                Ug = U.clone().requires_grad_()
                fn = lambda: rollout(model, s0, Ug, hf, DT)  # noqa: E731
            else:
                Ug = U.clone().requires_grad_()

                def fn():
                    S = rollout(model, s0, Ug, hf, DT)
                    (S[..., 3].abs().sum() + S[..., 4].abs().sum()).backward()
                    Ug.grad = None

            ms = _time(fn, repeats)
            if dtype not in loop_ms_by_dtype:  # reference: the same model, one sequence at a time, no grad
                n_ref = min(loop_sequences, K)

                def loop():
                    for k in range(n_ref):
                        rollout(model, s0, U[k : k + 1], hf, DT, grad=False)

                loop_ms_by_dtype[dtype] = float(np.median(_time(loop, 3, warmup=1))) * K / n_ref
            loop_ms = loop_ms_by_dtype[dtype]
            med = float(np.median(ms))
            rows.append(
                {
                    "dtype": str(dtype).replace("torch.", ""),
                    "mode": mode,
                    "K": K,
                    "T": T,
                    "median_ms": med,
                    "p99_ms": float(np.percentile(ms, 99)),
                    "target_ms": TARGET_MS,
                    "median_over_target": med / TARGET_MS,
                    "loop_ms": loop_ms,
                    "speedup_vs_loop": loop_ms / med,
                }
            )
        rows.append(_next_pose_row(model, hm, repeats=max(repeats, 200)))
        return rows
    finally:
        torch.set_num_threads(threads)


def _next_pose_row(model: KinodynamicModel, hm: HeightMap, *, repeats: int) -> dict:
    """A barrier's path: one pose (batch 1, float64), forward and backward to the command."""
    hf = HeightField(hm, dtype=torch.float64)
    s0 = torch.tensor([1.55, 2.5, 0.0, 0.0, 0.0, 0.3], dtype=torch.float64)

    def fn():
        u = torch.tensor([0.8, 0.2], dtype=torch.float64, requires_grad=True)
        p = model.next_pose(s0, u, hf, DT)
        torch.autograd.grad(p[3].abs() + p[4].abs(), u)

    ms = _time(fn, repeats)
    med = float(np.median(ms))
    return {
        "dtype": "float64",
        "mode": "next_pose+bwd",
        "K": 1,
        "T": 1,
        "median_ms": med,
        "p99_ms": float(np.percentile(ms, 99)),
        "target_ms": None,
        "median_over_target": None,
        "loop_ms": None,
        "speedup_vs_loop": None,
    }


def format_table(rows: list[dict]) -> str:
    head = (
        f"{'dtype':<8} {'mode':<13} {'K':>4} {'T':>3} {'median ms':>10} {'p99 ms':>8} "
        f"{'/target':>8} {'loop ms':>9} {'speed-up':>9}"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        ratio = "-" if r["median_over_target"] is None else f"{r['median_over_target']:.2f}"
        loop = "-" if r["loop_ms"] is None else f"{r['loop_ms']:.1f}"
        speedup = "-" if r["speedup_vs_loop"] is None else f"{r['speedup_vs_loop']:.1f}×"
        lines.append(
            f"{r['dtype']:<8} {r['mode']:<13} {r['K']:>4} {r['T']:>3} {r['median_ms']:>10.3f} {r['p99_ms']:>8.3f} "
            f"{ratio:>8} {loop:>9} {speedup:>9}"
        )
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--K", type=int, default=800)
    p.add_argument("--T", type=int, default=10)
    p.add_argument("--repeats", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    torch.set_num_threads(1)
    rows = run(K=a.K, T=a.T, repeats=a.repeats, seed=a.seed)
    print(f"rollout batch, kinodynamic model, map {SIZE[0]} m × {SIZE[1]} m at {RESOLUTION} m, dt {DT} s, 1 thread")
    print(
        f"target: median ≤ {TARGET_MS:g} ms (float32, no_grad); "
        "reference 'loop' = one sequence at a time (no grad), scaled to K"
    )
    print(format_table(rows))


if __name__ == "__main__":
    main()
