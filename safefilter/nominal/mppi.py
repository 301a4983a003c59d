"""``GoalStabilityMPC``: the T-CBF paper's planner as sampling MPC (MPPI) on the kinodynamic model.

One call of :meth:`GoalStabilityMPC.plan`
-----------------------------------------
1. If the robot is within ``goal_tolerance`` (0.1 m, as in the paper) of the
   goal: return the zero command, ``done=True``, and clear the plan.
2. Warm start: the nominal sequence is the previous plan shifted by one step
   (its last command repeated); zeros at the start of an episode.
3. Sample K sequences ``U_k = clip(nominal + ε_k, u_min, u_max)`` from the
   planner's own ``torch.Generator``; ε has standard deviation σ on each step
   and is AR(1)-correlated in time, ε_t = β ε_{t−1} + √(1 − β²) σ n_t
   (β = ``noise_correlation``, default 0.6; β = 0 gives the classic i.i.d.
   noise). Correlated noise samples arcs — a turn held for several steps —
   instead of jitter that averages out (flat ground, 10 goals 0.6–2.7 m away
   in all directions × 3 seeds: 20 of 30 reached with β = 0.6, 18 with β = 0;
   the 10 never reached lie beside or behind the robot, see Limits).
   Two rows are not random: row 0 is the nominal itself
   and row 1 the brake sequence (all zeros), so the previous plan and stopping
   are always candidates (both count in K).
4. Roll all K out through :func:`safefilter.dynamics.rollout` (no grad) —
   the analytic model, or a learned one (see "Prediction model") — and
   score them with :func:`safefilter.nominal.costs.total_cost`
   (λ1‖u‖ + λ2 C_goal + λ3 C_stab + off-map penalty, summed over the horizon).
5. Barrier (optional; eq. 6c of the paper): each sample's *first* command is
   checked at the current observation, margin = h_next(obs, U_k,0) − (1 − γ) h_now(obs)
   — every sample, or with ``barrier_samples`` only the lowest-cost ones plus rows 0
   and 1 (the others are not checked and get no weight). ``barrier_mode="reject"``
   gives samples with margin < 0 (or a non-finite margin) infinite cost; ``"penalty"``
   adds ``barrier_penalty · (1 + violation)`` instead (soft: the answer may violate).
   ``PlanInfo.n_checked`` counts the checked samples, ``n_rejected`` the checked ones
   rejected.
6. MPPI update over the samples with finite cost:
   w_k ∝ exp(−(S_k − S_min) / λ), plan = Σ w_k U_k, with the temperature
   λ = 0.1 (the public RobotiXX value) in the units of the normalized costs
   of :mod:`safefilter.nominal.costs` (one step of full-speed driving costs
   λ1 = 1). (Normalizing the costs by their range instead was tried and
   rejected: a few far-off samples stretch the range, the weights flatten and
   the plan decays to zero near the goal.) The command is the plan's first
   row; averaging clipped samples keeps it in the box.
7. Reject mode: the weighted mean of accepted first commands need not satisfy
   a non-convex barrier, so the returned command is checked again; if it
   fails, the lowest-cost accepted sample replaces the plan
   (``fallback="best_sample"``). If no sample was accepted (every checked
   sample rejected: ``PlanInfo.all_rejected``), ``on_all_rejected`` decides:
   ``"safest"`` (default) takes the sample with the largest margin — the brake
   row is one of them, so braking wins when it is the safest — and ``"brake"``
   returns the zero command. Then
   ``barrier_margin`` < 0 in the info says the condition could not be met.

What the barrier sees
---------------------
Only the first command of each sequence is checked, at the current
observation: a barrier is a function of the observation *now* and the next
command, and an arbitrary barrier (e.g. T-CBF on an elevation patch) cannot be
evaluated at a predicted future pose without a new observation there. The
later commands of a sequence are therefore unconstrained (they are re-planned
and re-checked every step, as in the paper's receding horizon). The
observation is ``obs`` when :meth:`plan` gets one, else ``barrier_obs(state,
heightfield)`` when the constructor got that callable, else the state (6,)
float64 array.

Limits
------
A 10-step horizon (1 m at cruise speed) on a robot that cannot turn in
place: goals more than ≈ 60° off the heading within ≈ 2 m, behind the robot,
or inside its turning circle (radius ≈ 0.7 m) are usually not reached — the
planner stops where every 1-s manoeuvre first increases the goal cost (a
local minimum of the horizon cost; reversing out would need a cost-to-go).
The testbeds start the robot facing the goal. In front of a hazard that no
sampled 1-s manoeuvre avoids, the stability cost can make standing still the
cheapest plan (1 of 9 generated testbeds with the default weights).
:class:`~safefilter.nominal.GoToGoalController` handles those geometric cases
with explicit rules.

Prediction model
----------------
``model`` is the analytic :class:`~safefilter.dynamics.KinodynamicModel`
(default) or any model with its batched ``step(state, u, terrain, dt)``
interface — the learned
:class:`~safefilter.dynamics.LearnedKinodynamicModel` (the benchmark's
``tal`` planner, TAL's role in the paper). The rollout then calls
``model.step`` once per horizon step for all K samples (the first with the one
start state, so a learned model reads one terrain patch there). A learned
model predicts one control period: its ``config.dt`` must equal the planner's
``dt`` (:class:`~safefilter.errors.ConfigError` naming both otherwise). It is
much slower per sample than the analytic model (a terrain patch and a CNN
pass per sample and step), so a learned planner runs far fewer samples
and steps (see :mod:`safefilter.eval.planners`), and ``predict_plan=False``
skips the extra rollout of the returned plan (``PlanInfo.mean_states`` None).

Command bounds
--------------
Default box v ∈ [−0.8, 1.0] m/s, ω ∈ [−1.5, 1.5] rad/s: the V4W reverses at up
to 0.8 m/s and drives up to 2.1 m/s, but 1.0 m/s is our cruise limit for
rock crawling (the kinodynamic model has no inertia, slip or wheel lift, so
fast plans on rocks are the least trustworthy ones); |ω| ≤ 1.5 rad/s covers the steering limit at 1 m/s (tan(0.43)/0.312 ·
1 m/s = 1.47 rad/s). The kinodynamic model additionally limits ω to what the
steering reaches at the commanded v (no turning in place).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from safefilter.barriers.base import check_gamma
from safefilter.barriers.checked import checked_h_now
from safefilter.dynamics.heightfield import HeightField
from safefilter.dynamics.kinodynamic import KinodynamicModel
from safefilter.dynamics.rollout import StepModel, check_model_period, rollout
from safefilter.errors import BarrierError, ConfigError
from safefilter.nominal.base import PlanInfo, as_goal, as_state, goal_distance, terrain_fields
from safefilter.nominal.costs import COST_TERMS, CostContext, CostTerm, CostWeights, total_cost
from safefilter.terrain.heightmap import HeightMap
from safefilter.validation import check_int, check_positive

__all__ = ["GoalStabilityMPC", "BARRIER_MODES", "ALL_REJECTED_POLICIES"]

BARRIER_MODES = ("reject", "penalty")
"""How a sample whose first command violates the barrier is treated."""

ALL_REJECTED_POLICIES = ("safest", "brake")
"""What the planner returns when the barrier rejects every checked sample (also the
:attr:`PlanInfo.fallback` it reports then: :data:`~safefilter.nominal.base.ALL_REJECTED_FALLBACKS`)."""


class GoalStabilityMPC:
    """Sampling MPC (MPPI) towards a goal with the paper's control, goal and stability costs.

    Parameters
    ----------
    model : KinodynamicModel or StepModel, optional
        Prediction model (default ``KinodynamicModel()``, the V4W), or any model with the
        batched ``step(state, u, terrain, dt)`` interface, e.g. a
        :class:`~safefilter.dynamics.LearnedKinodynamicModel` (its ``config.dt`` must equal
        ``dt``; see "Prediction model").
    horizon : int
        T, steps per sequence (paper: 10).
    dt : float
        Step length [s] (0.1 s: the env's 10 Hz).
    samples : int
        K, sequences per call (≥ 3; rows 0 and 1 are the nominal and the brake sequence).
    noise_sigma : (float, float)
        Standard deviation of the sampling noise on (v [m/s], ω [rad/s]).
    temperature : float
        λ of the MPPI weights, in cost units [-].
    noise_correlation : float
        β ∈ [0, 1) of the AR(1) sampling noise (0: i.i.d. per step).
    u_min, u_max : (float, float)
        Command box (v [m/s], ω [rad/s]); see the module docstring.
    weights : CostWeights, optional
        Cost weights and scales (default ``CostWeights()``).
    goal_tolerance : float
        Distance [m] below which the robot stops and reports done (paper: 0.1 m).
    barrier : object, optional
        Anything with ``h_now(obs)``, ``h_next(obs, u: Tensor (..., 2)) -> Tensor (...)``,
        ``gamma`` and a ``name`` (errors name the barrier); a
        :class:`safefilter.barriers.Barrier`'s ``evaluate_next`` is used when present.
        ``h_now`` goes through :func:`~safefilter.barriers.checked.checked_h_now`.
    barrier_mode : {"reject", "penalty"}
    barrier_penalty : float
        Cost added to a violating sample in ``"penalty"`` mode, per unit of violation plus one.
    on_all_rejected : {"safest", "brake"}
    barrier_obs : callable ``(state ndarray (6,), HeightField) -> obs``, optional
        Builds the barrier's observation when :meth:`plan` gets no ``obs``.
    barrier_samples : int, optional
        Evaluate the barrier only on this many samples: the lowest-cost ones, plus
        the warm start (row 0) and the brake sequence (row 1); every other sample
        gets no weight (unchecked: not counted in ``PlanInfo.n_checked`` nor
        ``n_rejected``). ``None`` (default) evaluates all ``samples`` — the exact
        form. A learned barrier costs a network pass per sample (T-CBF: ≈ 1.5 ms
        per command on one core), so 800 samples would take over a second a step;
        the best few dozen by cost are where the weighted average lands anyway.
    cost_terms : dict, optional
        Name → cost term (default :data:`safefilter.nominal.costs.COST_TERMS`).
    dtype : torch.dtype
        Rollout dtype (float32 default: the planner only ranks samples).
    predict_plan : bool
        Roll the returned plan out once more for ``PlanInfo.mean_states`` (default True;
        False leaves it None — one learned-model step costs ≈ 2.5 ms even for one sample).
    seed : int, optional
        Seed of the sampling generator; ``None`` draws one from the OS.
    """

    def __init__(
        self,
        model: KinodynamicModel | StepModel | None = None,
        *,
        horizon: int = 10,
        dt: float = 0.1,
        samples: int = 800,
        noise_sigma: tuple[float, float] = (0.2, 0.5),
        temperature: float = 0.1,
        noise_correlation: float = 0.6,
        u_min: tuple[float, float] = (-0.8, -1.5),
        u_max: tuple[float, float] = (1.0, 1.5),
        weights: CostWeights | None = None,
        goal_tolerance: float = 0.1,
        barrier: Any = None,
        barrier_mode: str = "reject",
        barrier_penalty: float = 1e3,
        on_all_rejected: str = "safest",
        barrier_obs: Callable[[np.ndarray, HeightField], Any] | None = None,
        barrier_samples: int | None = None,
        cost_terms: dict[str, CostTerm] | None = None,
        dtype: torch.dtype = torch.float32,
        predict_plan: bool = True,
        seed: int | None = None,
    ) -> None:
        self.model: KinodynamicModel | StepModel = KinodynamicModel() if model is None else model
        if not isinstance(self.model, KinodynamicModel) and not callable(getattr(self.model, "step", None)):
            raise ConfigError(
                "model must be a KinodynamicModel or have a batched step(state, u, terrain, dt) "
                f"(e.g. a LearnedKinodynamicModel), got {type(self.model).__name__}"
            )
        self.horizon = check_int(horizon, "horizon", 1)
        self.samples = check_int(samples, "samples", 3)
        self.dt = check_positive(dt, "dt")
        check_model_period(self.model, self.dt, "the planner")
        if not isinstance(predict_plan, bool):
            raise ConfigError(f"predict_plan must be a bool, got {predict_plan!r}")
        self.predict_plan = predict_plan
        self.temperature = check_positive(temperature, "temperature")
        self.goal_tolerance = check_positive(goal_tolerance, "goal_tolerance")
        self.barrier_penalty = check_positive(barrier_penalty, "barrier_penalty")
        try:
            self.noise_correlation = float(noise_correlation)
        except (TypeError, ValueError):
            raise ConfigError(f"noise_correlation must be a number in [0, 1), got {noise_correlation!r}") from None
        if not 0.0 <= self.noise_correlation < 1.0:
            raise ConfigError(f"noise_correlation must lie in [0, 1), got {noise_correlation!r}")
        sigma = _pair(noise_sigma, "noise_sigma")
        if not all(s >= 0 for s in sigma):
            raise ConfigError(f"noise_sigma must be >= 0, got {noise_sigma!r}")
        self.u_min, self.u_max = _pair(u_min, "u_min"), _pair(u_max, "u_max")
        if not all(lo <= hi for lo, hi in zip(self.u_min, self.u_max)):
            raise ConfigError(f"u_min must not exceed u_max, got {self.u_min} and {self.u_max}")
        if not all(lo <= 0.0 <= hi for lo, hi in zip(self.u_min, self.u_max)):
            raise ConfigError(f"the command box must contain the zero (stop) command, got {self.u_min}..{self.u_max}")
        self.weights = CostWeights() if weights is None else weights
        if not isinstance(self.weights, CostWeights):
            raise ConfigError(f"weights must be a CostWeights, got {type(self.weights).__name__}")
        if barrier_mode not in BARRIER_MODES:
            raise ConfigError(f"unknown barrier_mode {barrier_mode!r}; choose one of {BARRIER_MODES}")
        if on_all_rejected not in ALL_REJECTED_POLICIES:
            raise ConfigError(f"unknown on_all_rejected {on_all_rejected!r}; choose one of {ALL_REJECTED_POLICIES}")
        if barrier is not None:
            for attr in ("h_now", "h_next"):
                if not callable(getattr(barrier, attr, None)):
                    raise ConfigError(f"barrier must have a callable {attr}(), got {type(barrier).__name__}")
            self._gamma = check_gamma(getattr(barrier, "gamma", None), getattr(barrier, "name", "barrier"))
        if barrier_obs is not None and not callable(barrier_obs):
            raise ConfigError("barrier_obs must be callable (state, heightfield) -> obs")
        if not (isinstance(dtype, torch.dtype) and dtype.is_floating_point):
            raise ConfigError(f"dtype must be a floating torch dtype, got {dtype!r}")
        self.barrier = barrier
        self.barrier_samples = None if barrier_samples is None else check_int(barrier_samples, "barrier_samples", 1)
        self.barrier_mode = barrier_mode
        self.on_all_rejected = on_all_rejected
        self.barrier_obs = barrier_obs
        self.cost_terms = dict(COST_TERMS if cost_terms is None else cost_terms)
        self.dtype = dtype

        self._sigma = torch.tensor(sigma, dtype=dtype)
        self._lo = torch.tensor(self.u_min, dtype=dtype)
        self._hi = torch.tensor(self.u_max, dtype=dtype)
        scale: tuple[float, ...] | None = self.weights.control_scale
        if scale is None:
            scale = tuple(max(abs(lo), abs(hi)) if hi == 0 else hi for lo, hi in zip(self.u_min, self.u_max))
            scale = tuple(s if s > 0 else 1.0 for s in scale)
        self._control_scale = torch.tensor(scale, dtype=dtype)
        gs = self.weights.goal_scale
        self._goal_scale = float(gs) if gs is not None else float(scale[0]) * self.horizon * self.dt
        self._fields = terrain_fields(dtype)
        self._generator = torch.Generator()
        self._plan = torch.zeros(self.horizon, 2, dtype=dtype)
        self.last_info: PlanInfo | None = None
        self.reset(seed=seed if seed is not None else int(np.random.default_rng().integers(2**62)))

    # ------------------------------------------------------------------ public API
    def reset(self, *, seed: int | None = None) -> None:
        """Clear the warm start (next plan starts from zeros); reseed the sampler if ``seed`` is given."""
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
                raise ConfigError(f"seed must be an integer, got {seed!r}")
            self._generator.manual_seed(int(seed))
        self._plan = torch.zeros(self.horizon, 2, dtype=self.dtype)
        self.last_info = None

    @property
    def next_nominal(self) -> np.ndarray:
        """The sequence (T, 2) the next call will sample around: the current plan shifted by one step."""
        return self._shifted().numpy().astype(np.float64)

    def act(self, state: Any, terrain: HeightField | HeightMap, goal: Any, *, obs: Any = None) -> np.ndarray:
        """Command (v [m/s], ω [rad/s]), float64 (2,); the diagnostics go to :attr:`last_info`."""
        return self.plan(state, terrain, goal, obs=obs).command

    def plan(self, state: Any, terrain: HeightField | HeightMap, goal: Any, *, obs: Any = None) -> PlanInfo:
        """One planning step (see the module docstring).

        Parameters
        ----------
        state : array_like (6,)
            (x, y, z, roll, pitch, yaw) [m, rad].
        terrain : HeightField or HeightMap
        goal : array_like (2,)
            (x_g, y_g) [m].
        obs : optional
            The barrier's observation (see "What the barrier sees").

        Returns
        -------
        PlanInfo
            Also stored in :attr:`last_info`.
        """
        t_start = time.perf_counter()
        s = as_state(state)
        g = as_goal(goal)
        hf = self._fields(terrain)
        dist = goal_distance(s, g)
        if dist <= self.goal_tolerance:
            self._plan.zero_()
            info = PlanInfo(command=np.zeros(2), done=True, distance=dist, time_s=time.perf_counter() - t_start)
            self.last_info = info
            return info

        nominal = self._shifted()
        K, T = self.samples, self.horizon
        noise = self._noise(K, T)
        noise[0] = 0.0
        U = torch.maximum(torch.minimum(nominal + noise, self._hi), self._lo)
        U[1] = 0.0  # the brake sequence (the box contains zero)

        s0 = torch.as_tensor(s, dtype=self.dtype)
        t_roll = time.perf_counter()
        states = rollout(self.model, s0, U, hf, self.dt, grad=False)
        rollout_time = time.perf_counter() - t_roll
        ctx = CostContext(
            goal=torch.as_tensor(g, dtype=self.dtype),
            weights=self.weights,
            control_scale=self._control_scale,
            goal_scale=self._goal_scale,
            extent=hf.extent,
        )
        with torch.no_grad():
            cost, parts = total_cost(states, U, ctx, self.cost_terms)
        cost = cost.to(torch.float64)

        margins = None
        h_now = 0.0
        n_checked = n_rejected = 0
        if self.barrier is not None:
            if obs is None:
                obs = self.barrier_obs(s, hf) if self.barrier_obs is not None else s.copy()
            h_now = checked_h_now(self.barrier, obs)
            first = U[:, 0].to(torch.float64).numpy()
            if self.barrier_samples is None or self.barrier_samples + 2 >= K:
                margins = self._h_next(obs, first) - (1.0 - self._gamma) * h_now
                checked = np.ones(K, dtype=bool)
            else:  # only the best samples by cost (and rows 0, 1) are checked; the rest get no weight
                order = torch.argsort(cost)[: self.barrier_samples].numpy()
                idx = np.unique(np.concatenate([order, [0, 1]]))
                margins = np.full(K, -np.inf)
                margins[idx] = self._h_next(obs, first[idx]) - (1.0 - self._gamma) * h_now
                checked = np.zeros(K, dtype=bool)
                checked[idx] = True
            violation = ~(margins >= 0.0)  # NaN counts as a violation; so does an unchecked sample
            n_checked = int(checked.sum())
            if self.barrier_mode == "reject":
                cost = torch.where(torch.from_numpy(violation), math.inf, cost)
                n_rejected = int(violation[checked].sum())
            else:
                excess = np.where(np.isfinite(margins), np.maximum(-margins, 0.0), 0.0)
                cost = cost + torch.from_numpy(violation * self.barrier_penalty * (1.0 + excess))
        accepted = torch.isfinite(cost)

        fallback = None
        margin = None
        if not bool(accepted.any()):
            new_plan, best, fallback = self._all_rejected(U, margins)
            mean_cost = None
        else:
            S = cost[accepted]
            w = torch.softmax(-(S - S.min()) / self.temperature, dim=0).to(self.dtype)
            new_plan = (w[:, None, None] * U[accepted]).sum(dim=0)
            new_plan = torch.maximum(torch.minimum(new_plan, self._hi), self._lo)
            best = int(torch.argmin(cost))
            mean_cost = float(S.mean())
            if margins is not None and self.barrier_mode == "reject":
                margin = self._margin(obs, new_plan[0], h_now)
                if not margin >= 0.0:
                    new_plan, fallback, margin = U[best].clone(), "best_sample", float(margins[best])
        if margins is not None and margin is None:
            margin = self._margin(obs, new_plan[0], h_now)

        self._plan = new_plan
        command = new_plan[0].to(torch.float64).numpy().copy()
        mean_states = None
        if self.predict_plan:
            mean_states = rollout(self.model, s0, new_plan.unsqueeze(0), hf, self.dt, grad=False)[0]
        info = PlanInfo(
            command=command,
            done=False,
            distance=dist,
            time_s=time.perf_counter() - t_start,
            plan=new_plan.to(torch.float64).numpy().copy(),
            nominal=nominal.to(torch.float64).numpy().copy(),
            best_states=states[best].to(torch.float64).numpy().copy(),
            mean_states=None if mean_states is None else mean_states.to(torch.float64).numpy().copy(),
            best_cost=float(cost[best]) if math.isfinite(float(cost[best])) else None,
            mean_cost=mean_cost,
            cost_terms={name: float(p[best]) for name, p in parts.items()},
            rollout_time_s=rollout_time,
            n_samples=K,
            n_checked=n_checked,
            n_rejected=n_rejected,
            barrier_margin=margin,
            fallback=fallback,
        )
        self.last_info = info
        return info

    # ------------------------------------------------------------------ internals
    def _noise(self, K: int, T: int) -> torch.Tensor:
        """(K, T, 2) sampling noise: AR(1) in time with correlation β, marginal std σ per step."""
        n = torch.randn(K, T, 2, generator=self._generator, dtype=self.dtype)
        beta = self.noise_correlation
        if beta > 0.0:
            c = math.sqrt(1.0 - beta * beta)
            for t in range(1, T):
                n[:, t] = beta * n[:, t - 1] + c * n[:, t]
        return n * self._sigma

    def _shifted(self) -> torch.Tensor:
        p = self._plan
        return torch.cat([p[1:], p[-1:]], dim=0)

    def _all_rejected(self, U: torch.Tensor, margins: np.ndarray | None) -> tuple[torch.Tensor, int, str]:
        """Plan, index of the reported sample, and fallback name when the barrier rejected every checked sample."""
        assert margins is not None
        if self.on_all_rejected == "brake":
            return torch.zeros_like(U[1]), 1, "brake"
        m = np.where(np.isfinite(margins), margins, -np.inf)
        best = int(np.argmax(m))
        return U[best].clone(), best, "safest"

    def _margin(self, obs: Any, u0: torch.Tensor, h_now: float) -> float:
        """h_next(obs, u0) − (1 − γ) h_now for one command (2,)."""
        u = u0.to(torch.float64).numpy().reshape(1, 2)
        return float(self._h_next(obs, u)[0] - (1.0 - self._gamma) * h_now)

    def _barrier_name(self) -> str:
        return str(getattr(self.barrier, "name", type(self.barrier).__name__))

    def _h_next(self, obs: Any, U0: np.ndarray) -> np.ndarray:
        """h_next at the commands U0 (B, 2) as float64 (B,); non-finite values stay (they count as violations).

        Not :func:`~safefilter.barriers.checked.checked_next_batch`: that one
        refuses non-finite values, and a duck-typed barrier without
        ``evaluate_next`` is called through ``h_next`` here.
        """
        try:
            if callable(getattr(self.barrier, "evaluate_next", None)):
                h = self.barrier.evaluate_next(obs, U0)
            else:
                dtype = getattr(self.barrier, "dtype", torch.float64)
                with torch.no_grad():
                    h = self.barrier.h_next(obs, torch.from_numpy(U0).to(dtype))
            if isinstance(h, torch.Tensor):
                h = h.detach().to(torch.float64).cpu().numpy()
            h = np.asarray(h, dtype=np.float64)
        except BarrierError:
            raise
        except Exception as exc:
            raise BarrierError(
                f"barrier {self._barrier_name()!r} raised in h_next: {type(exc).__name__}: {exc}"
            ) from exc
        if h.shape != (U0.shape[0],):
            raise BarrierError(
                f"barrier {self._barrier_name()!r}: h_next on {U0.shape[0]} commands returned shape {h.shape}, "
                f"expected ({U0.shape[0]},)"
            )
        return h


def _pair(value: Any, name: str) -> tuple[float, float]:
    try:
        a = np.array(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be two numbers (v, omega), got {value!r}") from None
    if a.shape != (2,) or not np.isfinite(a).all():
        raise ConfigError(f"{name} must be two finite numbers (v, omega), got {value!r}")
    return float(a[0]), float(a[1])
