"""What the filter returns: statuses, timings and results for one command or a batch."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from safefilter.filter.conflict import Conflict, PendingConflict
from safefilter.qp.problem import QPStatus

__all__ = ["FilterStatus", "FilterTimings", "FilterResult", "BatchFilterResult"]


class FilterStatus(enum.Enum):
    """What the filter did with a command."""

    PASSED = "passed"
    """``ū`` (``u_nom`` clipped into the box) already satisfied every condition; returned as is (no QP)."""
    PROJECTED = "projected"
    """A QP solution whose true (nonlinear) conditions were verified within ``tol``."""
    RELAXED = "relaxed"
    """The slack policy's minimum-violation QP answered; margins show any violation."""
    FALLBACK_BRAKE = "fallback_brake"
    """The backup command: policy ``"brake"``, the slack QP failed, or a policy's command
    broke a hard (non-relaxable) barrier."""
    FALLBACK_HOLD = "fallback_hold"
    """The last returned command (policy ``"hold"``)."""
    FALLBACK_BARRIER_ERROR = "fallback_barrier_error"
    """A barrier raised or returned NaN / a wrong shape and ``on_barrier_error="brake"``: the
    backup command, nothing verified (every h and margin NaN)."""


@dataclass(slots=True)
class FilterTimings:
    """Wall time of one filter call [s]."""

    barrier_s: float
    """In barrier calls (h_now, linearizations, checks)."""
    qp_s: float
    """In QP solves (the backend's ``solve``, policies' solves included)."""
    total_s: float
    """The whole call."""


def _short(x: float) -> str:
    """A number in a one-line summary: 4 significant digits, no ``-0``."""
    return f"{float(x) + 0.0:.4g}"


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
    conflict : Conflict or None
        When the last QP was infeasible: the barrier rows (and box sides) that cannot
        hold together, an irreducible infeasible subset of that QP's rows (None
        otherwise). Computed on first access (a few small LPs), so a control loop
        that never reads it never pays for it.

    ``str(result)`` is one line: status, ``u`` rounded, the smallest margin and the
    conflict if any (``"projected u=[0.2, 0.2] min margin 0"``); ``repr`` is the
    dataclass repr.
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
    _conflict: Conflict | PendingConflict | None = None

    @property
    def conflict(self) -> Conflict | None:
        """See the class notes (computed on first access)."""
        if isinstance(self._conflict, PendingConflict):
            self._conflict = self._conflict.resolve()
        return self._conflict

    @property
    def min_margin(self) -> float:
        """Smallest margin over the barriers (``inf`` without barriers)."""
        return min(self.margin.values(), default=math.inf)

    def __str__(self) -> str:
        """One line, e.g. ``fallback_brake u=[0, 0] min margin -0.05: infeasible: 'wall' conflicts with u[0] ≤ 1``."""
        u = ", ".join(_short(x) for x in np.asarray(self.u, dtype=np.float64).ravel())
        line = f"{self.status.value} u=[{u}] min margin {_short(self.min_margin)}"
        return line if self.conflict is None else f"{line}: {self.conflict}"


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
    conflict : ndarray of object, shape (B,)
        Per row, the :class:`Conflict` of its last QP when that was infeasible, else
        None (computed on first access).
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
    _conflict: dict | np.ndarray | None = None

    @property
    def conflict(self) -> np.ndarray:
        """See the class notes (computed on first access)."""
        if not isinstance(self._conflict, np.ndarray):
            out = np.full(self.u.shape[0], None, dtype=object)
            for i, pending in (self._conflict or {}).items():
                out[i] = pending.resolve()
            self._conflict = out
        return self._conflict

    @classmethod
    def nothing_verified(
        cls, names: tuple, U: np.ndarray, clipped: np.ndarray, message: str, seconds: float
    ) -> BatchFilterResult:
        """Every row got the command ``U[i]`` unverified (a barrier failed): status
        ``FALLBACK_BARRIER_ERROR``, every h and margin NaN."""
        B = U.shape[0]
        status = FilterStatus.FALLBACK_BARRIER_ERROR
        return cls(
            u=U,
            status=np.full(B, status, dtype=object),
            h_now={k: np.full(B, np.nan) for k in names},
            h_next={k: np.full(B, np.nan) for k in names},
            margin={k: np.full(B, np.nan) for k in names},
            active={k: np.zeros(B, dtype=bool) for k in names},
            slack=np.zeros(B),
            n_linearizations=np.zeros(B, dtype=np.int64),
            solver_status=np.full(B, None, dtype=object),
            timings=FilterTimings(math.nan, 0.0, seconds),
            message=f"{status.value} {B}; {message}",
            clipped=clipped,
        )
