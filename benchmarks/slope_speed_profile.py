"""How the shipped T-CBF's value changes with speed on planar side slopes, and what the one-step
condition would allow.

A contrast for the natural-terrain timeouts of Table I v2 (docs/benchmarks.md, "Natural terrain"),
where the barrier called driving at speed unsafe on the testbeds' slopes (see
``benchmarks/replay_filter_step.py``). For planar cross slopes (the
probes' patch geometry, :mod:`safefilter.barriers.tcbf.probes`; the shipped model has no attitude
input) it prints h(patch, (v, 0)) over v, then the ramp the *true* one-step condition
``h(v_next) ≥ (1 − γ)·h(v_prev)`` allows from a crawl (each step the fastest v on a 0.01 m/s grid that
meets it; the patch is held fixed, so this isolates the command's effect). Nothing is simulated.

Run ``python benchmarks/slope_speed_profile.py`` (≈ 2 s; the output is
``benchmarks/results/table1_v2/slope_speed_profile.txt``).
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import torch

from safefilter.barriers.tcbf import load_default
from safefilter.barriers.tcbf.probes import GROUND
from safefilter.terrain import PatchSpec

SLOPES_DEG = (0.0, 5.0, 9.0, 12.0, 15.0)
SPEEDS = np.round(np.arange(-0.2, 1.0001, 0.01), 2)


def profile(model, slope_deg: float, speeds: np.ndarray, spec: PatchSpec) -> np.ndarray:
    """h for each speed [m/s] (ω = 0) on a planar cross slope of ``slope_deg`` [deg]."""
    lateral = (np.arange(spec.cols) - (spec.cols - 1) / 2.0) * spec.resolution
    patch = GROUND + math.tan(math.radians(slope_deg)) * np.ones((spec.rows, 1)) * lateral[None, :]
    p = torch.tensor(np.repeat(patch[None], len(speeds), axis=0), dtype=torch.float32)
    u = torch.tensor(np.stack([speeds, np.zeros_like(speeds)], axis=1), dtype=torch.float32)
    with torch.no_grad():
        return model(p, u).double().numpy()


def ramp(h: np.ndarray, speeds: np.ndarray, gamma: float, start: float, steps: int = 20) -> list[float]:
    """Speeds the true one-step condition allows, step after step, from ``start`` (the fastest each time)."""
    out, i = [start], int(np.argmin(np.abs(speeds - start)))
    for _ in range(steps):
        ok = np.nonzero(h >= (1.0 - gamma) * h[i])[0]
        i = int(ok[np.argmax(speeds[ok])])
        out.append(float(speeds[i]))
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gamma", type=float, default=0.1, help="decay rate γ per control period (default 0.1)")
    ap.add_argument("--start", type=float, default=0.05, help="the crawl to ramp from [m/s] (default 0.05)")
    args = ap.parse_args(argv)
    model, spec = load_default(), PatchSpec()
    print(f"shipped T-CBF, planar cross slopes, ω = 0; γ = {args.gamma}")
    shown = [-0.2, 0.0, 0.05, 0.1, 0.2, 0.4, 0.6, 0.8, 1.0]
    cols = [int(np.argmin(np.abs(SPEEDS - v))) for v in shown]
    print("slope [deg] | " + " | ".join(f"h(v={v:+.2f})" for v in shown) + f" | ramp from {args.start} m/s")
    for deg in SLOPES_DEG:
        h = profile(model, deg, SPEEDS, spec)
        r = ramp(h, SPEEDS, args.gamma, args.start)
        full = next((k for k, v in enumerate(r) if v >= 0.999), None)
        reach = f"1 m/s after {full} steps" if full is not None else f"at most {max(r):.2f} m/s in {len(r) - 1} steps"
        print(
            f"{deg:4.0f} | "
            + " | ".join(f"{h[c]:+.3f}" for c in cols)
            + f" | {reach}: "
            + " → ".join(f"{v:.2f}" for v in r[:8])
        )


if __name__ == "__main__":
    main()
