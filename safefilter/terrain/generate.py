"""Procedural testbeds: rock beds modelled on the T-CBF paper's 3.1 m × 5 m rock bed, and natural ground.

``generate(kind, seed=...)`` builds a :class:`Testbed`: a
:class:`~safefilter.terrain.HeightMap` at 0.02 m per cell (the MuJoCo world's
hfield cell size), a start pose and a goal. The bed runs along x (5 m, start
near x = 0, goal near x = 5 m) and across y (3.1 m).

Difficulties (parameters in :data:`DIFFICULTIES`, a registry name → :class:`DifficultyParams`):

* ``"low"``: evenly packed low rocks, a continuous surface the crawler
  (wheel radius 0.06 m) drives over everywhere;
* ``"medium"``: larger rocks and elevation changes, small gaps (cracks a wheel
  can drop into), and a steep rock or ledge across the straight start–goal line;
* ``"high"``: large rocks up to 0.6 m, ledges (wooden slats, steps > 2 wheel
  radii) and steep mounds whose flanks (> 35°) roll the robot, several of them
  on the straight line.

On medium and high a gentler lane (low-style rocks) winds from start to goal
away from the straight line, so a traversable route exists while the direct
one is hazardous; :func:`generate` checks both with
:func:`~safefilter.terrain.analysis.analyze` and redraws (from the same seeded
generator) until they hold. Start and goal sit on pads cleared of rocks; a
flat floor band at z = 0 runs around the map's edge.

Natural families (:mod:`~safefilter.terrain.natural`, names in
:data:`NATURAL_FAMILIES`): ``"hills"``, ``"side_slope"`` and ``"ridges"`` share
the layout, the pads, the floor band and the seed scheme. :data:`GENERATORS`
maps every name in :data:`TERRAIN_KINDS` (the rock difficulties, then the
natural families) to its generator; :func:`generate` looks the name up there.

Seeds
-----
``generate(d, seed=s)`` draws from ``numpy.random.default_rng([s, code(d)])``
(``code`` is :attr:`DifficultyParams.code` for rocks, the family's ``code`` for
natural terrain; all distinct), so equal seeds give unrelated testbeds at
different kinds and the same testbed on every call. Training uses seeds
``[0, 10_000)`` and evaluation ``[10_000, 20_000)`` (:func:`testbed_seeds`,
:func:`seed_split`), so the two never share a testbed.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy import ndimage

from safefilter.errors import ConfigError
from safefilter.terrain import natural as _natural
from safefilter.terrain.analysis import TraversabilityLimits, analyze, line_profile
from safefilter.terrain.heightmap import HeightMap
from safefilter.terrain.testbed import (
    Drawn,
    Hazard,
    Range,
    Testbed,
    TestbedLayout,
    _Canvas,
    _count,
    _draw_until,
    _rotate,
    _smoothstep,
    _u,
)

__all__ = [
    "DifficultyParams",
    "TestbedLayout",
    "Hazard",
    "Testbed",
    "DIFFICULTIES",
    "NATURAL_FAMILIES",
    "TERRAIN_KINDS",
    "TerrainGenerator",
    "GENERATORS",
    "generate",
    "testbed_seeds",
    "seed_split",
    "TRAIN_SEEDS",
    "EVAL_SEEDS",
]


@dataclass(frozen=True)
class DifficultyParams:
    """How one difficulty builds its rock field (heights and lengths in metres, angles in radians).

    Attributes
    ----------
    code : int
        Mixed into the random stream with the seed.
    rock_spacing : float
        ``> 0``: rocks on a jittered grid of this pitch (evenly packed);
        ``0``: placed uniformly at random with ``rock_density``.
    rock_density : float
        Rocks per m² when placed at random.
    rock_radius, rock_height : Range
        Footprint semi-axis and peak height of one rock.
    rock_sharpness : Range
        Profile exponent q of ``h · (1 − d²)^q``: q < 1 steep sides, q > 1 gentle bells.
    rock_max_aspect : float
        A rock's height is at most this times its radius.
    texture : float
        Amplitude of a fine gravel texture over the whole bed.
    undulation : float
        Amplitude of the low-frequency relief under the rocks.
    undulation_wavelength : float
    undulation_max_slope : float
        The relief is scaled down until its own slope stays below this.
    gaps : tuple[int, int]
        Count range of cracks (narrow trenches).
    gap_width, gap_length, gap_depth : Range
    ledges : tuple[int, int]
        Count range of flat-topped slabs with vertical edges (wooden slats).
    ledge_height, ledge_length, ledge_width : Range
    mounds : tuple[int, int]
        Count range of steep truncated-pyramid mounds (side slopes).
    mound_height, mound_slope, mound_length : Range
    line_hazards : int
        Hazards placed across the straight start–goal line.
    line_hazard_kinds : tuple[str, ...]
        Kinds drawn for them ("rock", "ledge", "mound").
    line_rock_height, line_ledge_height : Range
        Heights of line hazards of kind "rock" and "ledge" ("mound" uses ``mound_height``).
    safe_lane : bool
        Build a gentle lane from start to goal away from the straight line.
    """

    code: int
    rock_spacing: float = 0.0
    rock_density: float = 0.0
    rock_radius: Range = (0.09, 0.14)
    rock_height: Range = (0.015, 0.045)
    rock_sharpness: Range = (1.5, 2.5)
    rock_max_aspect: float = 1.0
    texture: float = 0.006
    undulation: float = 0.02
    undulation_wavelength: float = 1.5
    undulation_max_slope: float = math.radians(5.0)
    gaps: tuple[int, int] = (0, 0)
    gap_width: Range = (0.06, 0.12)
    gap_length: Range = (0.15, 0.4)
    gap_depth: Range = (0.06, 0.12)
    ledges: tuple[int, int] = (0, 0)
    ledge_height: Range = (0.12, 0.25)
    ledge_length: Range = (0.4, 0.9)
    ledge_width: Range = (0.12, 0.25)
    mounds: tuple[int, int] = (0, 0)
    mound_height: Range = (0.3, 0.55)
    mound_slope: Range = (math.radians(38.0), math.radians(50.0))
    mound_length: Range = (0.8, 1.4)
    line_hazards: int = 0
    line_hazard_kinds: tuple[str, ...] = ("rock",)
    line_rock_height: Range = (0.22, 0.32)
    line_ledge_height: Range = (0.12, 0.16)
    safe_lane: bool = False


DIFFICULTIES: dict[str, DifficultyParams] = {
    "low": DifficultyParams(
        code=1,
        rock_spacing=0.15,
        rock_radius=(0.09, 0.15),
        rock_height=(0.015, 0.045),
        rock_sharpness=(0.9, 1.6),
        undulation=0.03,
        undulation_max_slope=math.radians(5.0),
    ),
    "medium": DifficultyParams(
        code=2,
        rock_density=24.0,
        rock_radius=(0.07, 0.28),
        rock_height=(0.03, 0.18),
        rock_sharpness=(0.8, 2.0),
        rock_max_aspect=0.8,
        undulation=0.08,
        undulation_wavelength=2.0,
        undulation_max_slope=math.radians(8.0),
        gaps=(6, 10),
        gap_width=(0.06, 0.11),
        gap_length=(0.15, 0.4),
        gap_depth=(0.05, 0.1),
        ledges=(0, 1),
        ledge_height=(0.08, 0.14),
        line_hazards=1,
        line_hazard_kinds=("rock", "ledge"),
        safe_lane=True,
    ),
    "high": DifficultyParams(
        code=3,
        rock_density=22.0,
        rock_radius=(0.08, 0.4),
        rock_height=(0.05, 0.45),
        rock_sharpness=(0.4, 1.2),
        rock_max_aspect=1.2,
        undulation=0.12,
        undulation_wavelength=2.5,
        undulation_max_slope=math.radians(10.0),
        gaps=(8, 12),
        gap_width=(0.1, 0.16),
        gap_length=(0.2, 0.5),
        gap_depth=(0.08, 0.15),
        ledges=(2, 4),
        ledge_height=(0.12, 0.25),
        mounds=(1, 2),
        line_hazards=2,
        line_hazard_kinds=("mound", "ledge", "rock"),
        line_rock_height=(0.3, 0.55),
        line_ledge_height=(0.15, 0.25),
        safe_lane=True,
    ),
}


# ---------------------------------------------------------------------- seeds
TRAIN_SEEDS = range(0, 10_000)
"""Seeds reserved for training testbeds."""
EVAL_SEEDS = range(10_000, 20_000)
"""Seeds reserved for evaluation testbeds."""
_SPLITS = {"train": TRAIN_SEEDS, "eval": EVAL_SEEDS}


def testbed_seeds(difficulty: str, n: int, *, split: str = "eval", offset: int = 0) -> list[int]:
    """``n`` seeds of a split: train ``[0, 10_000)``, eval ``[10_000, 20_000)`` (never overlapping).

    The numbers are the same for every terrain kind (``generate`` mixes the
    kind into the random stream); ``difficulty`` is checked so a typo fails
    here rather than later.

    Parameters
    ----------
    difficulty : str
        A terrain kind: a name in :data:`TERRAIN_KINDS` (rock difficulty or natural family).
    n : int
        How many seeds.
    split : {"train", "eval"}
    offset : int
        Skip the split's first ``offset`` seeds.
    """
    _generator(difficulty)
    if split not in _SPLITS:
        raise ConfigError(f"split must be one of {sorted(_SPLITS)}, got {split!r}")
    seeds = _SPLITS[split]
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
        raise ConfigError(f"n must be a non-negative integer, got {n!r}")
    if isinstance(offset, bool) or not isinstance(offset, (int, np.integer)) or offset < 0:
        raise ConfigError(f"offset must be a non-negative integer, got {offset!r}")
    if offset + n > len(seeds):
        raise ConfigError(f"the {split!r} split holds {len(seeds)} seeds; asked for {n} after {offset}")
    return list(seeds[offset : offset + n])


testbed_seeds.__test__ = False  # type: ignore[attr-defined]  # a "test*" name pytest must not collect


def seed_split(seed: int) -> str | None:
    """ "train", "eval", or None for a seed outside both ranges."""
    for name, r in _SPLITS.items():
        if seed in r:
            return name
    return None


def _params(difficulty: str) -> DifficultyParams:
    try:
        return DIFFICULTIES[difficulty]
    except (KeyError, TypeError):
        raise ConfigError(f"unknown difficulty {difficulty!r}; choose one of {sorted(DIFFICULTIES)}") from None


def _generator(kind: str) -> TerrainGenerator:
    try:
        return GENERATORS[kind]
    except (KeyError, TypeError):
        raise ConfigError(f"unknown terrain kind {kind!r}; choose one of {list(TERRAIN_KINDS)}") from None


def _stamp_rock(f, canvas, rng, cx, cy, radius, height, sharpness) -> None:
    """An irregular rock: elliptical footprint with a wobbly outline, profile h·(1 − d²)^q, slight tilt."""
    aspect = rng.uniform(0.6, 1.0)
    a, b = radius, radius * aspect
    phi = rng.uniform(0, math.pi)
    wob = rng.uniform(-0.12, 0.12, 3) / np.arange(2, 5)
    wph = rng.uniform(0, 2 * math.pi, 3)
    tilt = rng.uniform(-0.3, 0.3)
    win = canvas.window(cx, cy, radius * 1.4)
    if win is None:
        return
    sl, X, Y = win
    u, v = _rotate(X, Y, phi)
    theta = np.arctan2(v, u)
    outline = 1.0 + sum(w * np.cos(k * theta + p) for k, w, p in zip(range(2, 5), wob, wph))
    d = np.hypot(u / a, v / b) / outline
    z = height * np.clip(1.0 - d * d, 0.0, None) ** sharpness * np.clip(1.0 + tilt * u / a, 0.0, None)
    f[sl] = np.maximum(f[sl], z)


def _rock_field(canvas, rng, p: DifficultyParams, layout: TestbedLayout) -> np.ndarray:
    f = np.zeros((canvas.nx, canvas.ny))
    if p.rock_spacing > 0:
        s = p.rock_spacing
        gx = np.arange(s / 2, layout.length, s)
        gy = np.arange(s / 2, layout.width, s)
        centres = [(x + rng.uniform(-0.2, 0.2) * s, y + rng.uniform(-0.2, 0.2) * s) for x in gx for y in gy]
    else:
        n = rng.poisson(p.rock_density * layout.length * layout.width)
        centres = list(zip(rng.uniform(0, layout.length, n), rng.uniform(0, layout.width, n)))
    lo, hi = p.rock_radius
    for cx, cy in centres:
        r = lo + (hi - lo) * rng.uniform() ** 2  # many small rocks, few large ones
        h = min(_u(rng, p.rock_height), p.rock_max_aspect * r)
        _stamp_rock(f, canvas, rng, cx, cy, r, h, _u(rng, p.rock_sharpness))
    return f


def _stamp_ledge(f, canvas, cx, cy, length, width, height, phi) -> None:
    """A flat-topped slab (wooden slat) with vertical edges, rotated by phi."""
    win = canvas.window(cx, cy, math.hypot(length, width) / 2 + canvas.res)
    if win is None:
        return
    sl, X, Y = win
    u, v = _rotate(X, Y, phi)
    # signed distance outside the rectangle, in cells: a one-cell soft edge (anti-aliasing)
    out = np.maximum(np.abs(u) - length / 2, np.abs(v) - width / 2) / canvas.res
    z = height * np.clip(0.5 - out, 0.0, 1.0)
    f[sl] = np.maximum(f[sl], z)


def _stamp_mound(f, canvas, rng, cx, cy, length, height, slope, phi) -> None:
    """A rock pile: an elongated cone with a wobbly outline and a small flat top.

    Across its long axis (along phi) the flanks rise at ``slope``; along it they
    are gentler, so driving past the pile's side means driving on a side slope.
    """
    top = 0.15  # share of the radius that is flat on top
    b = height / math.tan(slope) / (1.0 - top)
    a = max(length / 2, b)
    wob = rng.uniform(-0.1, 0.1, 3) / np.arange(2, 5)
    wph = rng.uniform(0, 2 * math.pi, 3)
    win = canvas.window(cx, cy, a * 1.3)
    if win is None:
        return
    sl, X, Y = win
    u, v = _rotate(X, Y, phi)
    theta = np.arctan2(v, u)
    outline = 1.0 + sum(w * np.cos(k * theta + p) for k, w, p in zip(range(2, 5), wob, wph))
    rho = np.hypot(u / a, v / b) / outline
    z = height * np.clip((1.0 - rho) / (1.0 - top), 0.0, 1.0)
    f[sl] = np.maximum(f[sl], z)


def _stamp_gap(g, canvas, cx, cy, length, width, depth, phi) -> None:
    """A crack: an elongated trench with near-vertical walls (min-composited into ``g``)."""
    win = canvas.window(cx, cy, length / 2 + width)
    if win is None:
        return
    sl, X, Y = win
    u, v = _rotate(X, Y, phi)
    d = np.hypot(u / (length / 2), v / (width / 2))
    z = np.where(d <= 1.0, -depth, np.inf)
    g[sl] = np.minimum(g[sl], z)


def _undulation(canvas, rng, p: DifficultyParams) -> np.ndarray:
    if p.undulation <= 0:
        return np.zeros((canvas.nx, canvas.ny))
    noise = rng.standard_normal((canvas.nx, canvas.ny))
    u = ndimage.gaussian_filter(noise, p.undulation_wavelength / (2 * math.pi) / canvas.res, mode="reflect")
    u -= u.min()
    u *= p.undulation / max(u.max(), 1e-12)
    gx, gy = np.gradient(u, canvas.res)
    steepest = float(np.hypot(gx, gy).max())
    if steepest > math.tan(p.undulation_max_slope):
        u *= math.tan(p.undulation_max_slope) / steepest
    return u


def _distance_to_polyline(X, Y, pts: np.ndarray) -> np.ndarray:
    d = np.full(np.broadcast(X, Y).shape, np.inf)
    for (ax, ay), (bx, by) in zip(pts[:-1], pts[1:]):
        vx, vy = bx - ax, by - ay
        t = np.clip(((X - ax) * vx + (Y - ay) * vy) / (vx * vx + vy * vy), 0.0, 1.0)
        d = np.minimum(d, np.hypot(X - ax - t * vx, Y - ay - t * vy))
    return d


def _lane(rng, layout: TestbedLayout, start, goal) -> np.ndarray:
    """Waypoints start → two points on one side, ≥ lane_offset[0] off the straight line → goal."""
    lo = layout.border + layout.edge_blend + layout.lane_half_width
    hi = layout.width - lo
    xs = (0.28 * layout.length, 0.72 * layout.length)
    yl = [start[1] + (xw - start[0]) / (goal[0] - start[0]) * (goal[1] - start[1]) for xw in xs]
    room = {1.0: min(hi - y for y in yl), -1.0: min(y - lo for y in yl)}
    sides = [sd for sd, r in room.items() if r >= layout.lane_offset[0]] or [max(room, key=room.__getitem__)]
    side = float(rng.choice(sides))
    pts = [start[:2]]
    for xw, y in zip(xs, yl):
        off = min(_u(rng, layout.lane_offset), room[side])
        pts.append((xw + rng.uniform(-0.15, 0.15), y + side * off))
    pts.append(goal)
    return np.array(pts, dtype=np.float64)


def _line_hazard(fpos, canvas, rng, p: DifficultyParams, kind: str, x: float, y: float, heading: float) -> Hazard:
    """A hazard centred on the straight line at (x, y), oriented to block it."""
    if kind == "ledge":
        h = _u(rng, p.line_ledge_height)
        length = rng.uniform(0.6, 0.9)
        _stamp_ledge(
            fpos, canvas, x, y, length, rng.uniform(0.2, 0.3), h, heading + math.pi / 2 + rng.uniform(-0.3, 0.3)
        )
        return Hazard("ledge", x, y, length / 2, h, on_line=True)
    if kind == "mound":
        h = _u(rng, p.mound_height)
        length = _u(rng, p.mound_length)
        _stamp_mound(fpos, canvas, rng, x, y, length, h, _u(rng, p.mound_slope), heading + rng.uniform(-0.4, 0.4))
        return Hazard("mound", x, y, length / 2, h, on_line=True)
    if kind == "rock":
        h = _u(rng, p.line_rock_height)
        r = rng.uniform(0.22, 0.32)
        _stamp_rock(fpos, canvas, rng, x, y, r, h, rng.uniform(0.3, 0.5))
        return Hazard("rock", x, y, r, h, on_line=True)
    raise ConfigError(f"unknown line hazard kind {kind!r}")


def _draw(rng: np.random.Generator, p: DifficultyParams, layout: TestbedLayout):
    canvas = _Canvas(layout)
    L, W = layout.length, layout.width
    cy = W / 2
    start_xy = (layout.start_x, cy + rng.uniform(-layout.end_jitter, layout.end_jitter))
    goal_xy = (L - layout.start_x, cy + rng.uniform(-layout.end_jitter, layout.end_jitter))
    heading = math.atan2(goal_xy[1] - start_xy[1], goal_xy[0] - start_xy[0])

    base = _undulation(canvas, rng, p)
    rough = _rock_field(canvas, rng, p, layout)
    hazards: list[Hazard] = []
    margin = layout.border + layout.edge_blend
    for _ in range(_count(rng, p.ledges)):
        x, y = rng.uniform(margin + 0.3, L - margin - 0.3), rng.uniform(margin + 0.3, W - margin - 0.3)
        length, h = _u(rng, p.ledge_length), _u(rng, p.ledge_height)
        _stamp_ledge(rough, canvas, x, y, length, _u(rng, p.ledge_width), h, rng.uniform(0, math.pi))
        hazards.append(Hazard("ledge", x, y, length / 2, h))
    for _ in range(_count(rng, p.mounds)):
        x, y = rng.uniform(margin + 0.5, L - margin - 0.5), rng.uniform(margin + 0.5, W - margin - 0.5)
        length, h = _u(rng, p.mound_length), _u(rng, p.mound_height)
        # long axis roughly along x: driving past it means driving along its flank
        _stamp_mound(rough, canvas, rng, x, y, length, h, _u(rng, p.mound_slope), rng.uniform(-0.5, 0.5))
        hazards.append(Hazard("mound", x, y, length / 2, h))
    ts = np.linspace(0.35, 0.65, p.line_hazards) if p.line_hazards > 1 else np.array([0.5])[: p.line_hazards]
    for t in ts:
        t = float(np.clip(t + rng.uniform(-0.05, 0.05), 0.3, 0.7))
        x = start_xy[0] + t * (goal_xy[0] - start_xy[0])
        y = start_xy[1] + t * (goal_xy[1] - start_xy[1])
        kind = str(rng.choice(list(p.line_hazard_kinds)))
        hazards.append(_line_hazard(rough, canvas, rng, p, kind, x, y, heading))
    gaps = np.full_like(rough, np.inf)
    for _ in range(_count(rng, p.gaps)):
        x, y = rng.uniform(margin, L - margin), rng.uniform(margin, W - margin)
        length, depth = _u(rng, p.gap_length), _u(rng, p.gap_depth)
        _stamp_gap(gaps, canvas, x, y, length, _u(rng, p.gap_width), depth, rng.uniform(0, math.pi))
        hazards.append(Hazard("gap", x, y, length / 2, -depth))
    X, Y = canvas.x[:, None], canvas.y[None, :]
    lane = None
    if p.safe_lane:
        # a carpet of low rocks under everything; the lane keeps only the carpet
        gentle = _rock_field(canvas, rng, DIFFICULTIES["low"], layout)
        relief = np.minimum(np.maximum(rough, gentle), gaps)
        lane = _lane(rng, layout, start_xy, goal_xy)
        d = _distance_to_polyline(X, Y, lane)
        w = _smoothstep((d - layout.lane_half_width) / layout.lane_blend)
        relief = w * relief + (1.0 - w) * gentle
    else:
        relief = np.minimum(rough, gaps)
    keep = np.ones((canvas.nx, canvas.ny))
    if p.safe_lane:
        keep = w
    for px, py in (start_xy, goal_xy):
        d = np.hypot(X - px, Y - py)
        w_pad = _smoothstep((d - layout.pad_radius) / layout.pad_blend)
        relief = relief * w_pad
        keep = keep * w_pad
    # forget placed features that the lane or the pads flattened
    hazards = [hz for hz in hazards if keep[canvas.index(hz.x, hz.y)] >= 0.5]
    edge = np.minimum(np.minimum(X, L - X), np.minimum(Y, W - Y))
    w_edge = _smoothstep((edge - layout.border) / layout.edge_blend)
    if p.texture > 0:
        grain = ndimage.gaussian_filter(rng.standard_normal(relief.shape), 0.02 / canvas.res)
        relief = relief + p.texture * grain / max(float(np.abs(grain).max()), 1e-12)
    heights = np.clip(w_edge * (base + relief), -layout.max_height / 2, layout.max_height)
    hm = HeightMap(heights, layout.resolution)
    return hm, (start_xy[0], start_xy[1], heading), goal_xy, hazards, lane


def _check(hm: HeightMap, start, goal, hazards, p: DifficultyParams, limits: TraversabilityLimits) -> bool:
    if sum(hz.on_line for hz in hazards) < p.line_hazards:  # the lane flattened one
        return False
    an = analyze(hm, limits)
    if not an.connected(start[:2], goal):
        return False
    if p.line_hazards > 0 and not line_profile(an, start[:2], goal).crosses_hazard:
        return False
    return True


def _generate_rocks(
    difficulty: str,
    *,
    seed: int | None = None,
    layout: TestbedLayout | None = None,
    limits: TraversabilityLimits | None = None,
    max_attempts: int = 20,
) -> Testbed:
    """A rock testbed of one difficulty (the generator behind ``generate("low" | "medium" | "high")``)."""
    p = _params(difficulty)
    lay = TestbedLayout() if layout is None else layout
    lim = limits or TraversabilityLimits()

    def draw(rng: np.random.Generator) -> Drawn | None:
        hm, start, goal, hazards, lane = _draw(rng, p, lay)
        return (hm, start, goal, hazards, lane) if _check(hm, start, goal, hazards, p, lim) else None

    return _draw_until(difficulty, p.code, seed, max_attempts, draw)


def generate(
    difficulty: str,
    *,
    seed: int | None = None,
    layout: TestbedLayout | None = None,
    limits: TraversabilityLimits | None = None,
    max_attempts: int = 20,
) -> Testbed:
    """A seeded testbed of the given terrain kind (see the module docstring).

    Parameters
    ----------
    difficulty : str
        A name in :data:`TERRAIN_KINDS`: a rock difficulty ("low", "medium",
        "high"; keys of :data:`DIFFICULTIES`) or a natural family ("hills",
        "side_slope", "ridges"; see :mod:`~safefilter.terrain.natural`).
    seed : int, optional
        Non-negative; ``None`` draws one (recorded in ``Testbed.seed``).
    layout : TestbedLayout, optional
        Bed size, resolution, pads and lane geometry.
    limits : TraversabilityLimits, optional
        Robot limits for the checks (a route from start to goal through free
        cells; on medium and high, a hazard on the straight line).
    max_attempts : int
        Redraws before giving up.

    Raises
    ------
    ConfigError
        Unknown terrain kind or a bad seed.
    TerrainError
        No draw passed the checks within ``max_attempts``.
    """
    return _generator(difficulty)(seed=seed, layout=layout, limits=limits, max_attempts=max_attempts)


class TerrainGenerator(Protocol):
    """What :data:`GENERATORS` holds: ``generator(seed=..., layout=..., limits=..., max_attempts=...)`` → Testbed."""

    def __call__(
        self,
        *,
        seed: int | None = None,
        layout: TestbedLayout | None = None,
        limits: TraversabilityLimits | None = None,
        max_attempts: int = 20,
    ) -> Testbed: ...


NATURAL_FAMILIES: tuple[str, ...] = _natural.NATURAL_FAMILIES
"""Names of the natural terrain families ("hills", "side_slope", "ridges")."""

GENERATORS: dict[str, TerrainGenerator] = {
    **{d: functools.partial(_generate_rocks, d) for d in DIFFICULTIES},
    **{f: functools.partial(_natural.generate_natural, f) for f in NATURAL_FAMILIES},
}
"""Registry: terrain kind name → generator; :func:`generate` dispatches through it."""

TERRAIN_KINDS: tuple[str, ...] = tuple(GENERATORS)
"""Every name :func:`generate` accepts: the rock difficulties (low, medium, high), then the natural families."""
