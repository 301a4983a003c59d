"""Plot one generated testbed of each natural terrain family (hills, side_slope, ridges).

Each panel is a hill-shaded top view of the heights [m] with the start
(triangle, arrow: yaw), the goal (star) and the recorded hazards (dashed
circles of radius ``size``); the title gives the seed, the steepest footprint
slope [°] (gradient of the heights smoothed with the analysis' 0.06 m
Gaussian) and the height range [m].

Run: ``python benchmarks/plot_natural_terrain.py --out docs/natural_terrain.png``
(``--seed``: one testbed seed for every family, or one per family in the order
hills, side_slope, ridges — the default ``5 4 4`` shows a hilly bed, a bank
beside the route and ridges with a gully; ``--rocks`` adds a ``high`` rock bed
for comparison). ``plot()`` returns the Figure.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from safefilter.eval import plot_top_view  # noqa: E402
from safefilter.terrain import NATURAL_FAMILIES, TraversabilityLimits, analyze, generate  # noqa: E402

DEFAULT_SEEDS = (5, 4, 4)


def plot(seeds: int | Sequence[int] = DEFAULT_SEEDS, *, rocks: bool = False, path: str | Path | None = None) -> Figure:
    """One panel per family (and one ``high`` rock bed if ``rocks``); saved to ``path`` when given.

    ``seeds``: one seed for every panel, or one per family (the rock bed takes the first).
    """
    kinds = [*NATURAL_FAMILIES, *(["high"] if rocks else [])]
    per = [int(seeds)] * len(NATURAL_FAMILIES) if isinstance(seeds, int) else [int(s) for s in seeds]
    if len(per) != len(NATURAL_FAMILIES):
        raise ValueError(f"give one seed or {len(NATURAL_FAMILIES)} (one per family), got {seeds!r}")
    per.append(per[0])
    fig = Figure(figsize=(9.5, 3.9 * len(kinds)))
    for k, (kind, seed) in enumerate(zip(kinds, per)):
        tb = generate(kind, seed=seed)
        an = analyze(tb.heightmap, TraversabilityLimits())
        h = tb.heightmap.heights
        steepest = math.degrees(float(np.max(an.slope)))
        ax = fig.add_subplot(len(kinds), 1, k + 1)
        plot_top_view(
            tb.heightmap,
            start=tb.start,
            goal=tb.goal,
            hazards=tb.hazards,
            ax=ax,
            title=(
                f"{kind}, seed {seed}: steepest {steepest:.1f}°, heights [{h.min():.2f}, {h.max():.2f}] m, "
                f"{len(tb.hazards)} hazards ({', '.join(sorted({hz.kind for hz in tb.hazards})) or 'none'})"
            ),
        )
    fig.tight_layout()
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=110, bbox_inches="tight")
    return fig


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/natural_terrain.png", help="PNG to write")
    ap.add_argument(
        "--seed",
        type=int,
        nargs="+",
        default=list(DEFAULT_SEEDS),
        help="one seed, or one per family (hills side_slope ridges)",
    )
    ap.add_argument("--rocks", action="store_true", help="add a 'high' rock bed for comparison")
    args = ap.parse_args(argv)
    plot(args.seed[0] if len(args.seed) == 1 else args.seed, rocks=args.rocks, path=args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
