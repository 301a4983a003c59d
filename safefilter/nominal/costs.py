"""Cost terms of the goal-plus-stability planner (T-CBF paper, eqs. 6a, 7, 8).

Each term maps the K sampled command sequences ``U`` (K, T, 2) and their
predicted states ``states`` (K, T + 1, 6) to a weighted per-step cost (K, T);
the planner sums the terms of :data:`COST_TERMS` over the horizon. The paper's
terms are

    control    λ1 ‖u_t‖
    goal       λ2 C_goal(s_{t+1}),  C_goal = w_x |x − x_g| + w_y |y − y_g|      (eq. 7;
               default here: its weighted Euclidean form, see "The L1 trap")
    stability  λ3 C_stab(s_{t+1}),  C_stab = w_r |roll| + w_p |pitch|           (eq. 8)

Normalization
-------------
The three terms have different units (m/s and rad/s, m, rad), so their
weights only mean something against a scale. Here each term is divided by a
characteristic size that makes it dimensionless and ≈ 1 at its typical value:

* control:   ‖(v / v_ref, ω / ω_ref)‖ with (v_ref, ω_ref) the planner's upper
  command bound by default — 1 when cruising straight at top speed;
* goal:      C_goal / d_ref with d_ref = v_ref · T · dt by default, the distance
  one horizon covers at top speed — the goal distance in horizon lengths;
* stability: C_stab / θ_ref with θ_ref = 10° (the roll/pitch scale the public
  RobotiXX planner uses in its cost) — the tilt in units of 10°.

Why not λ1 ≫ λ2 ≫ λ3
--------------------
The paper states λ1 ≫ λ2 ≫ λ3 "to give more importance on minimizing the
control action". Taken literally this makes the robot stand still. Driving
straight at the goal at speed v for the whole horizon adds λ1 · T · v / v_ref
of control cost and removes λ2 · (v dt / d_ref) · (1 + 2 + … + T) =
λ2 · (T + 1)/2 · v / v_ref of goal cost (with d_ref = v_ref T dt). Both are
linear in v, so the planner either drives at full speed or not at all, and it
moves only if

    λ2 / λ1  >  2T / (T + 1)          (≈ 1.8 for T = 10, independent of v_ref and dt).

Any λ1 ≫ λ2 is below that break-even. Just above it is not enough either: a
command that heads at an angle φ away from the goal makes progress only at
rate cos φ, so the planner refuses to leave the straight line by more than
arccos(break-even · λ1/λ2) — 63° at λ2/λ1 = 4 — and on rocks, where every
path tilts, the stability term tips the balance towards standing still in
front of the first rock. The defaults are therefore

    λ1 : λ2 : λ3 = 1 : 16 : 1

i.e. the goal term 8.8 × above break-even (detours up to 84° off the goal
bearing still pay), λ2 ≫ λ3 as in the paper, and λ1 the smallest: the control
cost only removes pointless turning and speed. In these units a 10° tilt for
one step costs as much as one step of full-speed driving. Measured with the
kinodynamic model as the plant (9 generated testbeds, 3 each of low, medium and
high, eval seeds 10000–10002; planner seed 0): 8 of 9 goals reached, mean |roll|
0.046 rad (max 0.60); with λ2 = 8 only 5 of 9 (the rest stall in front of
rocks); with λ3 = 0.5 all 9 but mean |roll| 0.081 rad; with λ3 = 0 all 9 by
driving straight over everything, mean |roll| 0.136 rad, max 0.93 rad.

The L1 trap (why the default goal norm is L2)
---------------------------------------------
Eq. 7's |x − x_g| + |y − y_g| is minimized along the axes, which a
non-holonomic robot cannot exploit: once x ≈ x_g with the goal still to the
side, every forward arc first increases |x − x_g| about as much as it
decreases |y − y_g|, and the short horizon sees no way out — the planner
stops there for good. A lateral detour of angle φ also pays |sin φ| extra,
so L1 never accepts a detour steeper than 45°, and on testbeds it stalls in
front of hazards more often (6 of 9 goals reached against 8 of 9 for L2 in the
measurement above). The weighted Euclidean form √((w_x Δx)² + (w_y Δy)²) has
the same weights, is equal to eq. 7 along the axes and charges a lateral offset
δ only ≈ δ²/(2d) at distance d. ``CostWeights(goal_norm="l1")`` gives the
paper's exact form.

Terminal weight
---------------
``CostWeights.terminal`` adds ``terminal · λ2 · C_goal(s_T)/d_ref`` once at the end of
the horizon (default 0: the paper's sum over the horizon only).

Off-map penalty
---------------
The kinodynamic model clamps the terrain at its border, so a rollout that
leaves the map sees flat ground; ``CostWeights.off_map`` [per step] is charged
for each predicted state whose centre lies within ``off_map_margin`` [m] of the
map's edge or outside it (default 100 — far above every other term).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

from safefilter.errors import ConfigError

__all__ = [
    "CostWeights",
    "CostContext",
    "COST_TERMS",
    "GOAL_NORMS",
    "control_cost",
    "goal_cost",
    "stability_cost",
    "off_map_cost",
    "total_cost",
]


@dataclass(frozen=True)
class CostWeights:
    """Weights and scales of the planner's cost (see the module docstring).

    Attributes
    ----------
    control, goal, stability : float
        λ1, λ2, λ3 of eq. 6a, applied to the normalized terms [-].
    w_x, w_y : float
        Goal weights of eq. 7 [-] (multiplying |x − x_g| and |y − y_g| [m]).
    w_roll, w_pitch : float
        Stability weights of eq. 8 [-] (multiplying |roll| and |pitch| [rad]).
    terminal : float
        Extra multiple of the goal term at the last predicted state [-].
    off_map : float
        Cost per predicted state near or beyond the map edge [-].
    off_map_margin : float
        Distance from the map edge that already counts as off the map [m].
    control_scale : (float, float) or None
        (v_ref [m/s], ω_ref [rad/s]); ``None``: the planner's upper command bound.
    goal_scale : float or None
        d_ref [m]; ``None``: v_ref · T · dt.
    stability_scale : float
        θ_ref [rad] (default 10°).
    goal_norm : {"l1", "l2"}
        ``"l2"`` (default): √((w_x Δx)² + (w_y Δy)²); ``"l1"``: w_x|Δx| + w_y|Δy|,
        the paper's eq. 7 (see "The L1 trap" in the module docstring).
    """

    control: float = 1.0
    goal: float = 16.0
    stability: float = 1.0
    w_x: float = 1.0
    w_y: float = 1.0
    w_roll: float = 1.0
    w_pitch: float = 1.0
    terminal: float = 0.0
    off_map: float = 100.0
    off_map_margin: float = 0.3
    control_scale: tuple[float, float] | None = None
    goal_scale: float | None = None
    stability_scale: float = math.radians(10.0)
    goal_norm: str = "l2"

    def __post_init__(self) -> None:
        if self.goal_norm not in GOAL_NORMS:
            raise ConfigError(f"unknown goal_norm {self.goal_norm!r}; choose one of {sorted(GOAL_NORMS)}")
        for name in (
            "control",
            "goal",
            "stability",
            "w_x",
            "w_y",
            "w_roll",
            "w_pitch",
            "terminal",
            "off_map",
            "off_map_margin",
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"CostWeights.{name} must be a finite number >= 0, got {v!r}")
        if self.control_scale is not None:
            cs = tuple(float(c) for c in self.control_scale)
            if len(cs) != 2 or not all(math.isfinite(c) and c > 0 for c in cs):
                raise ConfigError(f"CostWeights.control_scale must be two positive numbers, got {self.control_scale!r}")
            object.__setattr__(self, "control_scale", cs)
        for name in ("goal_scale", "stability_scale"):
            v = getattr(self, name)
            if v is None and name == "goal_scale":
                continue
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ConfigError(f"CostWeights.{name} must be a positive number, got {v!r}")


@dataclass(frozen=True)
class CostContext:
    """Everything a cost term needs besides the rollout, resolved by the planner once per call.

    Attributes
    ----------
    goal : Tensor (2,)
        (x_g, y_g) [m], in the rollout's dtype.
    weights : CostWeights
    control_scale : Tensor (2,)
        (v_ref, ω_ref) actually used.
    goal_scale : float
        d_ref [m] actually used.
    extent : (x_min, x_max, y_min, y_max)
        The map's covered area [m].
    """

    goal: torch.Tensor
    weights: CostWeights
    control_scale: torch.Tensor
    goal_scale: float
    extent: tuple[float, float, float, float]


def _l1(dx: torch.Tensor, dy: torch.Tensor) -> torch.Tensor:
    return dx.abs() + dy.abs()


def _l2(dx: torch.Tensor, dy: torch.Tensor) -> torch.Tensor:
    return torch.sqrt(dx * dx + dy * dy)


GOAL_NORMS: dict[str, Callable[[torch.Tensor, torch.Tensor], torch.Tensor]] = {"l1": _l1, "l2": _l2}
"""Distance of the weighted offsets (w_x·Δx, w_y·Δy) used by the goal term: ``"l1"`` is eq. 7."""

CostTerm = Callable[[torch.Tensor, torch.Tensor, CostContext], torch.Tensor]


def control_cost(states: torch.Tensor, U: torch.Tensor, ctx: CostContext) -> torch.Tensor:
    """λ1 ‖(v/v_ref, ω/ω_ref)‖ per step, shape (K, T)."""
    return ctx.weights.control * torch.linalg.vector_norm(U / ctx.control_scale, dim=-1)


def goal_cost(states: torch.Tensor, U: torch.Tensor, ctx: CostContext) -> torch.Tensor:
    """λ2 ‖(w_x(x − x_g), w_y(y − y_g))‖/d_ref at the states after each command, shape (K, T).

    The norm is ``weights.goal_norm`` (:data:`GOAL_NORMS`; ``"l1"`` is eq. 7).

    The terminal weight is added to the last step.
    """
    w = ctx.weights
    d = states[:, 1:, :2] - ctx.goal
    c = GOAL_NORMS[w.goal_norm](w.w_x * d[..., 0], w.w_y * d[..., 1]) * (w.goal / ctx.goal_scale)
    if w.terminal:
        c = torch.cat([c[:, :-1], c[:, -1:] * (1.0 + w.terminal)], dim=1)
    return c


def stability_cost(states: torch.Tensor, U: torch.Tensor, ctx: CostContext) -> torch.Tensor:
    """λ3 (w_r|roll| + w_p|pitch|)/θ_ref at the states after each command, shape (K, T)."""
    w = ctx.weights
    s = states[:, 1:]
    return (w.w_roll * s[..., 3].abs() + w.w_pitch * s[..., 4].abs()) * (w.stability / w.stability_scale)


def off_map_cost(states: torch.Tensor, U: torch.Tensor, ctx: CostContext) -> torch.Tensor:
    """``off_map`` for each state after a command whose centre is within the margin of the edge, (K, T)."""
    w = ctx.weights
    x0, x1, y0, y1 = ctx.extent
    m = w.off_map_margin
    x, y = states[:, 1:, 0], states[:, 1:, 1]
    out = (x < x0 + m) | (x > x1 - m) | (y < y0 + m) | (y > y1 - m)
    return out.to(states.dtype) * w.off_map


COST_TERMS: dict[str, CostTerm] = {
    "control": control_cost,
    "goal": goal_cost,
    "stability": stability_cost,
    "off_map": off_map_cost,
}
"""Registry of the planner's cost terms (name → per-step weighted cost)."""


def total_cost(
    states: torch.Tensor, U: torch.Tensor, ctx: CostContext, terms: dict[str, CostTerm] | None = None
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Sum of the terms over the horizon.

    Parameters
    ----------
    states : Tensor (K, T + 1, 6)
    U : Tensor (K, T, 2)
    ctx : CostContext
    terms : dict, optional
        Defaults to :data:`COST_TERMS`.

    Returns
    -------
    total : Tensor (K,)
    parts : dict[str, Tensor (K,)]
        Each term summed over the horizon.
    """
    terms = COST_TERMS if terms is None else terms
    parts = {name: fn(states, U, ctx).sum(dim=1) for name, fn in terms.items()}
    total = torch.stack(list(parts.values()), dim=0).sum(dim=0)
    return total, parts
