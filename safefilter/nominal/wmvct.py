"""``WMVCTPlanner``: a WM-VCT-style tree search over steering angles at a slow constant speed.

The baseline the T-CBF paper calls WM-VCT (Datar et al., 2024): a planner that
searches a tree of motion primitives on a kinodynamic model and scores the
branches by how close they bring the robot to the goal and how much they tilt
it. Here the tree is searched exhaustively on
:class:`~safefilter.dynamics.KinodynamicModel`.

One call of :meth:`WMVCTPlanner.plan`
-------------------------------------
1. Within ``goal_tolerance`` (0.1 m) of the goal: the zero command, ``done=True``.
2. The tree: every node branches into ``n_steering`` (11) front-steering
   angles δ evenly spaced over [−δ_max, δ_max], δ_max = min(−steer_min,
   steer_max) of the robot (symmetric, so δ = 0 — straight ahead — is one of
   them), driven at the constant speed ``speed`` (0.4 m/s) for
   ``segment_time`` (0.5 s), i.e. the command (v, v·tan δ / L). The tree is
   ``depth`` (5) levels deep: 11⁵ = 161,051 leaves, all rolled out as batches
   level by level (one Python loop over depth × substeps). Each segment is
   integrated in ``substeps`` (1) model steps; every pose at a step's end is
   scored (with the defaults one pose every 0.2 m, 1 m of look-ahead).
3. Branch cost (lower is better), for the poses p_1 … p_N along the branch:

       goal_weight · min_k ‖(x_k, y_k) − goal‖                      [m]
     + tilt_weight · Σ_k (max(|roll_k| − θ, 0) + max(|pitch_k| − θ, 0))  [rad]
     + off_map · #(poses within off_map_margin of the map edge)

   with θ = ``tilt_threshold`` = 10° (the public RobotiXX planner's roll/pitch
   cost threshold): tilt below 10° is free, tilt above it costs
   ``tilt_weight`` (default 10) per radian of excess at each pose — 10° of excess
   at one pose weighs as much as 1.75 m of goal distance. The goal term is the
   closest approach along the branch, so a branch that passes through the goal
   is not charged for driving on past it. Ties (equal cost up to 1e-9) go to the
   branch whose first steering angle is smallest in magnitude.
4. The command is the first segment of the cheapest branch: (v, v·tan δ₀ / L).
   The search is repeated every call (receding horizon).

What it does not do (on purpose: it is a baseline)
--------------------------------------------------
No reversing and no speed choice (constant forward speed), no learned
traversability: the kinodynamic model has no slip, no immobilization and no
high-centring (see :mod:`safefilter.dynamics.kinodynamic`), so the tree only
sees tilt. Unknown (NaN) map cells are read as the lowest known height
(:class:`~safefilter.dynamics.HeightField`), i.e. as holes, so the tree avoids
unseen ground. A goal inside the full-lock turning circle is circled, not
reached.

Cost of a call: ≈ 1.8 × 10⁵ nodes × ``substeps`` model steps, ≈ 0.13 s on one
core with the defaults (measured: median planner time 129 ms per step in
``safefilter evaluate --planners wmvct``), about 10 × the MPPI planner; the
tree has n_steering^depth leaves.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import torch

from safefilter.dynamics.heightfield import HeightField
from safefilter.dynamics.kinodynamic import KinodynamicModel
from safefilter.errors import ConfigError
from safefilter.nominal.base import PlanInfo, as_goal, as_state, goal_distance, terrain_fields
from safefilter.terrain.heightmap import HeightMap
from safefilter.validation import check_int, check_positive

__all__ = ["WMVCTPlanner"]

_MAX_LEAVES = 5_000_000
"""Refuse trees with more leaves than this (memory: 6 floats per node and substep)."""


class WMVCTPlanner:
    """Exhaustive tree search over steering angles at a constant speed (see the module docstring).

    Parameters
    ----------
    model : KinodynamicModel, optional
        Prediction model (default ``KinodynamicModel()``, the V4W).
    n_steering : int
        Steering angles per node (≥ 2; 11 as in WM-VCT).
    depth : int
        Tree depth (≥ 1; 5 as in WM-VCT).
    speed : float
        Constant forward speed [m/s] (> 0).
    segment_time : float
        Duration of one tree edge [s].
    substeps : int
        Model steps per edge (each intermediate pose is scored).
    tilt_threshold : float
        θ [rad]: roll and pitch below it cost nothing (default 10°).
    tilt_weight : float
        Cost per radian of roll or pitch above θ, per scored pose [1/rad].
    goal_weight : float
        Cost per metre of the branch's closest approach to the goal [1/m].
    off_map : float
        Cost per scored pose within ``off_map_margin`` of the map edge.
    off_map_margin : float
        [m].
    goal_tolerance : float
        Stop within this distance of the goal [m].
    dtype : torch.dtype
        Rollout dtype (float32 default: the planner only ranks branches).
    """

    def __init__(
        self,
        model: KinodynamicModel | None = None,
        *,
        n_steering: int = 11,
        depth: int = 5,
        speed: float = 0.4,
        segment_time: float = 0.5,
        substeps: int = 1,
        tilt_threshold: float = math.radians(10.0),
        tilt_weight: float = 10.0,
        goal_weight: float = 1.0,
        off_map: float = 100.0,
        off_map_margin: float = 0.3,
        goal_tolerance: float = 0.1,
        dtype: torch.dtype = torch.float32,
    ) -> None:
        self.model = KinodynamicModel() if model is None else model
        if not isinstance(self.model, KinodynamicModel):
            raise ConfigError(f"model must be a KinodynamicModel, got {type(self.model).__name__}")
        self.n_steering = check_int(n_steering, "n_steering", 2)
        self.depth = check_int(depth, "depth", 1)
        self.substeps = check_int(substeps, "substeps", 1)
        if self.n_steering**self.depth > _MAX_LEAVES:
            raise ConfigError(
                f"a tree of {self.n_steering}^{self.depth} leaves is too large (at most {_MAX_LEAVES:,}); "
                "lower n_steering or depth"
            )
        self.speed = check_positive(speed, "speed")
        self.segment_time = check_positive(segment_time, "segment_time")
        self.tilt_threshold = _check_nonneg(tilt_threshold, "tilt_threshold")
        self.tilt_weight = _check_nonneg(tilt_weight, "tilt_weight")
        self.goal_weight = _check_nonneg(goal_weight, "goal_weight")
        self.off_map = _check_nonneg(off_map, "off_map")
        self.off_map_margin = _check_nonneg(off_map_margin, "off_map_margin")
        self.goal_tolerance = check_positive(goal_tolerance, "goal_tolerance")
        if not (isinstance(dtype, torch.dtype) and dtype.is_floating_point):
            raise ConfigError(f"dtype must be a floating torch dtype, got {dtype!r}")
        self.dtype = dtype
        robot = self.model.robot
        delta_max = min(-robot.steer_min, robot.steer_max)
        if not delta_max > 0:
            raise ConfigError("the robot's steering range must include both left and right turns")
        #: The steering angles of every node [rad], ascending; the middle one is 0 when n_steering is odd.
        self.steering = np.linspace(-delta_max, delta_max, self.n_steering)
        #: The yaw rate of each steering angle at ``speed`` [rad/s].
        self.yaw_rates = self.speed * np.tan(self.steering) / robot.wheelbase
        self._commands = torch.tensor(
            np.column_stack([np.full(self.n_steering, self.speed), self.yaw_rates]), dtype=dtype
        )
        # tie-break order: smallest |δ| first
        self._preference = np.argsort(np.abs(self.steering), kind="stable")
        self._fields = terrain_fields(dtype)
        self.last_info: PlanInfo | None = None

    # ------------------------------------------------------------------ public API
    @property
    def n_leaves(self) -> int:
        """Branches scored per call (n_steering^depth)."""
        return self.n_steering**self.depth

    def reset(self, *, seed: int | None = None) -> None:
        """Forget the last diagnostics; the search is deterministic, so ``seed`` only satisfies the interface."""
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))):
            raise ConfigError(f"seed must be an integer, got {seed!r}")
        self.last_info = None

    def act(self, state: Any, terrain: HeightField | HeightMap, goal: Any, *, obs: Any = None) -> np.ndarray:
        """Command (v [m/s], ω [rad/s]), float64 (2,); diagnostics go to :attr:`last_info`. ``obs`` is ignored."""
        return self.plan(state, terrain, goal).command

    def branch_costs(self, state: Any, terrain: HeightField | HeightMap, goal: Any) -> tuple[np.ndarray, np.ndarray]:
        """Cost of every branch and the predicted poses of every node.

        Returns
        -------
        cost : ndarray (n_steering,) * depth
            ``cost[i0, i1, …]`` is the branch taking steering ``steering[i0]`` first, then ``steering[i1]`` …
        leaves : ndarray (n_steering^depth, 6)
            Predicted state at the end of each branch (same order as ``cost.ravel()``).
        """
        s, g = as_state(state), as_goal(goal)
        cost, leaves, _ = self._search(s, self._fields(terrain), g)
        return cost.reshape((self.n_steering,) * self.depth), leaves.to(torch.float64).numpy()

    def plan(self, state: Any, terrain: HeightField | HeightMap, goal: Any) -> PlanInfo:
        """One planning step (see the module docstring); also stored in :attr:`last_info`."""
        t0 = time.perf_counter()
        s, g = as_state(state), as_goal(goal)
        hf = self._fields(terrain)
        dist = goal_distance(s, g)
        if dist <= self.goal_tolerance:
            info = PlanInfo(command=np.zeros(2), done=True, distance=dist, time_s=time.perf_counter() - t0)
            self.last_info = info
            return info
        t_roll = time.perf_counter()
        cost, leaves, parts = self._search(s, hf, g)
        rollout_time = time.perf_counter() - t_roll
        best = self._argmin(cost)
        path = self._branch(best)
        plan = self._commands[torch.as_tensor(path)].to(torch.float64).numpy()
        command = plan[0].copy()
        states = self._branch_states(s, hf, path)
        info = PlanInfo(
            command=command,
            done=False,
            distance=dist,
            time_s=time.perf_counter() - t0,
            plan=plan,
            best_states=states,
            mean_states=states,
            best_cost=float(cost[best]),
            mean_cost=float(cost.mean()),
            cost_terms={name: float(p[best]) for name, p in parts.items()},
            rollout_time_s=rollout_time,
            n_samples=self.n_leaves,
        )
        self.last_info = info
        return info

    # ------------------------------------------------------------------ internals
    def _search(
        self, s: np.ndarray, hf: HeightField, g: np.ndarray
    ) -> tuple[np.ndarray, torch.Tensor, dict[str, np.ndarray]]:
        """Costs (n_leaves,) float64, leaf states (n_leaves, 6) and the cost split by term."""
        n = self.n_steering
        dt = self.segment_time / self.substeps
        goal = torch.as_tensor(g, dtype=self.dtype)
        x0, x1, y0, y1 = hf.extent
        m = self.off_map_margin
        states = torch.as_tensor(s, dtype=self.dtype).unsqueeze(0)  # (1, 6)
        closest = torch.full((1,), math.inf, dtype=self.dtype)
        tilt = torch.zeros(1, dtype=self.dtype)
        off = torch.zeros(1, dtype=self.dtype)
        with torch.no_grad():
            for _ in range(self.depth):
                B = states.shape[0]
                states = states.repeat_interleave(n, dim=0)  # children of node b: rows b*n … b*n + n − 1
                u = self._commands.repeat(B, 1)
                closest = closest.repeat_interleave(n)
                tilt = tilt.repeat_interleave(n)
                off = off.repeat_interleave(n)
                for _ in range(self.substeps):
                    states = self.model._step(states, u, hf, dt)
                    d = torch.linalg.vector_norm(states[:, :2] - goal, dim=-1)
                    closest = torch.minimum(closest, d)
                    excess = (states[:, 3].abs() - self.tilt_threshold).clamp(min=0.0) + (
                        states[:, 4].abs() - self.tilt_threshold
                    ).clamp(min=0.0)
                    tilt = tilt + excess
                    x, y = states[:, 0], states[:, 1]
                    off = off + ((x < x0 + m) | (x > x1 - m) | (y < y0 + m) | (y > y1 - m)).to(self.dtype)
        parts = {
            "goal": self.goal_weight * closest.to(torch.float64).numpy(),
            "tilt": self.tilt_weight * tilt.to(torch.float64).numpy(),
            "off_map": self.off_map * off.to(torch.float64).numpy(),
        }
        cost = parts["goal"] + parts["tilt"] + parts["off_map"]
        cost = np.where(np.isfinite(cost), cost, np.inf)
        return cost, states, parts

    def _argmin(self, cost: np.ndarray) -> int:
        """Index of the cheapest leaf; near-ties go to the smallest |first steering angle|."""
        lo = float(cost.min())
        if not math.isfinite(lo):
            # every branch non-finite (cannot happen with finite terrain): go straight-most
            return int(self._preference[0]) * self.n_steering ** (self.depth - 1)
        per_first = cost.reshape(self.n_steering, -1)
        first_min = per_first.min(axis=1)
        for i in self._preference:
            if first_min[i] <= lo + 1e-9:
                return int(i) * per_first.shape[1] + int(np.argmin(per_first[i]))
        raise AssertionError("unreachable: the minimum belongs to some first angle")

    def _branch(self, leaf: int) -> list[int]:
        """Steering indices (depth,) from the root to ``leaf``."""
        idx = []
        for _ in range(self.depth):
            leaf, r = divmod(leaf, self.n_steering)
            idx.append(r)
        return idx[::-1]

    def _branch_states(self, s: np.ndarray, hf: HeightField, path: list[int]) -> np.ndarray:
        """States (depth + 1, 6) at the node ends of one branch, float64."""
        out = [s.copy()]
        st = torch.as_tensor(s, dtype=self.dtype)
        dt = self.segment_time / self.substeps
        with torch.no_grad():
            for i in path:
                for _ in range(self.substeps):
                    st = self.model._step(st, self._commands[i], hf, dt)
                out.append(st.to(torch.float64).numpy().copy())
        return np.stack(out)


def _check_nonneg(value: Any, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a number >= 0, got {value!r}") from None
    if isinstance(value, bool) or not (math.isfinite(v) and v >= 0):
        raise ConfigError(f"{name} must be a finite number >= 0, got {value!r}")
    return v
