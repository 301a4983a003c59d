"""The safety filter: barrier rows → QP → solve → verify → policy.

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
   outside the box, or violating its own rows: :mod:`safefilter.qp.validate`), a
   backend that raises or returns something else than a ``QPSolution``, a loop
   that did not converge, or an exhausted ``time_budget`` hands over to the
   infeasibility policy (:data:`INFEASIBILITY_POLICIES`): ``"brake"`` (the
   backup command — the paper pauses the robot —), ``"slack"`` (minimum-violation
   QP), ``"hold"`` (the last returned command) or ``"raise"``
   (:class:`InfeasibleError`). ``FilterResult.message`` says why and what the
   policy did; ``solver_status`` is the last status a QP solve returned
   (SOLVER_ERROR for a backend that raised; None when no QP was solved).
6. **Hard barriers stay hard.** Whatever a policy returns, the true condition
   of every barrier with ``relaxable = False`` (e.g. the
   :class:`~safefilter.barriers.WorkspaceBarrier` geofence) is checked at it; a
   command that breaks one becomes the backup command (``FALLBACK_BRAKE``, the
   message names the barrier and its margin). After an exhausted time budget
   the check cannot be made, so a policy's command other than the backup is
   replaced by the backup when the filter has hard barriers. (The backup itself
   may still break a hard barrier — nothing known is safer; the message says so.)

Time budget: ``time_budget`` [s] is soft. The elapsed time is checked before
every QP solve (the first one comes after the first linearization) and
before every re-linearization; once it is exceeded the policy decides, and no further
barrier call is made (``h_next`` and ``margin`` of the returned command are
NaN, the message says so). A barrier call or a solve in progress is not
interrupted, and a command that already passed (verified) is returned whatever
the time.

The returned command always lies in the box and is never NaN; ``FilterResult``
reports ``h_next`` and the margin at the command actually returned, whatever
the status. A fallback command is only as safe as the policy makes it.

Solvers: one backend instance per number of variables, kept alive between calls
(OSQP and Clarabel are updated, not set up anew); a backend whose declared
``max_variables`` is too small makes the filter refuse to build (:class:`ConfigError`);
``filter_batch`` solves with one vectorized call of a backend that declares ``batch``
(:mod:`safefilter.filter.solving`).

The loop of steps 4–5 is written once (:mod:`safefilter.filter.engine`) and
runs for one command and for batches alike.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from operator import mul
from time import perf_counter
from typing import Any

import numpy as np

from safefilter.barriers.base import Barrier, check_gamma
from safefilter.barriers.checked import (
    checked_begin_linearize_batch,
    checked_begin_linearize_with_now,
    checked_gradient,
    checked_h_now,
    checked_h_now_batch,
    checked_linearize,
    checked_next,
)
from safefilter.errors import BarrierError, ConfigError
from safefilter.filter.config import (
    check_backup,
    check_barriers,
    check_box,
    check_weights,
    prepare_command,
    prepare_commands,
)
from safefilter.filter.conflict import PendingConflict
from safefilter.filter.engine import BatchEvaluator, EngineRun, EngineSettings, SingleEvaluator, run_cuts
from safefilter.filter.exact import gather_rows, solve_rows, values_at
from safefilter.filter.per_row import PerRowBarrier, row_observations
from safefilter.filter.policies import INFEASIBILITY_POLICIES, CheckedOutcome, PolicyContext, pad_cuts
from safefilter.filter.results import BatchFilterResult, FilterResult, FilterStatus, FilterTimings
from safefilter.filter.solving import FilterSolver
from safefilter.qp.problem import QPStatus
from safefilter.validation import check_positive

__all__ = ["SafetyFilter"]

_LINEARIZE_AT = ("nominal", "last")
_ON_BARRIER_ERROR = ("raise", "brake")
_SLACK_POLICIES = ("slack", "slow")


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
        Key of :data:`~safefilter.filter.INFEASIBILITY_POLICIES`: ``"brake"``,
        ``"slack"``, ``"slow"`` (the slack QP inside a quarter of the box around the backup
        command: :func:`~safefilter.filter.policies.slow_policy`), ``"hold"``, ``"raise"``, or one
        added by ``register_policy``.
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
        [s] Soft per-call budget: once exceeded (checked before every QP and
        before every re-linearization) the policy decides and no further barrier
        call is made (see the module notes).
    restart_at_backup : bool
        When a QP is infeasible, linearize once at the backup command and, if it
        is safe, start again from there (see the module notes).
    solver_options : dict, optional
        Keyword arguments of the backend factory.
    on_barrier_error : {"raise", "brake"}
        What a barrier that raises or returns NaN / a wrong shape does to the call:
        ``"raise"`` (default: a :class:`~safefilter.errors.BarrierError` reaches the
        caller, who knows best whether the robot may go on) or ``"brake"`` (the backup
        command, status ``FALLBACK_BARRIER_ERROR``, the message names the barrier and the
        error, every ``h_now`` / ``h_next`` / margin NaN: nothing was verified).

    Raises
    ------
    ConfigError
        On any invalid argument (empty box, bad weights, unknown policy or
        solver option, a solver with too few variables, duplicate names ...).
    SolverNotFoundError
        If the solver's package is not installed.

    Examples
    --------
    >>> import numpy as np
    >>> from safefilter import FunctionBarrier, SafetyFilter
    >>> wall = FunctionBarrier(h_now=lambda x: 1.0 - x[0], h_next=lambda x, u: 1.0 - (x[0] + 0.1 * u[..., 0]),
    ...                        gamma=0.5, name="wall")
    >>> flt = SafetyFilter([wall], u_min=[-1.0, -1.0], u_max=[1.0, 1.0])
    >>> res = flt.filter([1.0, 0.2], obs=np.array([0.96, 0.0]))
    >>> res.status.value, res.u.round(6).tolist()       # at most 0.2 m/s towards the wall
    ('projected', [0.2, 0.2])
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
        on_barrier_error: str = "raise",
    ) -> None:
        self._barriers = check_barriers(barriers)
        # one QP row per scalar barrier, m per vector barrier; results are keyed by row
        self._rows = tuple(None if b.row_names is None else len(b.row_names) for b in self._barriers)
        self._names = tuple(key for b in self._barriers for key in b.row_keys)
        if len(set(self._names)) != len(self._names):
            raise ConfigError(f"the barriers' row keys must be unique, got {self._names}")
        self._vector = any(r is not None for r in self._rows)
        # every barrier exact (h_next affine in u): one QP on the exact rows, no cutting planes
        self._exact = bool(self._barriers) and all(getattr(b, "exact_rows", False) for b in self._barriers)
        self._gammas = tuple(check_gamma(b.gamma, b.name) for b in self._barriers)
        self._lb, self._ub = check_box(u_min, u_max)
        n = self._lb.shape[0]
        self.n = n
        self._W, self._weights_kind = check_weights(weights, n)
        if on_infeasible not in INFEASIBILITY_POLICIES:
            raise ConfigError(f"unknown on_infeasible {on_infeasible!r}; choose from {sorted(INFEASIBILITY_POLICIES)}")
        self.on_infeasible = on_infeasible
        self._policy = INFEASIBILITY_POLICIES[on_infeasible]
        if linearize_at not in _LINEARIZE_AT:
            raise ConfigError(f"linearize_at must be one of {_LINEARIZE_AT}, got {linearize_at!r}")
        self.linearize_at = linearize_at
        if (
            isinstance(max_relinearizations, bool)
            or not isinstance(max_relinearizations, (int, np.integer))
            or max_relinearizations < 0
        ):
            raise ConfigError(f"max_relinearizations must be an integer ≥ 0, got {max_relinearizations!r}")
        self.max_relinearizations = int(max_relinearizations)
        self.tol = check_positive(tol, "tol")
        self.slack_weight = check_positive(slack_weight, "slack_weight")
        self.time_budget = None if time_budget is None else check_positive(time_budget, "time_budget")
        self.backup = check_backup(backup, self._lb, self._ub)
        if not isinstance(restart_at_backup, bool):
            raise ConfigError(f"restart_at_backup must be True or False, got {restart_at_backup!r}")
        self.restart_at_backup = restart_at_backup
        if on_barrier_error not in _ON_BARRIER_ERROR:
            raise ConfigError(f"on_barrier_error must be one of {_ON_BARRIER_ERROR}, got {on_barrier_error!r}")
        self.on_barrier_error = on_barrier_error

        self.solver_name = solver
        slack = on_infeasible in _SLACK_POLICIES  # they solve a QP with one more variable
        self._solver = FilterSolver(solver, solver_options or {}, n + 1 if slack else n, slack=slack)
        self._settings = EngineSettings(
            P=np.ascontiguousarray(self._W),
            lb=self._lb,
            ub=self._ub,
            backup=self.backup,
            tol=self.tol,
            max_relinearizations=self.max_relinearizations,
            restart_at_backup=restart_at_backup,
            time_budget=self.time_budget,
        )
        self._relaxable = np.array(
            [bool(getattr(b, "relaxable", True)) for b in self._barriers for _ in b.row_keys], dtype=bool
        )
        self._hard = np.flatnonzero(~self._relaxable)
        # constant pieces of the single-command fast path (plain lists: no numpy round trip)
        self._shape = (n,)
        self._lb_list, self._ub_list = self._lb.tolist(), self._ub.tolist()
        self._at_nominal = linearize_at == "nominal"
        self._thr_factor = np.array([1.0 - g for b, g in zip(self._barriers, self._gammas) for _ in b.row_keys])
        self._thr_list = self._thr_factor.tolist()
        self._grad_shapes = tuple(self._shape if r is None else (r, n) for r in self._rows)
        self._clip_to_qp = self._weights_kind == "matrix"  # a clipped u_nom is not the projection then
        self._no_active = dict.fromkeys(self._names, False)
        self._W_cols = self._W.T.tolist()
        self._last_u: np.ndarray | None = None
        self._last_batch_u: np.ndarray | None = None

    # -- small properties -------------------------------------------------------------
    @property
    def barriers(self) -> tuple[Barrier, ...]:
        """The barriers, in row order."""
        return self._barriers

    @property
    def u_min(self) -> np.ndarray:
        """Lower corner of the actuator box, shape (n,)."""
        return self._lb.copy()

    @property
    def u_max(self) -> np.ndarray:
        """Upper corner of the actuator box, shape (n,)."""
        return self._ub.copy()

    @property
    def weights(self) -> np.ndarray:
        """The (n, n) weight matrix W of ``½‖u − ū‖²_W``."""
        return self._W.copy()

    def reset(self) -> None:
        """Forget the last returned command(s) (used by ``linearize_at="last"`` and ``"hold"``)."""
        self._last_u = None
        self._last_batch_u = None

    # -- one command ----------------------------------------------------------------------
    def filter(self, u_nom: Any, obs: Any) -> FilterResult:
        """Filter one command (see :meth:`_filter_one`; ``on_barrier_error`` decides what a failing
        barrier does)."""
        if self.on_barrier_error == "raise":
            return self._filter_one(u_nom, obs)
        t_start = perf_counter()
        try:
            return self._filter_one(u_nom, obs)
        except BarrierError as exc:
            _, ubar, clipped = prepare_command(u_nom, self._lb_list, self._ub_list)
            nan = [math.nan] * len(self._names)
            return self._finish(
                self.backup.copy(),
                FilterStatus.FALLBACK_BARRIER_ERROR,
                nan,
                nan,
                nan,
                dict(self._no_active),
                0.0,
                0,
                None,
                math.nan,
                0.0,
                t_start,
                f"{exc}; nothing verified: backup command",
                clipped,
            )

    def _filter_one(self, u_nom: Any, obs: Any) -> FilterResult:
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
            If a barrier raises or returns a non-finite or wrongly shaped value
            (with ``on_barrier_error="raise"``).
        InfeasibleError
            With ``on_infeasible="raise"`` when no verified command was found.
        """
        t_start = perf_counter()
        unom, ubar, clipped = prepare_command(u_nom, self._lb_list, self._ub_list)
        if self._exact:
            done = self._filter_exact(unom, ubar, clipped, obs, t_start)
            if done is not None:
                return done
        barriers = self._barriers
        ntol = -self.tol

        # h_now and h_next(ū); with linearize_at="nominal" the value comes from a lazy
        # linearization whose backward pass runs only if a QP is needed
        t = perf_counter()
        rows = self._rows
        if self._at_nominal or self._last_u is None:
            h_now, lazies = [], []
            for bar, r in zip(barriers, rows):
                hn, lz = checked_begin_linearize_with_now(bar, obs, ubar, r)
                h_now.append(hn)
                lazies.append(lz)
            h_bar = [lz.value for lz in lazies]
        else:
            h_now = [checked_h_now(bar, obs, r) for bar, r in zip(barriers, rows)]
            h_bar = [checked_next(bar, obs, ubar, r) for bar, r in zip(barriers, rows)]
            lazies = None
        if self._vector:  # flat lists of rows
            h_now, h_bar = _flat(h_now), _flat(h_bar)
        thr = [f * h for f, h in zip(self._thr_list, h_now)]
        barrier_s = perf_counter() - t

        if all(h - r >= ntol for h, r in zip(h_bar, thr)) and not (clipped and self._clip_to_qp):
            return self._passed(ubar, h_now, h_bar, thr, barrier_s, t_start, clipped)

        # the first linearization: at ū (the lazy gradients) or at the last command
        t = perf_counter()
        m = len(self._names)
        if lazies is not None:
            grads = [checked_gradient(bar, lz, shape) for bar, lz, shape in zip(barriers, lazies, self._grad_shapes)]
            U0, V0 = ubar, h_bar
        else:
            U0 = ubar if self._last_u is None else self._last_u
            lins = [checked_linearize(bar, obs, U0, r) for bar, r in zip(barriers, rows)]
            grads, V0 = [g for _, g in lins], [v for v, _ in lins]
            if self._vector:
                V0 = _flat(V0)
        G0 = np.concatenate([np.reshape(g, (-1, self.n)) for g in grads]) if self._vector and grads else np.array(grads)
        barrier_s += perf_counter() - t
        thr_v0 = np.array([thr, V0]).T  # (m, 2): the thresholds and the first values, one array
        thr_a = thr_v0[:, :1]
        ev = SingleEvaluator(barriers, obs, rows)
        if lazies is not None:  # h_next(ū) is known: no pass evaluates it again
            ev.remember(ubar, thr_v0[:, 1:])
        run = run_cuts(
            ev,
            self._solver,
            self._settings,
            -(unom @ self._W)[None, :],
            thr_a,
            U0[None, :],
            thr_v0[:, 1:],
            G0.reshape(m, 1, self.n),
            t_start,
            vectorized=False,
        )
        barrier_s += ev.seconds
        n_lin = int(run.n_lin[0])
        if run.projected[0]:
            return self._finish(
                run.U[0],
                FilterStatus.PROJECTED,
                h_now,
                run.h_next[:, 0].tolist(),
                thr,
                dict(zip(self._names, run.active[:, 0].tolist())),
                0.0,
                n_lin,
                run.solver_status[0],
                barrier_s,
                run.qp_s,
                t_start,
                "clipped into the box; projected" if clipped else "",
                clipped,
            )
        ev.seconds = 0.0
        last = None if self._last_u is None else self._last_u[None, :]
        pol = self._apply_policy(ev, run, np.zeros(1, dtype=np.int64), unom[None, :], thr_a, last, None)
        message = f"{run.reasons[0]}; {pol.message}"
        result = self._finish(
            pol.U[0],
            pol.status[0],
            h_now,
            pol.h_next[:, 0].tolist(),
            thr,
            dict(zip(self._names, pol.active[0].tolist())),
            float(pol.slack[0]),
            n_lin,
            pol.solver_status[0],
            barrier_s + ev.seconds,
            run.qp_s + pol.qp_s,
            t_start,
            message,
            clipped,
        )
        result._conflict = self._pending_conflicts(run)[0] if run.solver_status[0] is QPStatus.INFEASIBLE else None
        return result

    def _filter_exact(
        self, unom: np.ndarray, ubar: np.ndarray, clipped: bool, obs: Any, t_start: float
    ) -> FilterResult | None:
        """Every barrier gives exact affine rows ``h_next(u) = A u + c`` (:mod:`safefilter.filter.exact`):
        PASSED, or one QP whose answer is verified on the same rows (PROJECTED). None hands the call
        to the general path (the QP failed, the time budget is spent, or the answer does not verify),
        which then reaches the same rows again and applies the policy."""
        t = perf_counter()
        H, A, C = gather_rows(self._barriers, self._rows, obs, self.n)
        thr = [f * h for f, h in zip(self._thr_list, H)]
        barrier_s = perf_counter() - t
        ntol = -self.tol
        value = values_at(A, C, ubar.tolist())
        if all(v - r >= ntol for v, r in zip(value, thr)) and not (clipped and self._clip_to_qp):
            return self._passed(ubar, H, value, thr, barrier_s, t_start, clipped)
        if self.time_budget is not None and perf_counter() - t_start > self.time_budget:
            return None
        t = perf_counter()
        un = unom.tolist()
        q = [-sum(map(mul, col, un)) for col in self._W_cols]  # −Wᵀ u_nom (W symmetric), summed from 0
        settings = self._settings
        solved = solve_rows(self._solver, settings.P, q, A, C, thr, value, settings.lb, settings.ub, self.tol)
        qp_s = perf_counter() - t
        if solved is None:
            return None
        x, value, st, b = solved
        tol = self.tol
        active = {k: v - r <= tol * (1.0 + abs(bb)) for k, v, r, bb in zip(self._names, value, thr, b)}
        msg = "clipped into the box; projected" if clipped else ""
        return self._finish(
            np.array(x),
            FilterStatus.PROJECTED,
            H,
            value,
            thr,
            active,
            0.0,
            1,
            st,
            barrier_s,
            qp_s,
            t_start,
            msg,
            clipped,
        )

    def _pending_conflicts(self, run: EngineRun) -> list:
        """Per policy row of ``run``: the :class:`PendingConflict` of its cuts (every row of the
        last QP it was given), to be resolved when a result's ``conflict`` is read."""
        m, n = len(self._names), self.n
        cuts_A, cuts_b = pad_cuts(run.cuts, m, n)
        names = tuple(self._names[i % m] for i in range(cuts_A.shape[1]))
        return [PendingConflict(cuts_A[j], cuts_b[j], self._lb, self._ub, names) for j in range(cuts_A.shape[0])]

    def _passed(self, ubar, h_now, h_next, thr, barrier_s, t_start, clipped) -> FilterResult:
        """ū returned as it is: no QP, no gradient."""
        msg = "clipped into the box" if clipped else ""
        return self._finish(
            ubar,
            FilterStatus.PASSED,
            h_now,
            h_next,
            thr,
            self._no_active,
            0.0,
            0,
            None,
            barrier_s,
            0.0,
            t_start,
            msg,
            clipped,
        )

    def _finish(
        self,
        u,
        status,
        h_now,
        h_next,
        thr,
        active,
        slack,
        n_lin,
        solver_status,
        barrier_s,
        qp_s,
        t_start,
        message,
        clipped,
    ) -> FilterResult:
        names = self._names
        self._last_u = u
        return FilterResult(  # positional, in the order of the fields (cheaper than keywords)
            u.copy(),
            status,
            dict(zip(names, h_now)),
            dict(zip(names, h_next)),
            {k: h - r for k, h, r in zip(names, h_next, thr)},
            active,
            slack,
            n_lin,
            solver_status,
            FilterTimings(barrier_s, qp_s, perf_counter() - t_start),
            message,
            clipped,
        )

    # -- the policy, for one command or many ---------------------------------------------
    def _apply_policy(
        self,
        ev: SingleEvaluator | BatchEvaluator,
        run: EngineRun,
        rows: np.ndarray,
        Unom: np.ndarray,
        thr: np.ndarray,
        last_u: np.ndarray | None,
        batch_size: int | None,
    ) -> CheckedOutcome:
        """Run the policy for the engine's policy rows, then verify the hard barriers at its commands.

        ``rows`` (k,) are the caller's row indices of the engine's ``run.policy_rows``
        (``[0]`` for one command); ``Unom`` (k, n), ``thr`` (m, k).
        """
        local = np.asarray(run.policy_rows, dtype=np.int64)
        k, m, n = rows.size, len(self._names), self.n
        cuts_A, cuts_b = pad_cuts(run.cuts, m, n)
        ctx = PolicyContext(
            u_nom=Unom,
            A=cuts_A[:, cuts_A.shape[1] - m :],
            b=cuts_b[:, cuts_b.shape[1] - m :],
            cuts_A=cuts_A,
            cuts_b=cuts_b,
            rows=rows,
            batch_size=batch_size,
            reasons=list(run.reasons),
            backup=self.backup.copy(),
            last_u=last_u,
            weights=self._W.copy(),
            u_min=self._lb.copy(),
            u_max=self._ub.copy(),
            tol=self.tol,
            slack_weight=self.slack_weight,
            relaxable=self._relaxable.copy(),
            barrier_names=self._names,
            solve=self._solver.callback(vectorized=batch_size is not None),
        )
        out = self._policy(ctx)
        res = CheckedOutcome.of(out, k, m, n, self._lb, self._ub, self.backup, run.solver_status[local])
        if run.over_budget:  # no more barrier calls once the budget is spent
            res.h_next = np.full((m, k), np.nan)
            if self._hard.size:
                moved = (res.U != self.backup).any(axis=1)
                if moved.any():
                    res.brake(moved, self.backup)
                    res.message += (
                        f"; hard barrier(s) {[self._names[j] for j in self._hard]} cannot be verified "
                        f"(time budget): backup command for {int(moved.sum())} command(s)"
                    )
            res.message += "; h_next at the returned command not evaluated (time budget)"
            return res
        res.h_next = ev.evaluate(local, res.U)
        if self._hard.size:
            hard_margin = res.h_next[self._hard] - thr[self._hard]
            broken = (hard_margin < -self.tol).any(axis=0)
            if broken.any():
                worst = int(np.argmin(hard_margin.min(axis=0)))
                name = self._names[int(self._hard[np.argmin(hard_margin[:, worst])])]
                at_backup = (res.U[broken] == self.backup).all(axis=1).all()
                res.brake(broken, self.backup)
                res.h_next[:, broken] = ev.evaluate(local[broken], res.U[broken])
                res.message += (
                    f"; the policy's command breaks hard barrier {name!r} (margin "
                    f"{float(hard_margin[:, worst].min()):.3g}) for {int(broken.sum())} command(s): backup command"
                )
                still = (res.h_next[self._hard][:, broken] - thr[self._hard][:, broken] < -self.tol).any(axis=0)
                if still.any() or at_backup:
                    res.message += " (which breaks it too: no known command keeps it)"
        return res

    # -- many commands --------------------------------------------------------------------
    def filter_batch(self, u_nom: Any, obs: Any, *, obs_per_row: bool = False) -> BatchFilterResult:
        """Filter B commands at once (see :meth:`_filter_many`); with ``on_barrier_error="brake"``
        a failing barrier gives every row the backup command (one call serves them all).

        ``obs_per_row=True``: ``obs`` is a sequence of B observations and row ``i`` of the
        commands is filtered against ``obs[i]`` (B robots in B different worlds, e.g. the
        sub-environments of a vector env). Every barrier is then called once per row with that
        row's observation through its single-command methods (``h_now``, ``begin_linearize``,
        ``evaluate_next``, ``linearize``), so any barrier works, at the cost of B calls per
        barrier and pass instead of one; the results are those of :meth:`filter` on each row
        alone (``linearize_at`` and ``"hold"`` as for any batch)."""
        if self.on_barrier_error == "raise":
            return self._filter_many(u_nom, obs, obs_per_row)
        t_start = perf_counter()
        try:
            return self._filter_many(u_nom, obs, obs_per_row)
        except BarrierError as exc:
            Unom, _, clipped = prepare_commands(u_nom, self._lb, self._ub)
            self._last_batch_u = np.tile(self.backup, (Unom.shape[0], 1))
            return BatchFilterResult.nothing_verified(
                self._names,
                self._last_batch_u.copy(),
                clipped,
                f"{exc}; nothing verified: backup command",
                perf_counter() - t_start,
            )

    def _filter_many(self, u_nom: Any, obs: Any, obs_per_row: bool = False) -> BatchFilterResult:
        """Filter B commands at once (robots, or a planner's candidates).

        Same semantics as :meth:`filter` row by row, vectorized: each barrier is
        evaluated and linearized once per pass on the whole (B, n) batch
        (``linearize_batch`` / ``evaluate_next``), and the QPs of the rows that
        need one are solved together by a backend that declares ``batch``
        (≤ 3 variables: ``closed_form``; otherwise row by row with the filter's
        backend). The first linearization is always at ``ū`` (``linearize_at``
        applies to :meth:`filter` only). ``obs`` is shared by all rows: a barrier whose
        ``obs`` describes B robots pairs row ``i`` of the commands with robot ``i``
        and returns (B,) values. The ``"hold"`` policy holds the rows of the
        previous batch if it had the same B (else the backup command).

        Parameters
        ----------
        u_nom : array_like, shape (B, n)
        obs : Any
            Shared by all rows; with ``obs_per_row`` a sequence of B observations, one per row.
        obs_per_row : bool
            See :meth:`filter_batch`.

        Returns
        -------
        BatchFilterResult

        Raises
        ------
        InputError
            Bad commands, or with ``obs_per_row`` an ``obs`` that is not a sequence of B items.
        """
        t_start = perf_counter()
        Unom, Ubar, clipped = prepare_commands(u_nom, self._lb, self._ub)
        B, n = Ubar.shape
        barriers: Sequence[Any] = self._barriers
        names = self._names
        m = len(names)
        rows = self._rows
        if obs_per_row:
            obs = row_observations(obs, B)
            barriers = tuple(PerRowBarrier(bar, r) for bar, r in zip(barriers, rows))

        t = perf_counter()
        Hn = _stack_rows([checked_h_now_batch(bar, obs, B, r) for bar, r in zip(barriers, rows)], B)
        Thr = self._thr_factor[:, None] * Hn
        # values now, gradients (a backward pass) only if some row needs a QP
        lazies = [checked_begin_linearize_batch(bar, obs, Ubar, r) for bar, r in zip(barriers, rows)]
        V = _stack_rows([lz.value for lz in lazies], B)
        barrier_s = perf_counter() - t
        qp_s = 0.0

        U = Ubar.copy()
        Hnext = V.copy()
        code = np.zeros(B, dtype=np.intp)  # index into _FILTER_STATUSES: PASSED, or PROJECTED below
        policy_status: np.ndarray | None = None
        solver_status = np.full(B, None, dtype=object)
        n_lin = np.zeros(B, dtype=np.int64)
        slack = np.zeros(B)
        active = np.zeros((m, B), dtype=bool)
        message = ""
        conflicts: dict = {}

        passed = (V - Thr >= -self.tol).all(axis=0)
        if self._clip_to_qp:
            passed &= ~clipped
        pending = np.flatnonzero(~passed)
        if pending.size:
            # every row pending (the usual batch of a planner near an obstacle): views, not copies
            psel = _ALL if pending.size == B else pending
            t = perf_counter()
            G = _stack_rows(
                [
                    checked_gradient(bar, lz, (B, n) if r is None else (B, r, n))
                    for bar, lz, r in zip(barriers, lazies, rows)
                ],
                B,
                n,
            )
            barrier_s += perf_counter() - t
            del lazies  # frees the autograd graphs
            ev = BatchEvaluator(barriers, obs, Ubar, pending, rows)
            run = run_cuts(
                ev,
                self._solver,
                self._settings,
                -(Unom[psel] @ self._W),
                Thr[:, psel],
                Ubar[psel],
                V[:, psel],
                G[:, psel],
                t_start,
                vectorized=True,
            )
            qp_s += run.qp_s
            every = _count(run.projected) == pending.size
            done = psel if every else pending[run.projected]
            proj = _ALL if every else run.projected
            U[done] = run.U[proj]
            code[done] = _PROJECTED_CODE
            Hnext[:, done] = run.h_next[:, proj]
            active[:, done] = run.active[:, proj]
            solver_status[psel] = run.solver_status
            n_lin[psel] = run.n_lin
            if run.policy_rows:
                prow = pending[np.asarray(run.policy_rows, dtype=np.int64)]
                last = self._last_batch_u
                last_rows = last[prow].copy() if last is not None and last.shape[0] == B else None
                pol = self._apply_policy(ev, run, prow, Unom[prow], Thr[:, prow], last_rows, B)
                U[prow], Hnext[:, prow], active[:, prow] = pol.U, pol.h_next, pol.active.T
                policy_status = pol.status
                slack[prow] = pol.slack
                solver_status[prow] = pol.solver_status
                qp_s += pol.qp_s
                message = f"policy {self.on_infeasible!r} for {prow.size} row(s): {run.reasons[0]}; {pol.message}"
                infeasible = [j for j, i in enumerate(run.policy_rows) if run.solver_status[i] is QPStatus.INFEASIBLE]
                if infeasible:
                    kept = self._pending_conflicts(run)
                    conflicts = {int(prow[j]): kept[j] for j in infeasible}
            barrier_s += ev.seconds

        self._last_batch_u = U.copy()
        status = _FILTER_STATUSES[code]  # object array of FilterStatus, one per row
        counts = np.bincount(code, minlength=len(_FILTER_STATUSES))
        if policy_status is not None:  # the policy's rows (whatever it returned) replace their PASSED
            status[prow] = policy_status
            counts[0] -= prow.size
            counts += [_count(policy_status == fs) for fs in FilterStatus]
        summary = ", ".join(f"{fs.value} {v}" for fs, v in zip(FilterStatus, counts.tolist()) if v)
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
            _conflict=conflicts,
        )


_ALL = slice(None)
_count = np.count_nonzero
#: Every FilterStatus as an object array (``_FILTER_STATUSES[code]`` builds a status array from codes).
_FILTER_STATUSES = np.empty(len(FilterStatus), dtype=object)
_FILTER_STATUSES[:] = list(FilterStatus)
_PROJECTED_CODE = list(FilterStatus).index(FilterStatus.PROJECTED)


def _flat(values: list) -> list:
    """Per-barrier values (floats, or (r,) arrays of vector barriers) as one flat list of rows."""
    out: list = []
    for v in values:
        if type(v) is float:
            out.append(v)
        else:
            out.extend(np.asarray(v, dtype=np.float64).reshape(-1).tolist())
    return out


def _stack_rows(blocks: list, B: int, n: int | None = None) -> np.ndarray:
    """Per-barrier batch arrays — (B,) / (B, n) for a scalar barrier, (B, r) / (B, r, n) for a vector
    one — as one (M, B) / (M, B, n) array of rows."""
    tail = () if n is None else (n,)
    parts = []
    for a in blocks:
        a = np.asarray(a, dtype=np.float64)
        if a.shape == (B,) + tail:
            parts.append(a[None])
        else:  # (B, r, ...) → (r, B, ...)
            parts.append(np.moveaxis(a, 1, 0))
    if not parts:
        return np.empty((0, B) + tail)
    return np.concatenate(parts)
