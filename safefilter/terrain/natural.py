"""Natural terrain families beside the rock testbeds: hills, side slopes, ridges and gullies.

A traversability barrier trained on rock beds alone has never seen natural
ground. The generators here build it on the rock beds' layout
(:class:`~safefilter.terrain.generate.TestbedLayout`: 5 m along x × 3.1 m across
y, 0.02 m cells, start near x = 0.45 m facing the goal near x = 4.55 m, a flat
floor band at z = 0 around the edge, flat pads at start and goal) and return
the same :class:`~safefilter.terrain.generate.Testbed`;
``generate(name, seed=...)`` reaches them through
:data:`~safefilter.terrain.generate.GENERATORS`. Heights [m], lengths [m],
angles [rad] (degrees below for reading).

Families (default parameters in :data:`NATURAL_PARAMS`, a registry name → params):

* ``"hills"`` (:class:`HillsParams`, code 11): multi-octave fractal noise —
  Gaussian-filtered white noise per octave, wavelengths from λ₀ down to
  0.2 m in steps of the lacunarity, amplitudes falling by the persistence per
  octave. Drawn per seed: λ₀ ∈ [1.5, 3.5] m, lacunarity ∈ [1.8, 2.3],
  persistence ∈ [0.2, 0.5] (the roughness: how much of the relief sits in the
  short wavelengths; below 0.5 the long wavelengths carry the steepest
  slopes), each octave's amplitude ±30 %, the relief (peak to peak)
  ∈ [0.25, 0.8] m, and a cap on the steepest footprint slope ∈ [15°, 38°] (the
  heights are scaled down until it holds — it usually binds, so the relief
  ends up 0.1–0.45 m). Hazards: up to 6 of the most prominent hilltops (kind
  "mound", at the top; ``size`` = how far the hill stays above half its
  prominence, at most λ₀ / 4 and 0.6 m, so a flank approach passes along the
  hillside; ``height`` = prominence).
* ``"side_slope"`` (:class:`SideSlopeParams`, code 12): an embankment band — a
  planar face at the cross slope θ with rounded toe and shoulder (0.06 m) —
  that the robot drives along (roll) or up (pitch). θ ∈ [10°, 40°] is drawn
  per seed and is the map's steepest footprint slope exactly (the finished
  heights are scaled so, by at most 1.5×). One of three layouts per seed:
  ``"bank"`` (a raised bank beside the straight start–goal line, its toe
  0.35–0.5 m from it, its steep face towards it, a bench 0.2–0.6 m wide on
  top and a gentler back face; start and goal lie off-centre away from it),
  ``"valley"`` (a trench along the line whose floor, 0.6–1.1 m wide, is the
  route, between a wall at θ and a gentler one; the floor ramps down from the
  start pad and up to the goal pad at ≤ 12°) and ``"crossing"`` (a bank across the bed, climbed or descended
  head-on). The planar face is 0.3–0.9 m wide (0.25–0.6 m on a crossing;
  narrower where the bed has no room), so the rise is tan θ times that: at
  most 0.5 m (a trench at most 0.25 m deep; where room is short the wander,
  the bench and the floor shrink first); the back face's slope is
  0.6–1 × the front's; the height varies along the band (least share 0.6–1,
  0.35–0.7 on a crossing so a lower saddle exists), the axis turns up to 8°
  from the line (or its normal) and wanders sideways by up to 0.2 m. Mild
  fractal roughness on top (wavelengths 0.2–0.8 m, its own steepest slope
  2°–6°). Hazards: up to 6 of the steepest spots of the faces, 0.5 m apart
  (kind "mound"; ``size`` = half the face width).
* ``"ridges"`` (:class:`RidgesParams`, code 13): 1–3 ridges (crests
  0.08–0.4 m high) and 1–2 gullies (0.06–0.22 m deep), each running along the
  bed (40 %) or across it, ±25°, 1.5–3 m long at full height (shortened to
  fit) with tapered ends. Each has its own flank slope ∈ [12°, 42°] on its
  steep side over a planar width of 0.2–0.5 m (which sets its height), the
  other flank 0.6–1 × as steep (asymmetric cuestas), a rounded crest
  (0.04–0.15 m), a height varying along it (least share 0.3–1: saddles) and a
  sideways meander (up to 0.2 m); gullies may have a flat floor (up to 0.2 m
  wide); features are kept apart where they fit. Under them gentle hills
  (0–0.1 m peak to peak) and fractal roughness (steepest 2°–7°); the whole map
  is capped at 45°. Hazards: points along the crests (kind "mound") and along
  the gullies (kind "gap", a negative ``height``: depth), every 0.6 m where
  the feature is at least half its height; ``size`` = half the
  cross-section's width.

Shared construction
-------------------
Slopes are footprint slopes as in :func:`~safefilter.terrain.analysis.analyze`:
the gradient of the heights smoothed with a Gaussian of
``TraversabilityLimits.slope_sigma`` (0.06 m). Noise is kept off the floor band
and the pads by an envelope (0 there, rising over 0.3–0.5 m) applied before and
after filtering, so no cliff forms where it fades; bands and ridges are placed
clear of the band and the pads. The rock beds' floor band and pad blends
(``TestbedLayout.border``, ``edge_blend``, ``pad_radius``, ``pad_blend``) are
applied last, so start and goal sit on flat ground at z = 0 exactly like the
rock beds. Heights are scaled (hills, ridges) or limited by construction
(side slopes) to [−0.46, 0.92] × ``max_height`` — [−0.276, 0.552] m with the
default layout — and finally clipped to the layout's range.

Each draw must leave a route of free cells from start to goal
(:meth:`~safefilter.terrain.analysis.TerrainAnalysis.connected`); otherwise
the generator draws again from the same stream, up to ``max_attempts``.

Seeds
-----
``generate(name, seed=s)`` draws from ``numpy.random.default_rng([s, code])``
with the family's ``code`` (11, 12, 13; the rock difficulties use 1, 2, 3),
and uses the rock beds' train/eval seed split
(:func:`~safefilter.terrain.generate.testbed_seeds`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy import ndimage

from safefilter.errors import ConfigError
from safefilter.terrain.analysis import TraversabilityLimits, analyze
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
    "HillsParams",
    "SideSlopeParams",
    "RidgesParams",
    "NaturalParams",
    "NATURAL_PARAMS",
    "NATURAL_FAMILIES",
    "SIDE_SLOPE_LAYOUTS",
    "generate_natural",
]

_HIGH = 0.92  # share of max_height the relief may reach (the rest: headroom below the clip)
_LOW = 0.46  # share of max_height the relief may sink below 0 (the clip is at max_height / 2)

SIDE_SLOPE_LAYOUTS = ("bank", "valley", "crossing")
"""Layouts of the ``"side_slope"`` family (see the module docstring)."""


def _check_range(owner: object, name: str, lo: float = 0.0, hi: float = math.inf, *, strict: bool = False) -> None:
    r = getattr(owner, name)
    ok = (
        isinstance(r, tuple)
        and len(r) == 2
        and all(np.isfinite(v) for v in r)
        and r[0] <= r[1]
        and (r[0] > lo if strict else r[0] >= lo)
        and r[1] <= hi
    )
    if not ok:
        raise ConfigError(f"{type(owner).__name__}.{name} must be a range (lo, hi) within [{lo}, {hi}], got {r!r}")


def _check_positive(owner: object, *names: str) -> None:
    for name in names:
        v = getattr(owner, name)
        if not (np.isfinite(v) and v > 0):
            raise ConfigError(f"{type(owner).__name__}.{name} must be positive, got {v!r}")


# ---------------------------------------------------------------------- parameters
@dataclass(frozen=True)
class HillsParams:
    """Fractal hills (heights and lengths in metres, angles in radians).

    Attributes
    ----------
    code : int
        Mixed into the random stream with the seed.
    wavelength : Range
        Largest octave's wavelength λ₀.
    min_wavelength : float
        Octaves stop above this wavelength (the finest roughness).
    lacunarity : Range
        Wavelength ratio of successive octaves.
    persistence : Range
        Amplitude ratio of successive octaves: the roughness (0.3 smooth
        rolling hills, 0.75 rough ground at every scale).
    octave_jitter : float
        Each octave's amplitude is scaled by ``1 ± octave_jitter`` (uniform).
    relief : Range
        Peak-to-peak height before the slope cap.
    max_slope : Range
        Cap on the steepest footprint slope, drawn per seed.
    ramp : float
        Width over which the hills rise from the floor band and the pads.
    hazards : int
        Most hilltops recorded.
    min_prominence : float
        Least rise of a recorded hilltop above the lowest point within λ₀ / 2.
    max_hazard_size : float
        A hilltop's ``size`` (its reach above half its prominence) is at most this and λ₀ / 4.
    """

    code: int = 11
    wavelength: Range = (1.5, 3.5)
    min_wavelength: float = 0.2
    lacunarity: Range = (1.8, 2.3)
    persistence: Range = (0.2, 0.5)
    octave_jitter: float = 0.3
    relief: Range = (0.25, 0.8)
    max_slope: Range = (math.radians(15.0), math.radians(38.0))
    ramp: float = 0.5
    hazards: int = 6
    min_prominence: float = 0.05
    max_hazard_size: float = 0.6

    def __post_init__(self) -> None:
        _check_range(self, "wavelength", strict=True)
        _check_range(self, "lacunarity", 1.0, strict=True)
        _check_range(self, "persistence", 0.0, 1.5, strict=True)
        _check_range(self, "relief", strict=True)
        _check_range(self, "max_slope", 0.0, math.radians(80.0), strict=True)
        _check_positive(self, "min_wavelength", "ramp", "min_prominence", "max_hazard_size")
        if not 0 <= self.octave_jitter < 1:
            raise ConfigError(f"HillsParams.octave_jitter must lie in [0, 1), got {self.octave_jitter!r}")
        if self.hazards < 0:
            raise ConfigError(f"HillsParams.hazards must be ≥ 0, got {self.hazards!r}")

    def draw(self, rng: np.random.Generator, layout: TestbedLayout, limits: TraversabilityLimits) -> Drawn | None:
        """One draw; None if it fails the route check."""
        return _draw_hills(self, rng, layout, limits)


@dataclass(frozen=True)
class SideSlopeParams:
    """Side slopes: embankments and valley walls (heights and lengths in metres, angles in radians).

    Attributes
    ----------
    code : int
        Mixed into the random stream with the seed.
    cross_slope : Range
        The steep face's slope θ, drawn per seed: the map's steepest footprint slope.
    layouts : tuple[str, ...]
        Layouts drawn from (a subset of :data:`SIDE_SLOPE_LAYOUTS`).
    face_width : Range
        Planar width of the steep face (the rise is θ's tangent times it, plus the rounding).
    crossing_face_width : Range
        The same on a crossing (narrower: a lower bank spans more of the bed).
    max_rise, max_depth : float
        Highest bank and deepest trench.
    min_rise : float
        A draw whose room allows less than this is redrawn.
    top_width : Range
        Flat bench on a bank.
    floor_width : Range
        Flat floor of a valley.
    back_ratio : Range
        tan(back face or second wall) / tan θ. A bank's ends ramp down as steeply as its back
        face, a crossing's as its front (so it spans most of the bed).
    valley_end_slope : float
        Steepest ramp of a valley's floor down from the start pad and up to the goal pad.
    rounding : float
        Length of the rounded toe and shoulder.
    variation : Range
        Least share of the full height along the band (steepness varies along it).
    crossing_variation : Range
        The same on a crossing (lower: a saddle to climb).
    variation_wavelength : Range
        Period of the variation along the band (lengthened where it would tilt the band too much).
    meander, meander_wavelength : Range
        Sideways wander of the band and its period.
    angle : float
        The band's axis turns by up to this from the start–goal line (or its normal).
    clearance : Range
        Distance of a bank's toe from the straight start–goal line.
    edge_clearance : float
        Extra gap between a band and the floor band's blend.
    roughness_slope : Range
        Steepest footprint slope of the roughness alone.
    roughness_wavelength : Range
        Its largest wavelength (octaves down to 0.2 m).
    roughness_persistence : Range
        Its amplitude ratio of successive octaves.
    max_rescale : float
        Most the finished heights are scaled up to bring the steepest slope to θ.
    hazards : int
        Most steep spots recorded.
    hazard_spacing : float
        Least distance between recorded steep spots.
    """

    code: int = 12
    cross_slope: Range = (math.radians(10.0), math.radians(40.0))
    layouts: tuple[str, ...] = SIDE_SLOPE_LAYOUTS
    face_width: Range = (0.3, 0.9)
    crossing_face_width: Range = (0.25, 0.6)
    max_rise: float = 0.5
    max_depth: float = 0.25
    min_rise: float = 0.03
    top_width: Range = (0.2, 0.6)
    floor_width: Range = (0.6, 1.1)
    back_ratio: Range = (0.6, 1.0)
    valley_end_slope: float = math.radians(12.0)
    rounding: float = 0.06
    variation: Range = (0.6, 1.0)
    crossing_variation: Range = (0.35, 0.7)
    variation_wavelength: Range = (1.5, 3.5)
    meander: Range = (0.0, 0.2)
    meander_wavelength: Range = (2.0, 4.5)
    angle: float = math.radians(8.0)
    clearance: Range = (0.35, 0.5)
    edge_clearance: float = 0.05
    roughness_slope: Range = (math.radians(2.0), math.radians(6.0))
    roughness_wavelength: Range = (0.3, 0.8)
    roughness_persistence: Range = (0.4, 0.7)
    max_rescale: float = 1.5
    hazards: int = 6
    hazard_spacing: float = 0.5

    def __post_init__(self) -> None:
        _check_range(self, "cross_slope", 0.0, math.radians(60.0), strict=True)
        for name in (
            "face_width",
            "crossing_face_width",
            "top_width",
            "floor_width",
            "variation_wavelength",
            "meander_wavelength",
        ):
            _check_range(self, name, strict=True)
        _check_range(self, "roughness_wavelength", strict=True)
        for name in ("back_ratio", "variation", "crossing_variation"):
            _check_range(self, name, 0.0, 1.0, strict=True)
        _check_range(self, "roughness_persistence", 0.0, 1.5, strict=True)
        _check_range(self, "meander")
        _check_range(self, "clearance")
        _check_range(self, "roughness_slope", 0.0, math.radians(30.0))
        _check_positive(
            self, "max_rise", "max_depth", "min_rise", "rounding", "max_rescale", "hazard_spacing", "valley_end_slope"
        )
        if self.angle < 0 or self.edge_clearance < 0:
            raise ConfigError("SideSlopeParams.angle and edge_clearance must be ≥ 0")
        bad = [k for k in self.layouts if k not in SIDE_SLOPE_LAYOUTS]
        if not self.layouts or bad:
            raise ConfigError(f"SideSlopeParams.layouts must be a non-empty subset of {SIDE_SLOPE_LAYOUTS}, got {bad}")
        if self.hazards < 0:
            raise ConfigError(f"SideSlopeParams.hazards must be ≥ 0, got {self.hazards!r}")

    def draw(self, rng: np.random.Generator, layout: TestbedLayout, limits: TraversabilityLimits) -> Drawn | None:
        """One draw; None if the bed has no room for it or it fails the route check."""
        return _draw_side_slope(self, rng, layout, limits)


@dataclass(frozen=True)
class RidgesParams:
    """Ridges and gullies (heights and lengths in metres, angles in radians).

    Attributes
    ----------
    code : int
        Mixed into the random stream with the seed.
    ridges, gullies : tuple[int, int]
        Count ranges.
    along_share : float
        Probability that a feature runs along the bed (the start–goal line) rather than across it.
    angle : float
        A feature's axis turns by up to this from along / across.
    length : Range
        Length at full height (tapered ends come on top).
    ridge_height, gully_depth : Range
        Bounds on a crest's height and a gully's depth (lowered further where the bed has no room).
    flank_slope : Range
        Slope of a feature's steep flank (drawn per feature).
    flank_width : Range
        Planar width of the steep flank: the height is its slope's tangent times it (within the bounds above).
    asymmetry : Range
        tan(gentle flank) / tan(steep flank); the end tapers' tangent is the two flanks' geometric mean.
    crest_rounding : Range
        Length over which the crest (and the toes) round off.
    gully_floor : Range
        Flat floor of a gully.
    variation : Range
        Least share of the height along a feature (saddles).
    variation_wavelength : Range
        Its period (lengthened where it would tilt the crest too much).
    meander, meander_wavelength : Range
        Sideways wander of a feature and its period.
    base_relief, base_wavelength : Range
        Gentle hills underneath: peak to peak and wavelength.
    roughness_slope, roughness_wavelength, roughness_persistence : Range
        Fractal roughness on top: its own steepest slope, largest wavelength, persistence.
    max_slope : float
        Cap on the map's steepest footprint slope.
    placements : int
        Tries to place a feature clear of the pads and the floor band before dropping it (the
        first half also keeps it off the features placed before).
    hazard_spacing : float
        Distance between recorded points along a crest or gully.
    """

    code: int = 13
    ridges: tuple[int, int] = (1, 3)
    gullies: tuple[int, int] = (1, 2)
    along_share: float = 0.4
    angle: float = math.radians(25.0)
    length: Range = (1.5, 3.0)
    ridge_height: Range = (0.08, 0.4)
    gully_depth: Range = (0.06, 0.22)
    flank_slope: Range = (math.radians(12.0), math.radians(42.0))
    flank_width: Range = (0.2, 0.5)
    asymmetry: Range = (0.6, 1.0)
    crest_rounding: Range = (0.04, 0.15)
    gully_floor: Range = (0.0, 0.2)
    variation: Range = (0.3, 1.0)
    variation_wavelength: Range = (1.0, 3.0)
    meander: Range = (0.0, 0.2)
    meander_wavelength: Range = (1.5, 4.0)
    base_relief: Range = (0.0, 0.1)
    base_wavelength: Range = (1.5, 3.0)
    roughness_slope: Range = (math.radians(2.0), math.radians(7.0))
    roughness_wavelength: Range = (0.3, 0.8)
    roughness_persistence: Range = (0.4, 0.7)
    max_slope: float = math.radians(45.0)
    placements: int = 12
    hazard_spacing: float = 0.6

    def __post_init__(self) -> None:
        for name in ("ridges", "gullies"):
            r = getattr(self, name)
            if not (isinstance(r, tuple) and len(r) == 2 and 0 <= r[0] <= r[1]):
                raise ConfigError(f"RidgesParams.{name} must be a count range (lo, hi), got {r!r}")
        if not 0 <= self.along_share <= 1:
            raise ConfigError(f"RidgesParams.along_share must lie in [0, 1], got {self.along_share!r}")
        for name in ("length", "ridge_height", "gully_depth", "crest_rounding", "variation_wavelength"):
            _check_range(self, name, strict=True)
        for name in ("flank_width", "meander_wavelength", "base_wavelength", "roughness_wavelength"):
            _check_range(self, name, strict=True)
        _check_range(self, "flank_slope", 0.0, math.radians(70.0), strict=True)
        for name in ("asymmetry", "variation"):
            _check_range(self, name, 0.0, 1.0, strict=True)
        _check_range(self, "roughness_persistence", 0.0, 1.5, strict=True)
        for name in ("gully_floor", "meander", "base_relief"):
            _check_range(self, name)
        _check_range(self, "roughness_slope", 0.0, math.radians(30.0))
        _check_positive(self, "max_slope", "hazard_spacing")
        if self.angle < 0 or self.placements < 1:
            raise ConfigError("RidgesParams.angle must be ≥ 0 and placements ≥ 1")

    def draw(self, rng: np.random.Generator, layout: TestbedLayout, limits: TraversabilityLimits) -> Drawn | None:
        """One draw; None if it fails the route check."""
        return _draw_ridges(self, rng, layout, limits)


NaturalParams = HillsParams | SideSlopeParams | RidgesParams
"""Parameters of any natural family."""

NATURAL_PARAMS: dict[str, NaturalParams] = {
    "hills": HillsParams(),
    "side_slope": SideSlopeParams(),
    "ridges": RidgesParams(),
}
"""Registry: natural family name → its default parameters (each knows how to draw itself)."""

NATURAL_FAMILIES: tuple[str, ...] = tuple(NATURAL_PARAMS)
"""Names of the natural families, in registry order."""


def generate_natural(
    family: str,
    *,
    seed: int | None = None,
    layout: TestbedLayout | None = None,
    limits: TraversabilityLimits | None = None,
    params: NaturalParams | None = None,
    max_attempts: int = 20,
) -> Testbed:
    """A seeded testbed of a natural family (see the module docstring).

    Parameters
    ----------
    family : {"hills", "side_slope", "ridges"}
        A key of :data:`NATURAL_PARAMS`.
    seed : int, optional
        Non-negative; ``None`` draws one (recorded in ``Testbed.seed``).
    layout : TestbedLayout, optional
        Bed size, resolution, floor band and pads.
    limits : TraversabilityLimits, optional
        Robot limits for the route check (``slope_sigma`` also sets how slopes are measured).
    params : HillsParams, SideSlopeParams or RidgesParams, optional
        The family's parameters (default: :data:`NATURAL_PARAMS` ``[family]``); their type must match the family.
    max_attempts : int
        Draws before giving up.

    Returns
    -------
    Testbed
        ``difficulty`` is the family name; ``lane`` is None.

    Raises
    ------
    ConfigError
        Unknown family, parameters of another family, or a bad seed.
    TerrainError
        No draw passed the checks within ``max_attempts``.
    """
    try:
        default = NATURAL_PARAMS[family]
    except (KeyError, TypeError):
        raise ConfigError(f"unknown natural family {family!r}; choose one of {list(NATURAL_FAMILIES)}") from None
    p = default if params is None else params
    if type(p) is not type(default):
        raise ConfigError(f"the {family!r} family takes {type(default).__name__}, got {type(p).__name__}")
    lay = TestbedLayout() if layout is None else layout
    lim = TraversabilityLimits() if limits is None else limits
    return _draw_until(family, p.code, seed, max_attempts, lambda rng: p.draw(rng, lay, lim))


# ---------------------------------------------------------------------- shared pieces
def _ramp(s: np.ndarray, width: float, rounding: float) -> np.ndarray:
    """0 for s ≤ 0, 1 for s ≥ width, linear between with parabolic (C¹) corners of length ``rounding``.

    The linear part's slope is ``1 / (width − rounding)``.
    """
    c = min(rounding, width / 2)
    if c <= 0:
        return np.clip(s / width, 0.0, 1.0)
    k = 1.0 / (width - c)
    t = np.clip(s, 0.0, width)
    out = k * (t - c / 2)
    out = np.where(t < c, k * t * t / (2 * c), out)
    return np.where(t > width - c, 1.0 - k * (width - t) ** 2 / (2 * c), out)


@dataclass(frozen=True)
class _Band:
    """An elongated feature: axis u through (x, y) along ``phi``, cross coordinate v along the left normal.

    Across, the profile rises over ``front`` to ``height``, stays there over
    ``top`` and falls over ``back``; ``sign`` = +1 puts the front at −v, −1 at
    +v. Along, it holds full height over ``|u| ≤ half_length`` and tapers to 0
    over ``taper`` beyond (with ``hip``: height × min(cross profile, taper), so
    the corners are hip-roof edges no steeper than the faces; without: their
    product, rounder ends whose corners can be steeper); its height varies as
    ``a + (1 − a)·(1 + cos)/2`` with ``variation`` a, peaking at ``u_peak``;
    its centre line wanders sideways by ``meander·sin``.
    """

    x: float
    y: float
    phi: float
    half_length: float
    taper: float
    height: float
    front: float
    top: float
    back: float
    rounding: float
    sign: float = 1.0
    variation: float = 1.0
    variation_wavelength: float = 1.0
    u_peak: float = 0.0
    meander: float = 0.0
    meander_wavelength: float = 1.0
    meander_phase: float = 0.0
    hip: bool = True

    def _offset(self, u: np.ndarray) -> np.ndarray:
        return self.meander * np.sin(2 * math.pi * u / self.meander_wavelength + self.meander_phase)

    def _taper(self, u: np.ndarray) -> np.ndarray:
        hl, tp = self.half_length, self.taper
        return _ramp(u + hl + tp, tp, self.rounding) - _ramp(u - hl, tp, self.rounding)

    def _vary(self, u: np.ndarray) -> np.ndarray:
        a = self.variation
        return a + (1.0 - a) * 0.5 * (1.0 + np.cos(2 * math.pi * (u - self.u_peak) / self.variation_wavelength))

    def along(self, u: np.ndarray) -> np.ndarray:
        """Share of the full height on the centre line at u: end tapers times the variation."""
        return self._taper(u) * self._vary(u)

    def field(self, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """Heights [m] at world points (broadcast arrays)."""
        u, v = _rotate(X - self.x, Y - self.y, self.phi)
        s = self.sign * (v - self._offset(u))
        c = self.rounding
        across = _ramp(s + self.top / 2 + self.front, self.front, c) - _ramp(s - self.top / 2, self.back, c)
        if self.hip:
            # the lower of the cross profile and the end taper: at the corners one of them sets the slope
            # (hip-roof edges), where the product would add both and be steeper than either
            return self.height * self._vary(u) * np.minimum(across, self._taper(u))
        return self.height * self._vary(u) * across * self._taper(u)

    def centre_line(self, u: float) -> tuple[float, float]:
        """World point (x, y) [m] of the band's centre line (middle of the top) at u."""
        off = float(self._offset(np.asarray(u)))
        cp, sp = math.cos(self.phi), math.sin(self.phi)
        return self.x + u * cp - off * sp, self.y + u * sp + off * cp


def _ends(
    rng: np.random.Generator, layout: TestbedLayout, lo: float = -1.0, hi: float = 1.0, side: float = 1.0
) -> tuple[tuple[float, float], tuple[float, float], float]:
    """Start and goal (x, y) [m] (y = centre + side · end_jitter · U(lo, hi)) and the heading between them [rad]."""
    cy = layout.width / 2
    j = layout.end_jitter
    start = (layout.start_x, cy + side * j * rng.uniform(lo, hi))
    goal = (layout.length - layout.start_x, cy + side * j * rng.uniform(lo, hi))
    return start, goal, math.atan2(goal[1] - start[1], goal[0] - start[0])


def _grid(canvas: _Canvas) -> tuple[np.ndarray, np.ndarray]:
    return canvas.x[:, None], canvas.y[None, :]


def _envelope(canvas: _Canvas, layout: TestbedLayout, ends, ramp: float) -> np.ndarray:
    """0 on the floor band and the pad discs, rising to 1 over ``ramp`` [m] from each.

    A product of smoothsteps (one per side and per pad), so it has no crease
    where two of them meet (a minimum of distances would, at the corners).
    """
    X, Y = _grid(canvas)
    w = np.ones((canvas.nx, canvas.ny))
    for d in (X, layout.length - X, Y, layout.width - Y):
        w = w * _smoothstep((d - layout.border) / ramp)
    for px, py in ends:
        w = w * _smoothstep((np.hypot(X - px, Y - py) - layout.pad_radius) / ramp)
    return w


def _flat_mask(canvas: _Canvas, layout: TestbedLayout, ends) -> np.ndarray:
    """The rock beds' blend: 0 on the floor band and the pads, 1 beyond ``edge_blend`` / ``pad_blend``.

    Computed as on the rock beds (the edge from the nearest side); the
    natural relief is already ~0 wherever this is below 1.
    """
    X, Y = _grid(canvas)
    edge = np.minimum(np.minimum(X, layout.length - X), np.minimum(Y, layout.width - Y))
    w = _smoothstep((edge - layout.border) / layout.edge_blend)
    for px, py in ends:
        w = w * _smoothstep((np.hypot(X - px, Y - py) - layout.pad_radius) / layout.pad_blend)
    return w


def _octaves(longest: float, lacunarity: float, shortest: float) -> list[float]:
    out = [longest]
    while out[-1] / lacunarity >= shortest:
        out.append(out[-1] / lacunarity)
    return out


def _fbm(
    canvas: _Canvas, rng: np.random.Generator, wavelengths: list[float], amplitudes: list[float], envelope: np.ndarray
) -> np.ndarray:
    """Sum of Gaussian-filtered white noise octaves (unit rms each where ``envelope`` = 1, times the amplitude).

    The noise is multiplied by the envelope before filtering and the sum after,
    so it fades smoothly to 0 where the envelope is 0.
    """
    out = np.zeros((canvas.nx, canvas.ny))
    for lam, amp in zip(wavelengths, amplitudes):
        sigma = lam / (2 * math.pi) / canvas.res  # [cells]
        noise = ndimage.gaussian_filter(rng.standard_normal(out.shape) * envelope, sigma, mode="constant")
        out += amp * 2.0 * math.sqrt(math.pi) * sigma * noise  # white noise filtered so: rms 1 / (2 √π σ)
    return out * envelope


def _slope_tan(h: np.ndarray, res: float, sigma: float) -> np.ndarray:
    """tan of the footprint slope: the gradient of ``h`` smoothed with a Gaussian of ``sigma`` [m] (as in analyze)."""
    smooth = ndimage.gaussian_filter(h, sigma / res, mode="nearest") if sigma > 0 else h
    gx, gy = np.gradient(smooth, res)
    return np.hypot(gx, gy)


def _range_factor(h: np.ndarray, layout: TestbedLayout) -> float:
    """Largest factor ≤ 1 that keeps ``h`` within [−_LOW, _HIGH] × max_height."""
    f = 1.0
    top, bottom = float(h.max()), float(h.min())
    if top > _HIGH * layout.max_height:
        f = min(f, _HIGH * layout.max_height / top)
    if bottom < -_LOW * layout.max_height:
        f = min(f, _LOW * layout.max_height / -bottom)
    return f


def _roughness(
    canvas: _Canvas,
    rng: np.random.Generator,
    layout: TestbedLayout,
    ends,
    longest: Range,
    persistence: Range,
    slope: Range,
    sigma: float,
) -> np.ndarray:
    """Mild fractal roughness off the flat areas, scaled so its own steepest footprint slope is drawn from ``slope``."""
    lams = _octaves(_u(rng, longest), 2.0, 0.2)
    pers = _u(rng, persistence)
    target = math.tan(_u(rng, slope))
    env = _envelope(canvas, layout, ends, 0.3)
    r = _fbm(canvas, rng, lams, [pers**k for k in range(len(lams))], env)
    steepest = float(_slope_tan(r, canvas.res, sigma).max())
    return r * (target / steepest) if steepest > 0 else r


def _finish(
    h: np.ndarray, layout: TestbedLayout, start, goal, heading: float, limits: TraversabilityLimits
) -> tuple[HeightMap, tuple[float, float, float]] | None:
    """Clip to the layout's range; None if no route of free cells joins start and goal."""
    heights = np.clip(h, -layout.max_height / 2, layout.max_height)
    hm = HeightMap(heights, layout.resolution)
    if not analyze(hm, limits).connected(start, goal):
        return None
    return hm, (float(start[0]), float(start[1]), float(heading))


def _spread_maxima(
    score: np.ndarray, candidates: np.ndarray, res: float, n: int, spacing: float
) -> list[tuple[int, int]]:
    """Up to ``n`` candidate cells, best ``score`` first, each at least ``spacing`` [m] from the ones before."""
    idx = np.flatnonzero(candidates)
    if n <= 0 or idx.size == 0:
        return []
    order = idx[np.argsort(-score.ravel()[idx], kind="stable")]
    ny = score.shape[1]
    chosen: list[tuple[int, int]] = []
    r2 = (spacing / res) ** 2
    for k in order:
        i, j = divmod(int(k), ny)
        if all((i - a) ** 2 + (j - b) ** 2 >= r2 for a, b in chosen):
            chosen.append((i, j))
            if len(chosen) == n:
                break
    return chosen


def _window(shape: tuple[int, int], i: int, j: int, r: int) -> tuple[slice, slice]:
    return slice(max(i - r, 0), min(i + r + 1, shape[0])), slice(max(j - r, 0), min(j + r + 1, shape[1]))


# ---------------------------------------------------------------------- hills
def _draw_hills(
    p: HillsParams, rng: np.random.Generator, layout: TestbedLayout, limits: TraversabilityLimits
) -> Drawn | None:
    canvas = _Canvas(layout)
    start, goal, heading = _ends(rng, layout)
    lam0 = _u(rng, p.wavelength)
    lams = _octaves(lam0, _u(rng, p.lacunarity), p.min_wavelength)
    pers = _u(rng, p.persistence)
    amps = [pers**k * (1.0 + p.octave_jitter * rng.uniform(-1.0, 1.0)) for k in range(len(lams))]
    relief = _u(rng, p.relief)
    cap = math.tan(_u(rng, p.max_slope))

    env = _envelope(canvas, layout, (start, goal), max(p.ramp, layout.edge_blend))
    f = _fbm(canvas, rng, lams, amps, env)
    f *= relief / max(float(np.ptp(f)), 1e-12)
    keep = _flat_mask(canvas, layout, (start, goal))
    h = f * keep
    steepest = float(_slope_tan(h, canvas.res, limits.slope_sigma).max())
    if steepest > cap:
        h *= cap / steepest
    h *= _range_factor(h, layout)
    done = _finish(h, layout, start, goal, heading, limits)
    if done is None:
        return None
    hm, pose = done
    return hm, pose, goal, _hilltops(hm.heights, canvas, p, lam0, keep), None


def _hilltops(h: np.ndarray, canvas: _Canvas, p: HillsParams, lam0: float, keep: np.ndarray) -> list[Hazard]:
    """The most prominent local maxima as "mound" hazards (size: the hill's reach above half its prominence)."""
    res = canvas.res
    reach = max(int(round(lam0 / 2 / res)), 2)
    prom = h - ndimage.minimum_filter(h, size=2 * reach + 1, mode="nearest")
    peak = h >= ndimage.maximum_filter(h, size=2 * int(round(0.25 / res)) + 1, mode="nearest")
    cells = _spread_maxima(prom, peak & (prom >= p.min_prominence) & (keep >= 0.5), res, p.hazards, 0.5)
    out = []
    for i, j in cells:
        si, sj = _window(h.shape, i, j, reach)
        # the hill: cells above half its prominence, connected to the top
        labels, _ = ndimage.label(h[si, sj] >= h[i, j] - prom[i, j] / 2)
        a, b = np.nonzero(labels == labels[i - si.start, j - sj.start])
        reach_m = float(np.hypot(a + si.start - i, b + sj.start - j).max()) * res
        size = float(np.clip(reach_m, 0.15, min(lam0 / 4, p.max_hazard_size)))
        out.append(Hazard("mound", float(canvas.x[i]), float(canvas.y[j]), size, float(prom[i, j])))
    return out


# ---------------------------------------------------------------------- side slopes
def _room(mid, phi: float, side: float, half_extent: float, layout: TestbedLayout, margin: float) -> float:
    """Least distance [m] from the axis (through ``mid`` along ``phi``, ± ``half_extent``) to the bed's inner margin,
    measured along ``side`` × the axis' left normal."""
    us = np.linspace(-half_extent, half_extent, 25)
    px = mid[0] + us * math.cos(phi)
    py = mid[1] + us * math.sin(phi)
    dx, dy = -side * math.sin(phi), side * math.cos(phi)
    room = np.full(us.shape, np.inf)
    for comp, pos, size in ((dx, px, layout.length), (dy, py, layout.width)):
        if comp > 1e-9:
            room = np.minimum(room, (size - margin - pos) / comp)
        elif comp < -1e-9:
            room = np.minimum(room, (margin - pos) / comp)
    return float(room.min())


def _variation_wavelength(rng: np.random.Generator, r: Range, height: float, a: float, tan_limit: float) -> float:
    """A period for the height variation whose own along-band slope stays below ``tan_limit``."""
    need = math.pi * abs(height) * (1.0 - a) / max(tan_limit, 1e-9)
    return max(_u(rng, r), need)


def _side_band(
    p: SideSlopeParams, rng: np.random.Generator, layout: TestbedLayout, kind: str, side: float, start, goal, heading
) -> _Band | None:
    """The band of one side-slope layout, sized to the room the bed leaves; None if there is too little."""
    tan_f = math.tan(_u(rng, p.cross_slope))
    tan_b = tan_f * _u(rng, p.back_ratio)
    c = p.rounding
    face = _u(rng, p.crossing_face_width if kind == "crossing" else p.face_width)
    meander = _u(rng, p.meander)
    margin = layout.border + layout.edge_blend + p.edge_clearance
    clear = layout.pad_radius + layout.pad_blend + 0.05
    mid = ((start[0] + goal[0]) / 2, (start[1] + goal[1]) / 2)
    half_line = math.hypot(goal[0] - start[0], goal[1] - start[1]) / 2
    meander_wavelength = _u(rng, p.meander_wavelength)
    meander_phase = rng.uniform(0, 2 * math.pi)
    if kind == "bank":
        phi = heading + rng.uniform(-p.angle, p.angle)
        toe = _u(rng, p.clearance)
        top = _u(rng, p.top_width)
        reach = half_line - math.sqrt(max(clear**2 - toe**2, 0.0))  # the band's ends stay off the pads
        avail = _room(mid, phi, side, reach, layout, margin) - toe
        # a narrow room takes from the wander and the bench before the rise
        meander = min(meander, 0.1 * max(avail, 0.0))
        top = min(top, max(0.1, 0.25 * (avail - 2 * meander)))
        room = avail - 2 * meander
        rise = min(
            tan_f * (face + c), p.max_rise, (room - 2 * c - top) / (1 / tan_f + 1 / tan_b), (reach - 0.3 - c) * tan_b
        )
        if rise < p.min_rise:
            return None
        front, back = rise / tan_f + c, rise / tan_b + c
        off = side * (toe + meander + front + top / 2)
        cx, cy = mid[0] - off * math.sin(phi), mid[1] + off * math.cos(phi)
        sign, a, height, tan_end = side, _u(rng, p.variation), rise, tan_b
    elif kind == "valley":
        phi = heading + rng.uniform(-p.angle, p.angle)
        top = _u(rng, p.floor_width)  # the trench's floor
        reach = half_line - clear
        avail = min(_room(mid, phi, s, reach, layout, margin) for s in (-1.0, 1.0))
        meander = min(meander, 0.1 * max(avail, 0.0))
        top = min(top, max(0.5, avail))  # a narrow bed narrows the floor before the walls
        room = avail - top / 2 - 2 * meander
        tan_end = min(tan_b, math.tan(p.valley_end_slope))  # the floor's ramps down from and up to the pads
        depth = min(tan_f * (face + c), p.max_depth, (room - c) * tan_b, (reach - 0.3 - c) * tan_end)
        if depth < p.min_rise:
            return None
        front, back = depth / tan_f + c, depth / tan_b + c
        cx, cy = mid
        sign, a, height = float(rng.choice([-1.0, 1.0])), _u(rng, p.variation), -depth
    elif kind == "crossing":
        phi = heading + math.pi / 2 + rng.uniform(-p.angle, p.angle)
        top = _u(rng, p.top_width)
        reach = (layout.width / 2 - margin - 0.1) / max(abs(math.sin(phi)), 0.5)
        tilt = reach * abs(math.cos(phi)) + meander
        span = (goal[0] - clear) - (start[0] + clear)
        rise = min(
            tan_f * (face + c),
            p.max_rise,
            (span - 2 * tilt - 2 * c - top) / (1 / tan_f + 1 / tan_b),
            (reach - 0.2 - c) * tan_f,
        )
        if rise < p.min_rise:
            return None
        front, back = rise / tan_f + c, rise / tan_b + c
        sign = float(rng.choice([-1.0, 1.0]))
        # the front lies along −sign × the left normal; its x component is sign · sin(phi)
        ahead = top / 2 + front + tilt
        behind = top / 2 + back + tilt
        lo_ext, hi_ext = (behind, ahead) if sign * math.sin(phi) > 0 else (ahead, behind)
        x_lo, x_hi = start[0] + clear + lo_ext, goal[0] - clear - hi_ext
        if x_lo > x_hi:
            return None
        cx, cy = rng.uniform(x_lo, x_hi), layout.width / 2
        a, height, tan_end = _u(rng, p.crossing_variation), rise, tan_f  # steep ends: the band spans the bed
    else:
        raise ConfigError(f"unknown side-slope layout {kind!r}; choose one of {SIDE_SLOPE_LAYOUTS}")
    taper = abs(height) / tan_end + c
    half_length = reach - taper
    if half_length < 0.1:
        return None
    return _Band(
        cx,
        cy,
        phi,
        half_length,
        taper,
        height,
        front,
        top,
        back,
        c,
        sign=sign,
        variation=a,
        variation_wavelength=_variation_wavelength(rng, p.variation_wavelength, height, a, 0.5 * tan_b),
        u_peak=rng.uniform(-half_length, half_length),
        meander=meander,
        meander_wavelength=meander_wavelength,
        meander_phase=meander_phase,
    )


def _draw_side_slope(
    p: SideSlopeParams, rng: np.random.Generator, layout: TestbedLayout, limits: TraversabilityLimits
) -> Drawn | None:
    canvas = _Canvas(layout)
    kind = str(rng.choice(list(p.layouts)))
    side = float(rng.choice([-1.0, 1.0]))
    if kind == "bank":  # start and goal away from the bank's side
        start, goal, heading = _ends(rng, layout, 0.1, 1.0, -side)
    elif kind == "valley":  # near the middle, so both walls fit
        start, goal, heading = _ends(rng, layout, -0.5, 0.5)
    else:
        start, goal, heading = _ends(rng, layout)
    band = _side_band(p, rng, layout, kind, side, start, goal, heading)
    if band is None:
        return None
    theta = math.atan(abs(band.height) / (band.front - band.rounding))  # the face's slope
    X, Y = _grid(canvas)
    rough = _roughness(
        canvas,
        rng,
        layout,
        (start, goal),
        p.roughness_wavelength,
        p.roughness_persistence,
        p.roughness_slope,
        limits.slope_sigma,
    )
    keep = _flat_mask(canvas, layout, (start, goal))
    h = (band.field(X, Y) + rough) * keep
    slope = _slope_tan(h, canvas.res, limits.slope_sigma)
    factor = math.tan(theta) / float(slope.max())  # the steepest footprint slope becomes θ exactly
    if factor > p.max_rescale:
        return None
    h *= factor
    slope *= factor
    done = _finish(h, layout, start, goal, heading, limits)
    if done is None:
        return None
    hm, pose = done
    # the steepest spots of the faces, for aimed drives (along a flank or head-on)
    cells = _spread_maxima(
        slope, (slope >= 0.85 * slope.max()) & (keep >= 0.5), canvas.res, p.hazards, p.hazard_spacing
    )
    size = max(band.front / 2, 0.2)
    reach = max(int(round((band.front + band.top / 2) / canvas.res)), 1)
    hazards = []
    for i, j in cells:
        win = hm.heights[_window(hm.shape, i, j, reach)]
        hazards.append(Hazard("mound", float(canvas.x[i]), float(canvas.y[j]), float(size), float(np.ptp(win))))
    return hm, pose, goal, hazards, None


# ---------------------------------------------------------------------- ridges and gullies
def _place_feature(
    p: RidgesParams,
    rng: np.random.Generator,
    layout: TestbedLayout,
    canvas: _Canvas,
    pads: np.ndarray,
    taken: np.ndarray,
    heading: float,
    gully: bool,
) -> tuple[_Band, np.ndarray] | None:
    """One ridge or gully placed clear of the floor band and the pads; None if no placement fits."""
    along = rng.random() < p.along_share
    phi = heading + (0.0 if along else math.pi / 2) + rng.uniform(-p.angle, p.angle)
    tan_s = math.tan(_u(rng, p.flank_slope))
    tan_g = tan_s * _u(rng, p.asymmetry)
    tan_t = math.sqrt(tan_s * tan_g)  # the end tapers
    lo, hi = p.gully_depth if gully else p.ridge_height
    size = float(np.clip(tan_s * _u(rng, p.flank_width), lo, hi))
    c = _u(rng, p.crest_rounding)
    top = _u(rng, p.gully_floor) if gully else 0.0
    meander = _u(rng, p.meander)
    a = _u(rng, p.variation)
    half_length = _u(rng, p.length) / 2
    cp, sp = abs(math.cos(phi)), abs(math.sin(phi))
    margin = layout.border + layout.edge_blend + 0.05
    half_x, half_y = layout.length / 2 - margin, layout.width / 2 - margin
    for _ in range(8):  # lower the feature (same slopes, narrower) until it fits the bed
        front, back, taper = size / tan_s + c, size / tan_g + c, size / tan_t + c
        across = max(front, back) + top / 2 + meander
        # along x: cp · (half_length + taper) + sp · across ≤ half_x; along y likewise
        room = min((h - s * across) / max(m, 1e-9) for h, s, m in ((half_x, sp, cp), (half_y, cp, sp))) - taper
        if room >= min(half_length, 0.3):
            half_length = min(half_length, room)
            break
        size *= 0.75
    else:
        return None
    ext_x = cp * (half_length + taper) + sp * across
    ext_y = sp * (half_length + taper) + cp * across
    if ext_x > half_x or ext_y > half_y:  # only by rounding
        return None
    band = _Band(
        0.0,
        0.0,
        phi,
        half_length,
        taper,
        -size if gully else size,
        front,
        top,
        back,
        c,
        sign=float(rng.choice([-1.0, 1.0])),
        variation=a,
        variation_wavelength=_variation_wavelength(rng, p.variation_wavelength, size, a, 0.5 * tan_g),
        u_peak=rng.uniform(-half_length, half_length),
        meander=meander,
        meander_wavelength=_u(rng, p.meander_wavelength),
        meander_phase=rng.uniform(0, 2 * math.pi),
        hip=False,  # rounded ends (the map's slope cap bounds the corners)
    )
    X, Y = _grid(canvas)
    for k in range(p.placements):
        x = rng.uniform(margin + ext_x, layout.length - margin - ext_x)
        y = rng.uniform(margin + ext_y, layout.width - margin - ext_y)
        placed = replace(band, x=x, y=y)
        f = placed.field(X, Y)
        here = np.abs(f) > 0.005
        if not np.any(here & pads) and (2 * k >= p.placements or not np.any(here & taken)):
            return placed, f
    return None


def _draw_ridges(
    p: RidgesParams, rng: np.random.Generator, layout: TestbedLayout, limits: TraversabilityLimits
) -> Drawn | None:
    canvas = _Canvas(layout)
    start, goal, heading = _ends(rng, layout)
    X, Y = _grid(canvas)
    clear = layout.pad_radius + layout.pad_blend + 0.05
    pads = np.zeros((canvas.nx, canvas.ny), dtype=bool)
    for px, py in (start, goal):
        pads |= np.hypot(X - px, Y - py) < clear
    relief = np.zeros((canvas.nx, canvas.ny))
    taken = np.zeros((canvas.nx, canvas.ny), dtype=bool)
    marks: list[tuple[str, float, float, float, float]] = []
    for gully, n in ((False, _count(rng, p.ridges)), (True, _count(rng, p.gullies))):
        for _ in range(n):
            placed = _place_feature(p, rng, layout, canvas, pads, taken, heading, gully)
            if placed is None:
                continue
            band, f = placed
            relief += f
            taken |= np.abs(f) > 0.005
            half = (band.front + band.top + band.back) / 2
            us = np.arange(-band.half_length, band.half_length + 1e-9, p.hazard_spacing)
            us = us + (band.half_length - us[-1]) / 2  # centred on the feature
            for u, share in zip(us, band.along(us)):
                if share >= 0.5 and abs(band.height) * share >= 0.04:
                    x, y = band.centre_line(float(u))
                    marks.append(("gap" if gully else "mound", x, y, half, band.height * float(share)))
    env = _envelope(canvas, layout, (start, goal), 0.5)
    lams = _octaves(_u(rng, p.base_wavelength), 2.0, 0.6)
    base = _fbm(canvas, rng, lams, [0.5**k for k in range(len(lams))], env)
    base *= _u(rng, p.base_relief) / max(float(np.ptp(base)), 1e-12)
    rough = _roughness(
        canvas,
        rng,
        layout,
        (start, goal),
        p.roughness_wavelength,
        p.roughness_persistence,
        p.roughness_slope,
        limits.slope_sigma,
    )
    keep = _flat_mask(canvas, layout, (start, goal))
    h = (relief + base + rough) * keep
    steepest = float(_slope_tan(h, canvas.res, limits.slope_sigma).max())
    factor = min(1.0, math.tan(p.max_slope) / steepest) if steepest > 0 else 1.0
    h *= factor
    r = _range_factor(h, layout)
    h *= r
    done = _finish(h, layout, start, goal, heading, limits)
    if done is None:
        return None
    hm, pose = done
    hazards = [
        Hazard(kind, float(x), float(y), float(size), float(height * factor * r))
        for kind, x, y, size, height in marks
        if keep[canvas.index(x, y)] >= 0.5
    ]
    return hm, pose, goal, hazards, None
