"""Infeasibility policies: what the filter does when no verified command was found.

A policy is a function ``policy(ctx: PolicyContext) -> PolicyOutcome`` kept in the
registry :data:`INFEASIBILITY_POLICIES` (add one with :func:`register_policy`).
It sees only its :class:`PolicyContext` — the nominal commands, the linearized
rows, the backup and last commands, the metric, and a ``solve`` callback for
any QP it wants — never the filter itself.

Whatever a policy returns, the filter clips it into the box, replaces
non-finite rows by the backup command, and **verifies the true condition of
every hard barrier** (``relaxable = False``) at it: a command that breaks one
(or that cannot be checked, after the time budget) becomes the backup command,
status ``FALLBACK_BRAKE``, and the message says so.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from time import perf_counter

import numpy as np

from safefilter.errors import ConfigError, InfeasibleError
from safefilter.filter.results import FilterStatus

__all__ = [
    "PolicyContext",
    "PolicyOutcome",
    "CheckedOutcome",
    "pad_cuts",
    "Policy",
    "INFEASIBILITY_POLICIES",
    "register_policy",
]


SolveFn = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, list]]


@dataclass(slots=True)
class PolicyContext:
    """What a policy may use to decide for k commands the QP could not handle.

    Attributes
    ----------
    u_nom : ndarray, shape (k, n)
        The nominal commands (finite; possibly outside the box).
    A, b : ndarray, shapes (k, m, n) and (k, m)
        The latest linearization's rows ``A u ≥ b`` (row j: barrier j).
    cuts_A, cuts_b : ndarray, shapes (k, r, n) and (k, r)
        Every cut of the call (r = m·linearizations; cut i belongs to barrier ``i % m``).
    rows : ndarray of int, shape (k,)
        Row indices in the batch (``[0]`` for :meth:`SafetyFilter.filter`).
    batch_size : int or None
        B for :meth:`SafetyFilter.filter_batch`, None for a single call.
    reasons : list of str
        Why each command needs the policy.
    backup : ndarray, shape (n,)
        The filter's backup command (inside the box).
    last_u : ndarray (k, n) or None
        The last commands the filter returned for these rows (None when unknown).
    weights : ndarray, shape (n, n)
        The metric W of the projection ``½‖u − u_nom‖²_W``.
    u_min, u_max : ndarray, shape (n,)
        The actuator box.
    tol : float
        Tolerance of the margins.
    slack_weight : float
        ρ of the slack QP's ``½ρs²``.
    relaxable : ndarray of bool, shape (m,)
        Whether each barrier may be relaxed (False: a hard barrier).
    barrier_names : tuple of str
    solve : callable ``(P, q, A, b, lb, ub) -> (X, statuses)``
        Solves k QPs (q (k, nv), A (k, r, nv), b (k, r); P (nv, nv), lb, ub (nv,))
        with the filter's backend for nv variables; ``X`` (k, nv) has NaN rows
        where the answer is unusable (checked like every filter solve),
        ``statuses`` a list of k :class:`QPStatus`.
    """

    u_nom: np.ndarray
    A: np.ndarray
    b: np.ndarray
    cuts_A: np.ndarray
    cuts_b: np.ndarray
    rows: np.ndarray
    batch_size: int | None
    reasons: list
    backup: np.ndarray
    last_u: np.ndarray | None
    weights: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    tol: float
    slack_weight: float
    relaxable: np.ndarray
    barrier_names: tuple
    solve: SolveFn

    @property
    def k(self) -> int:
        """Number of commands."""
        return int(self.u_nom.shape[0])

    @property
    def m(self) -> int:
        """Number of barriers."""
        return int(self.A.shape[1])


@dataclass(slots=True)
class PolicyOutcome:
    """A policy's answer for the k commands of a :class:`PolicyContext`.

    Attributes
    ----------
    u : ndarray, shape (k, n)
        Commands (clipped into the box by the filter; non-finite rows become the backup).
    status : list of FilterStatus, length k
    message : str
        What the policy did.
    slack : ndarray (k,), optional
        Slack of a relaxed QP (default zeros).
    solver_status : list of (QPStatus or None), optional
        Status of the policy's own QP per command (default None: no QP).
    active : ndarray of bool (k, m), optional
        Active barrier rows of the policy's QP (default all False).
    qp_s : float
        Time the policy spent in QP solves [s].
    """

    u: np.ndarray
    status: list
    message: str
    slack: np.ndarray | None = None
    solver_status: list | None = None
    active: np.ndarray | None = None
    qp_s: float = 0.0


Policy = Callable[[PolicyContext], PolicyOutcome]


def _brake(ctx: PolicyContext) -> PolicyOutcome:
    """The backup command (the paper pauses the robot)."""
    return PolicyOutcome(
        u=np.tile(ctx.backup, (ctx.k, 1)),
        status=[FilterStatus.FALLBACK_BRAKE] * ctx.k,
        message="braking to the backup command",
    )


def _hold(ctx: PolicyContext) -> PolicyOutcome:
    """The last returned command(s), or the backup command when there is none."""
    if ctx.last_u is not None:
        u = np.array(ctx.last_u, dtype=np.float64)
        what = "holding the last command" if ctx.batch_size is None else "holding the last batch's commands"
    else:
        u = np.tile(ctx.backup, (ctx.k, 1))
        what = (
            "no last command yet: backup command"
            if ctx.batch_size is None
            else ("no last batch of this size: backup command")
        )
    return PolicyOutcome(u=u, status=[FilterStatus.FALLBACK_HOLD] * ctx.k, message=what)


def _raise(ctx: PolicyContext) -> PolicyOutcome:
    """:class:`~safefilter.errors.InfeasibleError`."""
    if ctx.batch_size is None:
        raise InfeasibleError(f"no safe command: {ctx.reasons[0]}")
    shown = "; ".join(f"row {r}: {why}" for r, why in zip(ctx.rows[:5].tolist(), ctx.reasons[:5]))
    more = f" (and {len(ctx.reasons) - 5} more)" if len(ctx.reasons) > 5 else ""
    raise InfeasibleError(f"no safe command for {len(ctx.reasons)} of {ctx.batch_size} rows: {shown}{more}")


def _slack(ctx: PolicyContext) -> PolicyOutcome:
    """Minimum-violation QP: one shared slack ``s ≥ 0`` on every relaxable barrier row.

    ``A u + s ≥ b`` on the latest linearization of the relaxable barriers, cost
    ``½‖u − u_nom‖²_W + ½·slack_weight·s²``; always feasible when every barrier
    is relaxable (the box is not empty). A hard barrier's rows carry no slack,
    and *every* cut of the call is kept for it (not only the latest
    linearization); when they cannot be met the answer is the backup command.
    """
    k, m, n = ctx.A.shape
    t = perf_counter()
    hard = ~np.asarray(ctx.relaxable, dtype=bool)
    if hard.any():
        cut_bar = np.arange(ctx.cuts_A.shape[1]) % m
        keep = hard[cut_bar]
        A_rows = np.concatenate([ctx.A[:, ~hard], ctx.cuts_A[:, keep]], axis=1)
        b_rows = np.concatenate([ctx.b[:, ~hard], ctx.cuts_b[:, keep]], axis=1)
        soft = np.concatenate([np.ones(int((~hard).sum())), np.zeros(int(keep.sum()))])
        owner = np.concatenate([np.flatnonzero(~hard), cut_bar[keep]])
    else:
        A_rows, b_rows, soft, owner = ctx.A, ctx.b, np.ones(m), np.arange(m)
    A_slack = np.concatenate([A_rows, np.broadcast_to(soft[None, :, None], (k, soft.size, 1))], axis=2)
    P = np.zeros((n + 1, n + 1))
    P[:n, :n] = ctx.weights
    P[n, n] = ctx.slack_weight
    q = np.concatenate([-ctx.u_nom @ ctx.weights, np.zeros((k, 1))], axis=1)
    lb, ub = np.append(ctx.u_min, 0.0), np.append(ctx.u_max, np.inf)
    X, statuses = ctx.solve(P, q, A_slack, b_rows, lb, ub)
    qp_s = perf_counter() - t
    ok = ~np.isnan(X[:, 0])
    u = np.where(ok[:, None], X[:, :n], ctx.backup)
    slack = np.where(ok, np.maximum(np.nan_to_num(X[:, n]), 0.0), 0.0)
    active = np.zeros((k, m), dtype=bool)
    if ok.any():
        res = np.einsum("kmn,kn->km", A_slack[ok], X[ok]) - b_rows[ok]
        tight = res <= ctx.tol * (1.0 + np.abs(b_rows[ok]))
        for j in range(m):
            active[ok, j] = tight[:, owner == j].any(axis=1)
    status = [FilterStatus.RELAXED if o else FilterStatus.FALLBACK_BRAKE for o in ok.tolist()]
    msg = "minimum-violation slack QP"
    if not ok.all():
        first = statuses[int(np.argmin(ok))]
        msg += f"; the slack QP failed for {int((~ok).sum())} command(s) ({first.value}): backup command"
    return PolicyOutcome(
        u=u, status=status, message=msg, slack=slack, solver_status=list(statuses), active=active, qp_s=qp_s
    )


SLOW_FRACTION = 0.25
"""Share of the box, measured from the backup command, that the ``"slow"`` policy keeps."""


def slow_policy(fraction: float = SLOW_FRACTION) -> Policy:
    """A policy that answers an infeasible step by slowing down: the minimum-violation QP of
    ``"slack"`` inside the box shrunk towards the backup command,
    ``backup + fraction · (box − backup)`` (with the backup at rest and a box of
    v ∈ [−0.8, 1] m/s, fraction 0.25 allows v ∈ [−0.2, 0.25] m/s). The violation of a
    linearization that is flat in u is smallest near ``u_nom``; the shrunk box keeps the
    answer no more aggressive than a quarter of the way from stopping to the box's edge.
    Status RELAXED, message "slowed: ..."; the backup command when the QP fails.

    Parameters
    ----------
    fraction : float
        In (0, 1]; 1 is the ``"slack"`` policy.
    """
    if isinstance(fraction, bool) or not isinstance(fraction, (int, float)) or not 0 < fraction <= 1:
        raise ConfigError(f"fraction must lie in (0, 1], got {fraction!r}")

    def _slow(ctx: PolicyContext) -> PolicyOutcome:
        lo = ctx.backup + fraction * (ctx.u_min - ctx.backup)
        hi = ctx.backup + fraction * (ctx.u_max - ctx.backup)
        shrunk = replace(ctx, u_min=np.minimum(lo, hi), u_max=np.maximum(lo, hi))
        out = _slack(shrunk)
        out.message = f"slowed: {out.message} inside {fraction:g} of the box around the backup command"
        return out

    _slow.__doc__ = f"Slow down: the slack QP inside {fraction:g} of the box around the backup command."
    return _slow


#: Registry of infeasibility policies: name → ``policy(PolicyContext) -> PolicyOutcome``.
INFEASIBILITY_POLICIES: dict[str, Policy] = {
    "brake": _brake,
    "slack": _slack,
    "hold": _hold,
    "raise": _raise,
    "slow": slow_policy(),
}


def register_policy(name: str, policy: Policy) -> None:
    """Add an infeasibility policy to :data:`INFEASIBILITY_POLICIES` (``on_infeasible=name``)."""
    if not isinstance(name, str) or not name:
        raise ConfigError(f"a policy needs a non-empty string name, got {name!r}")
    if not callable(policy):
        raise ConfigError(f"policy {name!r} must be callable")
    INFEASIBILITY_POLICIES[name] = policy


class CheckedOutcome:
    """A policy's outcome as the filter uses it: (k, n) commands in the box, never NaN, every
    field filled (the filter then verifies the hard barriers at it and may brake rows)."""

    __slots__ = ("U", "status", "slack", "solver_status", "active", "message", "qp_s", "h_next")

    def __init__(self, U, status, slack, solver_status, active, message, qp_s) -> None:
        self.U, self.status, self.slack, self.solver_status = U, status, slack, solver_status
        self.active, self.message, self.qp_s = active, message, qp_s
        self.h_next: np.ndarray = np.empty(0)

    @classmethod
    def of(cls, out: PolicyOutcome, k: int, m: int, n: int, lb, ub, backup, engine_status) -> CheckedOutcome:
        if not isinstance(out, PolicyOutcome):
            raise ConfigError(f"an infeasibility policy must return a PolicyOutcome, got {type(out).__name__}")
        U = np.minimum(np.maximum(np.asarray(out.u, dtype=np.float64).reshape(k, n), lb), ub)
        bad = ~np.isfinite(U).all(axis=1)
        U[bad] = backup  # a custom policy gone wrong: never return NaN
        status = np.empty(k, dtype=object)
        status[:] = list(out.status)
        slack = np.zeros(k) if out.slack is None else np.asarray(out.slack, dtype=np.float64).reshape(k)
        active = (
            np.zeros((k, m), dtype=bool) if out.active is None else np.asarray(out.active, dtype=bool).reshape(k, m)
        )
        own = [None] * k if out.solver_status is None else list(out.solver_status)
        solver_status = np.array(engine_status, dtype=object).reshape(k)
        for i, s in enumerate(own):
            if s is not None:
                solver_status[i] = s
        return cls(U, status, slack, solver_status, active, out.message, float(out.qp_s))

    def brake(self, rows: np.ndarray, backup: np.ndarray) -> None:
        """Replace the commands of ``rows`` (bool mask) by the backup command."""
        self.U[rows] = backup
        self.status[rows] = FilterStatus.FALLBACK_BRAKE
        self.slack[rows] = 0.0
        self.active[rows] = False


def pad_cuts(groups: list, m: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The policy rows' cuts, given in groups (A (g, r, n), b (g, r)), as one (k, r_max, n) / (k, r_max)
    array: a shorter group repeats its last block of m rows (duplicate cuts change neither the
    feasible set nor which barrier a cut belongs to)."""
    r = max((A.shape[1] for A, _ in groups), default=m)
    As, bs = [], []
    for A, b in groups:
        while A.shape[1] < r:
            A, b = np.concatenate([A, A[:, -m:]], axis=1), np.concatenate([b, b[:, -m:]], axis=1)
        As.append(A)
        bs.append(b)
    if not As:
        return np.zeros((0, r, n)), np.zeros((0, r))
    return np.concatenate(As), np.concatenate(bs)
