"""The safety filter: barrier rows → QP → solve → verify → fallback.

For a nominal command ``u_nom`` (shape (n,)) and an observation ``obs`` the
filter returns the command closest to ``u_nom`` (in the metric of ``weights``)
that satisfies, for every barrier, the discrete-time condition (see
:mod:`safefilter.barriers.base`)::

    h_next(obs, u) ≥ (1 − γ) · h_now(obs)

and the actuator box ``u_min ≤ u ≤ u_max``. Steps of :meth:`SafetyFilter.filter`:

1. ``u_nom`` is checked (finite, numeric, shape (n,)) and clipped into the box,
   giving ``ū`` (``FilterResult.clipped`` says whether clipping changed it).
   Barriers are only ever evaluated at commands inside the box.
2. ``h_now`` of every barrier and the value of ``h_next(ū)`` (with
   ``linearize_at="last"``: at ū without gradient; the linearization is then
   made at the previously returned command). The value comes from a *lazy*
   linearization (:meth:`Barrier.begin_linearize`): the autograd forward pass
   keeps its graph and the backward pass runs only if a QP is needed, so a
   command that passes costs one forward per barrier, not forward + backward.
3. If ``ū`` satisfies every true (nonlinear) condition within ``tol``, return it:
   status ``PASSED``, no QP solved, no gradient computed (``n_linearizations``
   is 0; ``ū = u_nom`` unless clipped). With a
   diagonal metric the clip is the exact projection of ``u_nom`` onto the box,
   so this is the QP's answer; with a full weight matrix it is not, and a
   clipped ``u_nom`` always goes to the QP.
4. Otherwise solve ``min ½‖u − u_nom‖²_W  s.t.  ∇h(u0)·u ≥ (1−γ)h_now − h(u0) + ∇h(u0)·u0,
   u_min ≤ u ≤ u_max`` (the distance is to the *unclipped* ``u_nom``: closest to
   what the controller asked for; it also keeps a saturated nominal from sitting
   exactly on the box boundary with a zero multiplier, a degenerate point where
   interior-point solvers lose accuracy) and check the true condition at the
   solution. If it holds within ``tol``: status ``PROJECTED``. If not,
   re-linearize there and solve again, at most ``max_relinearizations`` times.
   The rows of earlier linearizations of the same call are kept (cutting
   planes): where ``h_next`` is concave in ``u`` (a convex set of safe commands)
   every linearization over-approximates that set, so the cuts close in on the
   true projection, whereas replacing the rows can oscillate and diverge (seen
   for a disk constraint linearized at the last command). Where ``h_next`` is
   convex in ``u`` the first linearization under-approximates the safe set and
   its solution verifies at once. (Each re-linearization adds m rows, so an
   OSQP/Clarabel backend sees a new shape and sets up anew for that solve.)
   When the QP returned the linearization point itself, its known values are
   used instead of evaluating the barriers again.
   **Restart at the backup** (``restart_at_backup=True``, default): where
   ``h_next`` is not concave (terrain barriers, networks), a linearization far
   from the safe set can exclude *every* command of the box although safe ones
   exist — e.g. a barrier that saturates, whose gradient at ``u_nom`` is nearly
   zero. When the QP is INFEASIBLE, the filter linearizes once at the backup
   command and, if the backup satisfies the true condition, starts the cuts
   again from there (this counts as a linearization). Seen on generated rock
   testbeds with :class:`~safefilter.barriers.terrain.RollPitchBarrier`.
5. A solver status other than OPTIMAL, an unusable solution (NaN, wrong shape,
   outside the box, or violating its own rows by more than ``_ROW_TOL``), a
   backend that raises or returns something else than a ``QPSolution``, a loop
   that did not converge, or an exhausted ``time_budget`` hands over to the
   infeasibility policy (:data:`INFEASIBILITY_POLICIES`): ``"brake"`` (the
   backup command — the paper pauses the robot —), ``"slack"`` (minimum-violation
   QP), ``"hold"`` (the last returned command) or ``"raise"``
   (:class:`InfeasibleError`). ``FilterResult.message`` says why and what the
   policy did; ``solver_status`` is the last status a QP solve returned
   (SOLVER_ERROR for a backend that raised; None when no QP was solved).

Time budget: ``time_budget`` [s] is soft. The elapsed time is checked after
the first linearization (before the first QP) and before every
re-linearization; once it is exceeded the policy decides, and no further
barrier call is made (``h_next`` and ``margin`` of the returned command are
NaN, the message says so). A barrier call or a solve in progress is not
interrupted, and a command that already passed (verified) is returned whatever
the time.

The returned command always lies in the box and is never NaN; ``FilterResult``
reports ``h_next`` and the margin at the command actually returned, whatever
the status. A fallback command is only as safe as the policy makes it.

Solvers: the filter owns one backend instance from the registry (kept alive
between calls, so OSQP and Clarabel are updated rather than set up anew) and a
second one for the slack QP (n + 1 variables). ``"closed_form"`` handles at
most 3 variables: with n > 3 (or n = 3 and the slack policy) the filter refuses
to build (:class:`ConfigError` naming the solvers that work) rather than
switching solver silently. :meth:`SafetyFilter.filter_batch` always uses the
vectorized exact solver (``closed_form.solve_batch``) when the QP has ≤ 3
variables, whatever ``solver`` is, and otherwise solves row by row with the
filter's own backend.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from time import perf_counter
from typing import Any, Callable, Sequence

import numpy as np

from safefilter.barriers.base import (
    Barrier,
    check_gamma,
    checked_begin_linearize_batch,
    checked_begin_linearize_with_now,
    checked_gradient,
    checked_h_now,
    checked_h_now_batch,
    checked_linearize,
    checked_linearize_batch,
    checked_next,
    checked_next_batch,
)
from safefilter.errors import ConfigError, InfeasibleError, InputError
from safefilter.qp.backends.batch import STATUS_CODES
from safefilter.qp.backends.closed_form import MAX_VARIABLES as _CLOSED_FORM_MAX
from safefilter.qp.backends.closed_form import ClosedFormSolver, solve_batch
from safefilter.qp.problem import QP, QPSolution, QPStatus
from safefilter.qp.registry import make_solver

__all__ = [
    "SafetyFilter",
    "FilterResult",
    "BatchFilterResult",
    "FilterStatus",
    "FilterTimings",
    "InfeasibleContext",
    "PolicyOutcome",
    "INFEASIBILITY_POLICIES",
    "register_policy",
]

_OPTIMAL = QPStatus.OPTIMAL
_INFEASIBLE = QPStatus.INFEASIBLE
_ROW_TOL = 1e-6
"""Relative tolerance of the check that a backend's OPTIMAL point satisfies its own rows:
``a·x − b ≥ −_ROW_TOL·(1 + |b| + Σ|aⱼxⱼ|)``."""


class FilterStatus(enum.Enum):
    """What the filter did with a command."""

    PASSED = "passed"
    """``ū`` (``u_nom`` clipped into the box) already satisfied every condition; returned as is (no QP)."""
    PROJECTED = "projected"
    """A QP solution whose true (nonlinear) conditions were verified within ``tol``."""
    RELAXED = "relaxed"
    """The slack policy's minimum-violation QP answered; margins show any violation."""
    FALLBACK_BRAKE = "fallback_brake"
    """The backup command (policy ``"brake"``, or the slack QP itself failed)."""
    FALLBACK_HOLD = "fallback_hold"
    """The last returned command (policy ``"hold"``)."""


@dataclass(slots=True)
class FilterTimings:
    """Wall time of one filter call [s]."""

    barrier_s: float
    """In barrier calls (h_now, linearizations, checks)."""
    qp_s: float
    """In QP solves (the backend's ``solve``, policies' solves included)."""
    total_s: float
    """The whole call."""


@dataclass(slots=True)
class FilterResult:
    """Outcome of :meth:`SafetyFilter.filter`.

    Attributes
    ----------
    u : ndarray, shape (n,), float64
        The command to apply: inside the box, never NaN.
    status : FilterStatus
    h_now : dict[str, float]
        ``h_now`` per barrier name.
    h_next : dict[str, float]
        ``h_next`` at the returned ``u`` per barrier (NaN when the time budget
        ran out before it could be evaluated).
    margin : dict[str, float]
        ``h_next − (1 − γ) h_now`` per barrier (≥ −tol means satisfied; NaN as ``h_next``).
    active : dict[str, bool]
        Whether the barrier's row is active (tight) in the QP that produced ``u``
        (all False for PASSED and fallbacks without a QP).
    slack : float
        Slack of the relaxed QP (0 unless RELAXED).
    n_linearizations : int
        Linearizations (gradients) used in this call: 0 for PASSED, ≥ 1 once a
        QP was built (the restart at the backup counts as one).
    solver_status : QPStatus or None
        Status of the last QP solved (None when none was solved).
    timings : FilterTimings
    message : str
        Human-readable account (why a fallback happened, clipping ...).
    clipped : bool
        ``u_nom`` lay outside the box and was clipped before filtering.
    """

    u: np.ndarray
    status: FilterStatus
    h_now: dict
    h_next: dict
    margin: dict
    active: dict
    slack: float
    n_linearizations: int
    solver_status: QPStatus | None
    timings: FilterTimings
    message: str
    clipped: bool

    @property
    def min_margin(self) -> float:
        """Smallest margin over the barriers (``inf`` without barriers)."""
        return min(self.margin.values(), default=math.inf)


@dataclass(slots=True)
class BatchFilterResult:
    """Outcome of :meth:`SafetyFilter.filter_batch` for B commands.

    Attributes
    ----------
    u : ndarray, shape (B, n)
    status : ndarray of object, shape (B,)
        :class:`FilterStatus` per row (``result.status == FilterStatus.PASSED`` is a mask).
    h_now, h_next, margin : dict[str, ndarray (B,)]
    active : dict[str, ndarray of bool (B,)]
    slack : ndarray, shape (B,)
    n_linearizations : ndarray of int, shape (B,)
    solver_status : ndarray of object, shape (B,)
        :class:`QPStatus` of each row's last QP, or None.
    timings : FilterTimings
        For the whole batch.
    message : str
        Counts per status and the reasons of any fallbacks.
    clipped : ndarray of bool, shape (B,)
    """

    u: np.ndarray
    status: np.ndarray
    h_now: dict
    h_next: dict
    margin: dict
    active: dict
    slack: np.ndarray
    n_linearizations: np.ndarray
    solver_status: np.ndarray
    timings: FilterTimings
    message: str
    clipped: np.ndarray


# ----------------------------------------------------------------------------------
# Infeasibility policies (a registry, name → function)
# ----------------------------------------------------------------------------------
@dataclass(slots=True)
class InfeasibleContext:
    """What a policy gets to decide for k commands that the QP could not handle.

    Attributes
    ----------
    u_nom : ndarray, shape (k, n)
        The nominal commands (finite; possibly outside the box).
    A, b : ndarray, shapes (k, m, n) and (k, m)
        The last linearized rows ``A u ≥ b`` of each command.
    rows : ndarray of int, shape (k,)
        Row indices in the batch (``[0]`` for :meth:`SafetyFilter.filter`).
    batch_size : int or None
        B for :meth:`SafetyFilter.filter_batch`, None for a single call.
    reasons : list of str
        Why each command needs the policy.
    """

    u_nom: np.ndarray
    A: np.ndarray
    b: np.ndarray
    rows: np.ndarray
    batch_size: int | None
    reasons: list


@dataclass(slots=True)
class PolicyOutcome:
    """A policy's answer for the k commands of an :class:`InfeasibleContext`.

    ``u`` (k, n) must lie in the box; ``status`` a list of k :class:`FilterStatus`;
    ``slack`` (k,); ``solver_status`` a list of k QPStatus-or-None; ``active`` (k, m) bool.
    """

    u: np.ndarray
    status: list
    slack: np.ndarray
    solver_status: list
    active: np.ndarray
    message: str
    qp_s: float = 0.0
    """Time the policy spent in QP solves [s]."""


Policy = Callable[["SafetyFilter", InfeasibleContext], PolicyOutcome]


def _policy_brake(flt: "SafetyFilter", ctx: InfeasibleContext) -> PolicyOutcome:
    k, m = ctx.A.shape[0], ctx.A.shape[1]
    return PolicyOutcome(
        u=np.tile(flt.backup, (k, 1)),
        status=[FilterStatus.FALLBACK_BRAKE] * k,
        slack=np.zeros(k),
        solver_status=[None] * k,
        active=np.zeros((k, m), dtype=bool),
        message="braking to the backup command",
    )


def _policy_hold(flt: "SafetyFilter", ctx: InfeasibleContext) -> PolicyOutcome:
    k, m = ctx.A.shape[0], ctx.A.shape[1]
    if ctx.batch_size is None:
        last = flt._last_u
        u = np.tile(flt.backup if last is None else last, (k, 1))
        what = "holding the last command" if last is not None else "no last command yet: backup command"
    else:
        last = flt._last_batch_u
        if last is not None and last.shape[0] == ctx.batch_size:
            u = last[ctx.rows].copy()
            what = "holding the last batch's commands"
        else:
            u = np.tile(flt.backup, (k, 1))
            what = "no last batch of this size: backup command"
    return PolicyOutcome(
        u=u,
        status=[FilterStatus.FALLBACK_HOLD] * k,
        slack=np.zeros(k),
        solver_status=[None] * k,
        active=np.zeros((k, m), dtype=bool),
        message=what,
    )


def _policy_raise(flt: "SafetyFilter", ctx: InfeasibleContext) -> PolicyOutcome:
    if ctx.batch_size is None:
        raise InfeasibleError(f"no safe command: {ctx.reasons[0]}")
    shown = "; ".join(f"row {r}: {why}" for r, why in zip(ctx.rows[:5].tolist(), ctx.reasons[:5]))
    more = f" (and {len(ctx.reasons) - 5} more)" if len(ctx.reasons) > 5 else ""
    raise InfeasibleError(f"no safe command for {len(ctx.reasons)} of {ctx.batch_size} rows: {shown}{more}")


def _policy_slack(flt: "SafetyFilter", ctx: InfeasibleContext) -> PolicyOutcome:
    """One shared slack ``s ≥ 0`` on every relaxable barrier row: ``A u + s ≥ b``, cost
    ``½‖u − u_nom‖²_W + ½·slack_weight·s²``. Always feasible when every barrier is
    relaxable (the box is not empty); rows of barriers with ``relaxable = False``
    stay hard, and when they cannot be met the answer is the backup command."""
    k, m, n = ctx.A.shape
    t = perf_counter()
    soft = np.ones((k, m, 1))
    hard = [j for j, bar in enumerate(flt.barriers) if not getattr(bar, "relaxable", True)]
    if hard and len(flt.barriers) == m:
        soft[:, hard, 0] = 0.0
    Aslack = np.concatenate([ctx.A, soft], axis=2)
    q = np.concatenate([-ctx.u_nom @ flt._W, np.zeros((k, 1))], axis=1)
    X, statuses = flt._solve_rows(
        flt._slack_solver, flt._P_slack, q, Aslack, ctx.b, flt._lb_slack, flt._ub_slack,
        batch=ctx.batch_size is not None,
    )
    qp_s = perf_counter() - t
    ok = ~np.isnan(X[:, 0])
    u = np.where(ok[:, None], X[:, :n], flt.backup)
    slack = np.where(ok, np.maximum(np.nan_to_num(X[:, n]), 0.0), 0.0)
    active = np.zeros((k, m), dtype=bool)
    if ok.any():
        res = np.einsum("kmn,kn->km", Aslack[ok], X[ok]) - ctx.b[ok]
        active[ok] = res <= flt.tol * (1.0 + np.abs(ctx.b[ok]))
    status = [FilterStatus.RELAXED if o else FilterStatus.FALLBACK_BRAKE for o in ok.tolist()]
    msg = "minimum-violation slack QP"
    if not ok.all():
        msg += f"; the slack QP failed for {int((~ok).sum())} command(s) ({statuses[int(np.argmin(ok))].value}): backup command"
    return PolicyOutcome(
        u=u, status=status, slack=slack, solver_status=statuses, active=active, message=msg, qp_s=qp_s
    )


#: Registry of infeasibility policies: name → ``policy(filter, InfeasibleContext) -> PolicyOutcome``.
INFEASIBILITY_POLICIES: dict[str, Policy] = {
    "brake": _policy_brake,
    "slack": _policy_slack,
    "hold": _policy_hold,
    "raise": _policy_raise,
}


def register_policy(name: str, policy: Policy) -> None:
    """Add an infeasibility policy to :data:`INFEASIBILITY_POLICIES`."""
    if not callable(policy):
        raise ConfigError(f"policy {name!r} must be callable")
    INFEASIBILITY_POLICIES[name] = policy


_LINEARIZE_AT = ("nominal", "last")


def _dot(a: list, b: list) -> float:
    """Dot product of two short lists of floats (faster than numpy for n ≤ ~8)."""
    return sum([x * y for x, y in zip(a, b)])


# ----------------------------------------------------------------------------------
# The filter
# ----------------------------------------------------------------------------------
class SafetyFilter:
    """Minimally modify commands so that every barrier's discrete-time condition holds.

    Parameters
    ----------
    barriers : Barrier or sequence of Barrier
        Each with a unique ``name`` and its own ``gamma``. May be empty.
    u_min, u_max : array_like, shape (n,)
        Actuator box [command units]; ``u_min ≤ u_max`` element-wise (±inf allowed).
    solver : str
        Registry name of the QP backend: ``"closed_form"`` (n ≤ 3 variables
        including a slack), ``"osqp"``, ``"clarabel"``, ``"cvxpy"``.
    weights : array_like, optional
        Metric of the projection: None = identity (Euclidean), a (n,) vector of
        positive weights (diagonal) or an (n, n) symmetric positive definite matrix.
    on_infeasible : str
        Key of :data:`INFEASIBILITY_POLICIES`: ``"brake"``, ``"slack"``, ``"hold"``, ``"raise"``.
    backup : array_like, shape (n,), optional
        Command of the ``"brake"`` policy (default zeros clipped into the box); must lie in the box.
    linearize_at : {"nominal", "last"}
        First linearization point: the clipped nominal, or the last returned command.
    max_relinearizations : int
        Re-linearizations after the first solve before giving up (≥ 0).
    tol : float
        Tolerance on the true condition margin ``h_next − (1 − γ) h_now ≥ −tol`` [h units].
    slack_weight : float
        Weight ρ of ``½ρs²`` in the slack QP (> 0).
    time_budget : float, optional
        [s] Soft per-call budget: once exceeded (checked before the first QP and
        before every re-linearization) the policy decides and no further barrier
        call is made (see the module notes).
    restart_at_backup : bool
        When a QP is infeasible, linearize once at the backup command and, if it
        is safe, start again from there (see the module notes).
    solver_options : dict, optional
        Keyword arguments of the backend factory.

    Raises
    ------
    ConfigError
        On any invalid argument (empty box, bad weights, unknown policy or
        solver option, closed_form with too many variables, duplicate names ...).
    SolverNotFoundError
        If the solver's package is not installed.
    """

    def __init__(
        self,
        barriers: Barrier | Sequence[Barrier],
        u_min: Any,
        u_max: Any,
        *,
        solver: str = "closed_form",
        weights: Any = None,
        on_infeasible: str = "brake",
        backup: Any = None,
        linearize_at: str = "nominal",
        max_relinearizations: int = 3,
        tol: float = 1e-6,
        slack_weight: float = 1e3,
        time_budget: float | None = None,
        restart_at_backup: bool = True,
        solver_options: dict | None = None,
    ) -> None:
        self._barriers = self._check_barriers(barriers)
        self._names = tuple(b.name for b in self._barriers)
        self._gammas = tuple(check_gamma(b.gamma, b.name) for b in self._barriers)
        self._lb, self._ub = self._check_box(u_min, u_max)
        n = self._lb.shape[0]
        self.n = n
        self._W, self._weights_kind = self._check_weights(weights, n)
        if on_infeasible not in INFEASIBILITY_POLICIES:
            raise ConfigError(
                f"unknown on_infeasible {on_infeasible!r}; choose from {sorted(INFEASIBILITY_POLICIES)}"
            )
        self.on_infeasible = on_infeasible
        self._policy = INFEASIBILITY_POLICIES[on_infeasible]
        if linearize_at not in _LINEARIZE_AT:
            raise ConfigError(f"linearize_at must be one of {_LINEARIZE_AT}, got {linearize_at!r}")
        self.linearize_at = linearize_at
        if isinstance(max_relinearizations, bool) or not isinstance(max_relinearizations, (int, np.integer)) or max_relinearizations < 0:
            raise ConfigError(f"max_relinearizations must be an integer ≥ 0, got {max_relinearizations!r}")
        self.max_relinearizations = int(max_relinearizations)
        self.tol = self._positive("tol", tol)
        self.slack_weight = self._positive("slack_weight", slack_weight)
        self.time_budget = None if time_budget is None else self._positive("time_budget", time_budget)
        self.backup = self._check_backup(backup)
        self._backup_l = self.backup.tolist()
        if not isinstance(restart_at_backup, bool):
            raise ConfigError(f"restart_at_backup must be True or False, got {restart_at_backup!r}")
        self.restart_at_backup = restart_at_backup

        self.solver_name = solver
        n_vars = n + 1 if on_infeasible == "slack" else n
        if solver == "closed_form" and n_vars > _CLOSED_FORM_MAX:
            extra = " (n commands + 1 slack)" if on_infeasible == "slack" else ""
            raise ConfigError(
                f"solver 'closed_form' handles at most {_CLOSED_FORM_MAX} variables, this filter needs "
                f"{n_vars}{extra}; use solver='osqp', 'clarabel' or 'cvxpy'"
            )
        options = dict(solver_options or {})
        try:
            self._solver = make_solver(solver, **options)
            self._slack_solver = make_solver(solver, **options) if on_infeasible == "slack" else self._solver
        except TypeError as exc:
            raise ConfigError(f"invalid solver_options for {solver!r}: {exc}") from exc

        # constant QP pieces, built once
        self._P = np.ascontiguousarray(self._W)
        self._P_slack = np.zeros((n + 1, n + 1))
        self._P_slack[:n, :n] = self._W
        self._P_slack[n, n] = self.slack_weight
        self._lb_slack = np.append(self._lb, 0.0)
        self._ub_slack = np.append(self._ub, np.inf)
        self._shape = (n,)
        self._lb_list, self._ub_list = self._lb.tolist(), self._ub.tolist()
        self._box_tol = (
            (self._lb - 1e-6 * (1.0 + np.abs(self._lb))).tolist(),
            (self._ub + 1e-6 * (1.0 + np.abs(self._ub))).tolist(),
        )
        self._neg_wdiag = -np.diag(self._W).copy()
        self._neg_wdiag_l = self._neg_wdiag.tolist()
        self._P_l = self._P.tolist()
        # the exact built-in solver is called on plain lists (no numpy round trip)
        self._fast_solver = self._solver if type(self._solver) is ClosedFormSolver else None
        self._at_nominal = linearize_at == "nominal"
        self._thr_factor = np.array([1.0 - g for g in self._gammas])
        self._thr_list = self._thr_factor.tolist()
        self._no_active = dict.fromkeys(self._names, False)
        self._last_u: np.ndarray | None = None
        self._last_batch_u: np.ndarray | None = None

    # -- construction checks ------------------------------------------------------
    @staticmethod
    def _check_barriers(barriers: Any) -> tuple[Barrier, ...]:
        if isinstance(barriers, Barrier):
            barriers = (barriers,)
        try:
            bs = tuple(barriers)
        except TypeError:
            raise ConfigError(f"barriers must be a Barrier or a sequence of them, got {type(barriers).__name__}") from None
        seen: set[str] = set()
        for b in bs:
            if not isinstance(b, Barrier):
                raise ConfigError(
                    f"every barrier must be a safefilter.barriers.Barrier (e.g. FunctionBarrier), got {type(b).__name__}"
                )
            if b.name in seen:
                raise ConfigError(f"two barriers are named {b.name!r}; names must be unique")
            seen.add(b.name)
        return bs

    @staticmethod
    def _check_box(u_min: Any, u_max: Any) -> tuple[np.ndarray, np.ndarray]:
        try:
            lb = np.array(u_min, dtype=np.float64).reshape(-1)
            ub = np.array(u_max, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"u_min and u_max must be numeric arrays: {exc}") from None
        if lb.shape != ub.shape or lb.shape[0] == 0:
            raise ConfigError(f"u_min and u_max must have the same non-empty shape (n,), got {lb.shape} and {ub.shape}")
        if np.isnan(lb).any() or np.isnan(ub).any():
            raise ConfigError("u_min and u_max must not contain NaN")
        if (lb > ub).any():
            bad = np.flatnonzero(lb > ub).tolist()
            raise ConfigError(f"u_min > u_max at component(s) {bad}: {lb[bad].tolist()} > {ub[bad].tolist()}")
        if (lb == np.inf).any() or (ub == -np.inf).any():
            raise ConfigError("u_min must not be +inf and u_max must not be -inf")
        return lb, ub

    @staticmethod
    def _check_weights(weights: Any, n: int) -> tuple[np.ndarray, str]:
        if weights is None:
            return np.eye(n), "identity"
        try:
            w = np.array(weights, dtype=np.float64)
        except (TypeError, ValueError):
            raise ConfigError(f"weights must be numeric, got {weights!r}") from None
        if not np.isfinite(w).all():
            raise ConfigError("weights must be finite")
        if w.shape == (n,):
            if (w <= 0).any():
                raise ConfigError(f"weights must be positive, got {w.tolist()}")
            return np.diag(w), "diagonal"
        if w.shape == (n, n):
            if not np.allclose(w, w.T, rtol=1e-10, atol=1e-12):
                raise ConfigError("a weight matrix must be symmetric")
            try:
                np.linalg.cholesky(w)
            except np.linalg.LinAlgError:
                raise ConfigError("a weight matrix must be positive definite") from None
            return 0.5 * (w + w.T), "matrix"
        raise ConfigError(f"weights must have shape ({n},) or ({n}, {n}), got {w.shape}")

    @staticmethod
    def _positive(name: str, value: Any) -> float:
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{name} must be a positive number, got {value!r}") from None
        if not (v > 0 and math.isfinite(v)):
            raise ConfigError(f"{name} must be a positive finite number, got {value!r}")
        return v

    def _check_backup(self, backup: Any) -> np.ndarray:
        if backup is None:
            return np.clip(np.zeros(self.n), self._lb, self._ub)
        try:
            u = np.array(backup, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise ConfigError(f"backup must be numeric, got {backup!r}") from None
        if u.shape != (self.n,) or not np.isfinite(u).all():
            raise ConfigError(f"backup must be {self.n} finite numbers, got {backup!r}")
        if (u < self._lb).any() or (u > self._ub).any():
            raise ConfigError(f"backup {u.tolist()} lies outside the box [{self._lb.tolist()}, {self._ub.tolist()}]")
        return u

    # -- small properties -------------------------------------------------------------
    @property
    def barriers(self) -> tuple[Barrier, ...]:
        """The barriers, in row order."""
        return self._barriers

    @property
    def u_min(self) -> np.ndarray:
        return self._lb.copy()

    @property
    def u_max(self) -> np.ndarray:
        return self._ub.copy()

    @property
    def weights(self) -> np.ndarray:
        """The (n, n) weight matrix W of ``½‖u − ū‖²_W``."""
        return self._W.copy()

    def reset(self) -> None:
        """Forget the last returned command(s) (used by ``linearize_at="last"`` and ``"hold"``)."""
        self._last_u = None
        self._last_batch_u = None

    # -- input checks -------------------------------------------------------------------
    def _prepare(self, u_nom: Any) -> tuple[np.ndarray, list, list, np.ndarray, bool]:
        """Check ``u_nom`` and clip it into the box.

        Returns (u_nom as float64 array, u_nom as a list, ū as a list of floats,
        ū as a new array, clipped).
        """
        if type(u_nom) is np.ndarray and u_nom.dtype == np.float64:
            a = u_nom
        else:
            a = self._as_real_array(u_nom, "u_nom")
        if a.shape != self._shape:
            raise InputError(f"u_nom must have shape ({self.n},), got {a.shape}")
        vals = a.tolist()
        if not all(map(math.isfinite, vals)):
            raise InputError(f"u_nom must be finite, got {vals}")
        ubar = [lo if v < lo else hi if v > hi else v for v, lo, hi in zip(vals, self._lb_list, self._ub_list)]
        return a, vals, ubar, np.array(ubar), ubar != vals

    @staticmethod
    def _as_real_array(value: Any, what: str) -> np.ndarray:
        """``value`` as a float64 array, or :class:`InputError` (ragged lists, strings,
        complex, bool, objects, tensors that need grad ...)."""
        try:
            a = np.asarray(value)
        except (TypeError, ValueError, RuntimeError) as exc:
            raise InputError(f"{what} must be an array of real numbers: {type(exc).__name__}: {exc}") from None
        if a.dtype.kind not in "iuf":
            raise InputError(f"{what} must be real numbers, got dtype {a.dtype}")
        return a.astype(np.float64)

    def _prepare_batch(self, u_nom: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a = self._as_real_array(u_nom, "u_nom")
        if a.ndim != 2 or a.shape[1] != self.n:
            raise InputError(f"u_nom must have shape (B, {self.n}), got {a.shape}")
        if not np.isfinite(a).all():
            rows = np.flatnonzero(~np.isfinite(a).all(axis=1))
            raise InputError(f"u_nom must be finite; rows {rows[:10].tolist()} are not")
        ubar = np.minimum(np.maximum(a, self._lb), self._ub)
        return a, ubar, (ubar != a).any(axis=1)

    # -- QP helpers -------------------------------------------------------------------------
    def _valid_x(self, x: Any) -> list | None:
        """The QP solution (n,) as a list clipped into the box, or None if it is unusable
        (not n finite floats, or outside the box by more than 1e-6·(1 + |bound|))."""
        if type(x) is not np.ndarray:
            if x is None:
                return None
            x = np.asarray(x)
        if x.shape != self._shape or x.dtype.kind != "f":
            return None
        out = []
        lo_tol, hi_tol = self._box_tol
        for v, lo, hi, lo_t, hi_t in zip(x.tolist(), self._lb_list, self._ub_list, lo_tol, hi_tol):
            if not (lo_t <= v <= hi_t):  # also False for NaN
                return None
            out.append(lo if v < lo else hi if v > hi else v)
        return out

    def _solve_rows(
        self,
        solver: Any,
        P: np.ndarray,
        q: np.ndarray,
        A: np.ndarray,
        b: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
        *,
        batch: bool,
    ) -> tuple[np.ndarray, list]:
        """Solve k QPs with shared P and box: (X (k, nv) with NaN rows where unusable, statuses)."""
        k, nv = q.shape
        if batch and nv <= _CLOSED_FORM_MAX:
            sol = solve_batch(P, q, A, b, lb, ub)
            X = np.array(sol.x, dtype=np.float64)
            statuses = [STATUS_CODES[c] for c in sol.status.tolist()]
        else:
            X = np.full((k, nv), np.nan)
            statuses = []
            for i in range(k):
                try:
                    s = solver.solve(QP(P=P, q=q[i], A=A[i], b=b[i], lb=lb, ub=ub))
                except (KeyboardInterrupt, SystemExit):
                    raise
                except Exception:  # noqa: BLE001 - a failing backend goes to the policy
                    statuses.append(QPStatus.SOLVER_ERROR)
                    continue
                if not isinstance(s, QPSolution) or not isinstance(s.status, QPStatus):
                    statuses.append(QPStatus.SOLVER_ERROR)
                    continue
                statuses.append(s.status)
                if s.status is _OPTIMAL and s.x is not None:
                    try:
                        xi = np.asarray(s.x, dtype=np.float64).reshape(-1)
                    except (TypeError, ValueError):
                        continue
                    if xi.shape == (nv,):
                        X[i] = xi
        ok = np.array([s is _OPTIMAL for s in statuses], dtype=bool) & np.isfinite(X).all(axis=1)
        ok &= (X >= lb - 1e-6 * (1 + np.abs(lb))).all(axis=1) & (X <= ub + 1e-6 * (1 + np.abs(ub))).all(axis=1)
        if k and A.shape[1]:  # an OPTIMAL point must satisfy its own rows
            Xs = np.where(np.isfinite(X), X, 0.0)
            res = np.einsum("kmn,kn->km", A, Xs) - b
            scale = 1.0 + np.abs(b) + np.einsum("kmn,kn->km", np.abs(A), np.abs(Xs))
            ok &= (res >= -_ROW_TOL * scale).all(axis=1)
        X = np.minimum(np.maximum(X, lb), ub)
        X[~ok] = np.nan
        return X, statuses

    # -- one command ----------------------------------------------------------------------
    def filter(self, u_nom: Any, obs: Any) -> FilterResult:
        """Filter one command.

        Parameters
        ----------
        u_nom : array_like, shape (n,)
            Nominal command (finite; outside the box it is clipped first).
        obs : Any
            Observation handed to every barrier.

        Returns
        -------
        FilterResult

        Raises
        ------
        InputError
            If ``u_nom`` is non-numeric, non-finite or of the wrong shape.
        BarrierError
            If a barrier raises or returns a non-finite or wrongly shaped value.
        InfeasibleError
            With ``on_infeasible="raise"`` when no verified command was found.
        """
        t_start = perf_counter()
        unom, unom_l, ubar_l, ubar, clipped = self._prepare(u_nom)
        barriers = self._barriers
        ntol = -self.tol  # margins must be ≥ −tol
        budget = self.time_budget

        # h_now and h_next(ū); with linearize_at="nominal" the value comes from a lazy
        # linearization whose backward pass runs only if a QP is needed
        t = perf_counter()
        if self._at_nominal or self._last_u is None:
            h_now, lazies = [], []
            for bar in barriers:
                hn, lz = checked_begin_linearize_with_now(bar, obs, ubar)
                h_now.append(hn)
                lazies.append(lz)
            h_bar = [lz.value for lz in lazies]
        else:
            h_now = [checked_h_now(bar, obs) for bar in barriers]
            h_bar = [checked_next(bar, obs, ubar) for bar in barriers]
            lazies = None
        thr = [f * h for f, h in zip(self._thr_list, h_now)]
        barrier_s = perf_counter() - t

        if all(h - r >= ntol for h, r in zip(h_bar, thr)) and not (clipped and self._weights_kind == "matrix"):
            return self._finish(
                ubar, FilterStatus.PASSED, h_now, h_bar, thr, self._no_active, 0.0, 0, None,
                barrier_s, 0.0, t_start, "clipped into the box" if clipped else "", clipped,
            )

        # the first linearization: at ū (the lazy gradients) or at the last command
        t = perf_counter()
        if lazies is not None:
            shape = self._shape
            grads = [checked_gradient(bar, lz, shape) for bar, lz in zip(barriers, lazies)]
            lin_l, lin_values = ubar_l, h_bar
        else:
            u0 = self._last_u
            lins = [checked_linearize(bar, obs, u0) for bar in barriers]
            grads = [g for _, g in lins]
            lin_l, lin_values = u0.tolist(), [v for v, _ in lins]
        barrier_s += perf_counter() - t
        n_lin = 1

        kind = self._weights_kind
        if kind == "identity":
            q_l = [-v for v in unom_l]
        elif kind == "diagonal":
            q_l = [v * w for v, w in zip(unom_l, self._neg_wdiag_l)]
        else:
            q_l = (-(self._W @ unom)).tolist()
        m = len(barriers)
        qp_s = 0.0
        status = None
        over_budget = False
        # every linearization of this call stays in the QP as a cut (see the module notes)
        A_l = [g.tolist() for g in grads]
        rhs = [r - v + _dot(a, lin_l) for a, v, r in zip(A_l, lin_values, thr)]
        restarted = False
        while True:
            if budget is not None and perf_counter() - t_start > budget:
                reason = f"time budget of {budget:g} s exhausted after {n_lin} linearization(s)"
                over_budget = True
                break
            t = perf_counter()
            x_l, status, reason = self._solve_one(q_l, A_l, rhs)
            qp_s += perf_counter() - t
            if x_l is None:
                if (
                    status is _INFEASIBLE and self.restart_at_backup and not restarted
                    and n_lin <= self.max_relinearizations and lin_l != self._backup_l
                ):
                    # the cuts exclude every command in the box; for an h_next that is not concave
                    # in u they may also exclude safe ones: start again from the backup command
                    restarted = True
                    t = perf_counter()
                    backup = self.backup
                    lins = [checked_linearize(bar, obs, backup) for bar in barriers]
                    n_lin += 1
                    barrier_s += perf_counter() - t
                    values = [v for v, _ in lins]
                    if all(v - r >= ntol for v, r in zip(values, thr)):
                        lin_l, lin_values = self._backup_l, values
                        A_l = [g.tolist() for _, g in lins]
                        rhs = [r - v + _dot(a, lin_l) for a, v, r in zip(A_l, lin_values, thr)]
                        continue
                    reason += "; the backup command violates the condition as well"
                break
            x = np.array(x_l)
            if x_l == lin_l:  # the QP returned the linearization point: its values are known
                h_x = list(lin_values)
            else:
                t = perf_counter()
                h_x = [checked_next(bar, obs, x) for bar in barriers]
                barrier_s += perf_counter() - t
            if all(h - r >= ntol for h, r in zip(h_x, thr)):
                tol = self.tol
                tight = [_dot(a, x_l) - bi <= tol * (1.0 + abs(bi)) for a, bi in zip(A_l, rhs)]
                if n_lin > 1:  # a barrier is active if any of its cuts is
                    tight = [any(tight[i::m]) for i in range(m)]
                return self._finish(
                    x, FilterStatus.PROJECTED, h_now, h_x, thr, dict(zip(self._names, tight)), 0.0, n_lin,
                    status, barrier_s, qp_s, t_start, "clipped into the box; projected" if clipped else "", clipped,
                )
            if n_lin > self.max_relinearizations:
                worst = min(h - r for h, r in zip(h_x, thr))
                reason = (
                    f"the true condition is still violated (worst margin {worst:.3g}) after "
                    f"{n_lin} linearization(s)"
                )
                break
            if budget is not None and perf_counter() - t_start > budget:
                reason = f"time budget of {budget:g} s exhausted after {n_lin} linearization(s)"
                over_budget = True
                break
            t = perf_counter()
            lins = [checked_linearize(bar, obs, x) for bar in barriers]
            n_lin += 1
            barrier_s += perf_counter() - t
            lin_l, lin_values = x_l, [v for v, _ in lins]
            new_rows = [g.tolist() for _, g in lins]
            A_l += new_rows
            rhs += [r - v + _dot(a, x_l) for a, v, r in zip(new_rows, lin_values, thr)]

        # -- infeasibility policy; it sees the latest linearization (m rows)
        ctx = InfeasibleContext(
            u_nom=unom[None, :], A=np.array(A_l[-m:]).reshape(1, m, self.n), b=np.array(rhs[-m:]).reshape(1, m),
            rows=np.zeros(1, dtype=int), batch_size=None, reasons=[reason],
        )
        out = self._policy(self, ctx)
        qp_s += out.qp_s
        u = np.minimum(np.maximum(np.asarray(out.u[0], dtype=np.float64), self._lb), self._ub)
        if not np.isfinite(u).all():  # a custom policy gone wrong: never return NaN
            u = self.backup.copy()
        message = f"{reason}; {out.message}"
        if over_budget:  # no more barrier calls once the budget is spent
            h_u = [math.nan] * m
            message += "; h_next at the returned command not evaluated (time budget)"
        else:
            t = perf_counter()
            h_u = [checked_next(bar, obs, u) for bar in barriers]
            barrier_s += perf_counter() - t
        act = dict(zip(self._names, np.asarray(out.active[0], dtype=bool).tolist()))
        solver_status = out.solver_status[0] if out.solver_status[0] is not None else status
        return self._finish(
            u, out.status[0], h_now, h_u, thr, act, float(out.slack[0]), n_lin, solver_status,
            barrier_s, qp_s, t_start, message, clipped,
        )

    def _solve_one(self, q: list, A: list, b: list) -> tuple[list | None, QPStatus, str]:
        """Solve the filter's QP for rows ``A u ≥ b`` (lists).

        Returns (the solution as a list clipped into the box, or None; the
        solver's status; why the solution is unusable, "" when it is usable).
        Whatever the backend does — raise, return something that is not a
        :class:`QPSolution`, NaN, a point outside the box or one that violates
        its rows — ends as None with a reason, never as an exception.
        """
        name = self.solver_name
        if self._fast_solver is not None:
            x, status, msg = self._fast_solver.solve_lists(self._P_l, q, A, b, self._lb_list, self._ub_list)
            if x is None:
                return None, status, f"QP solver {name!r} returned {status.value}" + (f" ({msg})" if msg else "")
            return x, status, ""
        try:
            sol = self._solver.solve(QP(self._P, np.array(q), np.array(A), np.array(b), self._lb, self._ub))
        except (KeyboardInterrupt, SystemExit):
            raise
        except Exception as exc:  # noqa: BLE001 - a failing backend goes to the policy
            return None, QPStatus.SOLVER_ERROR, f"QP solver {name!r} raised {type(exc).__name__}: {exc}"
        if not isinstance(sol, QPSolution) or not isinstance(sol.status, QPStatus):
            return None, QPStatus.SOLVER_ERROR, (
                f"QP solver {name!r} returned {type(sol).__name__}, not a QPSolution with a QPStatus"
            )
        status = sol.status
        if status is not _OPTIMAL:
            detail = sol.info.get("message", "") if isinstance(sol.info, dict) else ""
            return None, status, f"QP solver {name!r} returned {status.value}" + (f" ({detail})" if detail else "")
        x = self._valid_x(sol.x)
        if x is None:
            return None, status, (
                f"QP solver {name!r} returned optimal with an unusable solution (not {self.n} finite "
                "numbers inside the box)"
            )
        worst = min(
            (_dot(a, x) - bi + _ROW_TOL * (1.0 + abs(bi) + sum([abs(ai * xi) for ai, xi in zip(a, x)]))
             for a, bi in zip(A, b)),
            default=0.0,
        )
        if worst < 0.0:
            return None, status, (
                f"QP solver {name!r} returned optimal with an unusable solution that violates "
                f"its linearized rows (by {-worst:.3g})"
            )
        return x, status, ""

    def _finish(
        self, u, status, h_now, h_next, thr, active, slack, n_lin, solver_status, barrier_s, qp_s, t_start, message, clipped,
    ) -> FilterResult:
        names = self._names
        self._last_u = u
        return FilterResult(
            u=u.copy(),
            status=status,
            h_now=dict(zip(names, h_now)),
            h_next=dict(zip(names, h_next)),
            margin={k: h - r for k, h, r in zip(names, h_next, thr)},
            active=active,
            slack=slack,
            n_linearizations=n_lin,
            solver_status=solver_status,
            timings=FilterTimings(barrier_s, qp_s, perf_counter() - t_start),
            message=message,
            clipped=clipped,
        )

    # -- many commands --------------------------------------------------------------------
    def filter_batch(self, u_nom: Any, obs: Any) -> BatchFilterResult:
        """Filter B commands at once (robots, or a planner's candidates).

        Same semantics as :meth:`filter` row by row, vectorized: each barrier is
        evaluated and linearized once per pass on the whole (B, n) batch
        (``linearize_batch`` / ``evaluate_next``), and the QPs of the rows that
        need one are solved together by ``closed_form.solve_batch`` (≤ 3
        variables; otherwise row by row with the filter's backend). The first
        linearization is always at ``ū`` (``linearize_at`` applies to
        :meth:`filter` only). ``obs`` is shared by all rows: a barrier whose
        ``obs`` describes B robots pairs row ``i`` of the commands with robot ``i``
        and returns (B,) values. The ``"hold"`` policy holds the rows of the
        previous batch if it had the same B (else the backup command).

        Parameters
        ----------
        u_nom : array_like, shape (B, n)
        obs : Any

        Returns
        -------
        BatchFilterResult
        """
        t_start = perf_counter()
        Unom, Ubar, clipped = self._prepare_batch(u_nom)
        B, n = Ubar.shape
        barriers = self._barriers
        m = len(barriers)
        tol = self.tol
        names = self._names

        t = perf_counter()
        Hn = np.array([checked_h_now_batch(bar, obs, B) for bar in barriers]).reshape(m, B)
        Thr = self._thr_factor[:, None] * Hn
        # values now, gradients (a backward pass) only if some row needs a QP
        lazies = [checked_begin_linearize_batch(bar, obs, Ubar) for bar in barriers]
        V = np.array([lz.value for lz in lazies]).reshape(m, B)
        barrier_s = perf_counter() - t
        qp_s = 0.0

        U = Ubar.copy()
        Hnext = V.copy()
        status = np.full(B, FilterStatus.PASSED, dtype=object)
        solver_status = np.full(B, None, dtype=object)
        n_lin = np.zeros(B, dtype=np.int64)
        slack = np.zeros(B)
        active = np.zeros((m, B), dtype=bool)
        A_last = np.zeros((B, m, n))
        b_last = np.zeros((B, m))
        policy_rows: list[np.ndarray] = []
        policy_reasons: list[str] = []

        passed = (V - Thr >= -tol).all(axis=0)
        if self._weights_kind == "matrix":
            passed &= ~clipped
        pending = np.flatnonzero(~passed)
        over_budget = False
        if pending.size:
            t = perf_counter()
            G = np.empty((m, B, n))
            for i, (bar, lz) in enumerate(zip(barriers, lazies)):
                G[i] = checked_gradient(bar, lz, (B, n))
            barrier_s += perf_counter() - t
            n_lin[pending] = 1
            if self.time_budget is not None and perf_counter() - t_start > self.time_budget:
                over_budget = True
                policy_rows.append(pending)
                policy_reasons += [
                    f"time budget of {self.time_budget:g} s exhausted after 1 linearization"
                ] * pending.size
        else:
            G = np.zeros((m, B, n))
        del lazies  # frees the autograd graphs
        Q = -(Unom @ self._W)
        # cuts of the pending rows, (k, m·iteration, n) and (k, m·iteration), as in filter()
        Ap = np.ascontiguousarray(G[:, pending, :].transpose(1, 0, 2))
        bp = (Thr[:, pending] - V[:, pending]).T + np.einsum("kmn,kn->km", Ap, Ubar[pending])
        A_last[pending] = Ap
        b_last[pending] = bp
        lin_pt = Ubar.copy()  # each row's latest linearization point
        restarted = np.zeros(B, dtype=bool)
        backup = self.backup
        maxr = self.max_relinearizations
        while pending.size and not over_budget:
            t = perf_counter()
            X, st = self._solve_rows(self._solver, self._P, Q[pending], Ap, bp, self._lb, self._ub, batch=True)
            qp_s += perf_counter() - t
            solver_status[pending] = st
            good = ~np.isnan(X[:, 0])
            restart = pending[:0]
            if not good.all():
                bad = pending[~good]
                infeasible = np.array([s is _INFEASIBLE for s in solver_status[bad]], dtype=bool)
                cand = (
                    infeasible & ~restarted[bad] & (n_lin[bad] <= maxr) & (lin_pt[bad] != backup).any(axis=1)
                    if self.restart_at_backup else np.zeros(bad.size, dtype=bool)
                )
                if cand.any():  # as in filter(): start again from the backup command
                    rr = bad[cand]
                    Ub = lin_pt.copy()
                    Ub[rr] = backup
                    t = perf_counter()
                    Vb, Gb = self._lin_batch(obs, Ub, m, B, n)
                    barrier_s += perf_counter() - t
                    n_lin[rr] += 1
                    restarted[rr] = True
                    safe_b = (Vb[:, rr] - Thr[:, rr] >= -tol).all(axis=0)
                    restart = rr[safe_b]
                    lin_pt[restart] = backup
                    Ar = np.ascontiguousarray(Gb[:, restart, :].transpose(1, 0, 2))
                    br = (Thr[:, restart] - Vb[:, restart]).T + np.einsum("kmn,n->km", Ar, backup)
                    A_last[restart] = Ar
                    b_last[restart] = br
                    unsafe_b = rr[~safe_b]
                    policy_rows.append(unsafe_b)
                    policy_reasons += [
                        f"QP returned {solver_status[r].value}; the backup command violates the condition as well"
                        for r in unsafe_b.tolist()
                    ]
                others = bad[~cand]
                policy_rows.append(others)
                policy_reasons += [f"QP returned {solver_status[r].value}" for r in others.tolist()]
                Ap, bp, X = Ap[good], bp[good], X[good]
            rows = pending[good]
            still = rows[:0]
            if rows.size:
                U[rows] = X
                t = perf_counter()
                Hx = np.array([checked_next_batch(bar, obs, U) for bar in barriers]).reshape(m, B)
                barrier_s += perf_counter() - t
                Hnext[:, rows] = Hx[:, rows]
                verified = (Hx[:, rows] - Thr[:, rows] >= -tol).all(axis=0)
                done = rows[verified]
                status[done] = FilterStatus.PROJECTED
                Ad, bd = Ap[verified], bp[verified]
                tight = np.einsum("kmn,kn->km", Ad, X[verified]) - bd <= tol * (1.0 + np.abs(bd))
                if done.size:
                    active[:, done] = tight.reshape(done.size, -1, m).any(axis=1).T
                still = rows[~verified]
                Ap, bp = Ap[~verified], bp[~verified]
            if still.size == 0 and restart.size == 0:
                break
            over_budget = self.time_budget is not None and perf_counter() - t_start > self.time_budget
            if over_budget:
                late = np.concatenate([still, restart])
                policy_rows.append(late)
                policy_reasons += [f"time budget of {self.time_budget:g} s exhausted"] * late.size
                break
            if still.size:
                exhausted = n_lin[still] > maxr
                if exhausted.any():
                    gone = still[exhausted]
                    policy_rows.append(gone)
                    worst = (Hx[:, gone] - Thr[:, gone]).min(axis=0)
                    policy_reasons += [
                        f"the true condition is still violated (worst margin {w:.3g}) after {k} linearization(s)"
                        for w, k in zip(worst.tolist(), n_lin[gone].tolist())
                    ]
                    still, Ap, bp = still[~exhausted], Ap[~exhausted], bp[~exhausted]
            if still.size:
                t = perf_counter()
                Vn, Gn = self._lin_batch(obs, U, m, B, n)
                barrier_s += perf_counter() - t
                An = np.ascontiguousarray(Gn[:, still, :].transpose(1, 0, 2))
                bn = (Thr[:, still] - Vn[:, still]).T + np.einsum("kmn,kn->km", An, U[still])
                Ap = np.concatenate([Ap, An], axis=1)
                bp = np.concatenate([bp, bn], axis=1)
                A_last[still] = An
                b_last[still] = bn
                n_lin[still] += 1
                lin_pt[still] = U[still]
            if restart.size:
                # one cut set per call: the restarted rows' m cuts are repeated to the others' count
                # (duplicate rows change neither the feasible set nor the solution)
                reps = Ap.shape[1] // m if still.size else 1
                Ar, br = np.tile(Ar, (1, reps, 1)), np.tile(br, (1, reps))
                Ap = np.concatenate([Ap, Ar]) if still.size else Ar
                bp = np.concatenate([bp, br]) if still.size else br
            pending = np.concatenate([still, restart])

        message = ""
        prow = np.concatenate(policy_rows) if policy_rows else pending[:0]
        if prow.size:
            ctx = InfeasibleContext(
                u_nom=Unom[prow], A=A_last[prow], b=b_last[prow], rows=prow, batch_size=B,
                reasons=policy_reasons,
            )
            out = self._policy(self, ctx)
            qp_s += out.qp_s
            Uout = np.minimum(np.maximum(np.asarray(out.u, dtype=np.float64).reshape(prow.size, n), self._lb), self._ub)
            bad = ~np.isfinite(Uout).all(axis=1)
            Uout[bad] = self.backup
            U[prow] = Uout
            status[prow] = out.status
            slack[prow] = out.slack
            active[:, prow] = np.asarray(out.active, dtype=bool).reshape(prow.size, m).T
            for r, s in zip(prow.tolist(), out.solver_status):
                if s is not None:
                    solver_status[r] = s
            message = f"policy {self.on_infeasible!r} for {prow.size} row(s): {policy_reasons[0]}; {out.message}"
            if over_budget:  # no more barrier calls once the budget is spent
                Hnext[:, prow] = np.nan
                message += "; h_next at the policy's commands not evaluated (time budget)"
            else:
                t = perf_counter()
                Hp = np.array([checked_next_batch(bar, obs, U) for bar in barriers]).reshape(m, B)
                barrier_s += perf_counter() - t
                Hnext[:, prow] = Hp[:, prow]

        self._last_batch_u = U.copy()
        counts = {s.value: int((status == s).sum()) for s in FilterStatus}
        summary = ", ".join(f"{k} {v}" for k, v in counts.items() if v)
        Margin = Hnext - Thr
        return BatchFilterResult(
            u=U,
            status=status,
            h_now={k: Hn[i] for i, k in enumerate(names)},
            h_next={k: Hnext[i] for i, k in enumerate(names)},
            margin={k: Margin[i] for i, k in enumerate(names)},
            active={k: active[i] for i, k in enumerate(names)},
            slack=slack,
            n_linearizations=n_lin,
            solver_status=solver_status,
            timings=FilterTimings(barrier_s, qp_s, perf_counter() - t_start),
            message=summary + (f"; {message}" if message else ""),
            clipped=clipped,
        )

    def _lin_batch(self, obs: Any, U: np.ndarray, m: int, B: int, n: int) -> tuple[np.ndarray, np.ndarray]:
        V = np.empty((m, B))
        G = np.empty((m, B, n))
        for i, bar in enumerate(self._barriers):
            V[i], G[i] = checked_linearize_batch(bar, obs, U)
        return V, G
