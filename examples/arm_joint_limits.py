"""A two-link planar arm kept inside its joint limits and its hand above the floor: a vector HOCBF of 4 rows
and a nonlinear HOCBF through forward kinematics.

Joint-space double integrator: state ``x = (q1, q2, q̇1, q̇2)`` [rad, rad,
rad/s, rad/s], command ``u = q̈`` [rad/s²] in the box ``|u_i| ≤ U_MAX``
(``f = (q̇, 0)``, ``g = [0; I]``). A PD controller drives the arm to a target
beyond a joint limit (``q1 < q1_min``), and the way there dips the hand below
the floor. Two :class:`~safefilter.barriers.ControlAffineBarrier` objects of
relative degree 2 (high-order CBFs ``ψ₁ = ḣ + α₁ h``, condition
``L_f ψ₁ + L_g ψ₁·u + α₂ ψ₁ ≥ 0``) filter it:

``joints`` — ONE vector barrier, ``rows=("q1_max", "q1_min", "q2_max", "q2_min")``
    ``h = (q1_max − q1, q1 − q1_min, q2_max − q2, q2 − q2_min)`` [rad]; results
    are keyed ``"joints[q1_max]"`` … Margin 0, and still **exact under a held
    command**: each row is a double integrator ``ḧ = ∓u_i``, integrated exactly
    over the hold. Under the weakest command the condition allows at a sample,
    ``h(t_k + τ)`` and ``ψ₁(t_k + τ)`` are linear in ``(h_k, ḣ_k)``, so they are
    ≥ 0 on the cone ``{h ≥ 0, ψ₁ ≥ 0}`` if they are on its two edges: on
    ``ψ₁ = 0`` (``ḣ_k = −α₁ h_k``) ``h(τ) = h_k (1 − α₁τ + α₁²τ²/2) > 0`` and
    ``ψ₁(τ) = h_k α₁³τ²/2 ≥ 0``; on ``h = 0, ḣ = 1`` ``h(τ) = τ − (α₁+α₂)τ²/2``
    and ``ψ₁(τ) = 1 − α₂τ − α₁(α₁+α₂)τ²/2``, ≥ 0 for τ ≤ dt when
    ``1 − α₂dt − α₁(α₁+α₂)dt²/2 ≥ 0`` and ``(α₁+α₂)dt ≤ 2`` (:func:`joints_exact`,
    checked by :func:`make_barriers`). A stronger command only raises both, so
    every row stays in the cone between samples, too.
``ee_height`` — the hand stays above the floor, ``h = y_ee(q) − Y_MIN`` [m]
    ``y_ee = l1 sin q1 + l2 sin(q1 + q2)`` written in torch: the Lie derivatives
    come by autograd through the forward kinematics. Margin 0: the condition is
    the continuous-time one, checked at the samples only. A sampled-data margin
    from a global Lipschitz bound (:func:`ee_margin_bound`) is far too large
    here (at rest it would keep the hand ``margin / (α₁α₂)`` above the floor,
    more than the arm can reach), so this barrier has **no inter-sample
    guarantee**; the run measures ``h`` on the fine integration grid.

Run::

    python examples/arm_joint_limits.py            # prints a summary
    python examples/arm_joint_limits.py --out out  # also writes out/arm_joint_limits.png
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from safefilter import ControlAffineBarrier, SafetyFilter
from safefilter.barriers import sampled_data_margin
from safefilter.loop.integrate import rk4_hold

L1, L2 = 1.0, 0.8  # link lengths [m]
Q_MIN = (-1.0, -2.0)  # joint limits [rad]
Q_MAX = (1.5, 2.2)
Y_MIN = -1.2  # the floor, below the shoulder [m] (L1 < |Y_MIN|: only the hand can reach it)
Q_START = (-0.2, -1.8)  # [rad], at rest
Q_TARGET = (-1.6, 1.0)  # PD target [rad]: beyond q1_min
U_MAX = 5.0  # [rad/s²] per joint
KP, KD = 4.0, 4.0  # PD gains [1/s², 1/s] (critically damped)
ALPHA = (2.0, 2.0)  # α₁, α₂ [1/s] of both barriers
DT = 0.02  # control period [s]
SUBSTEPS = 10  # RK4 steps per period
V_JOINT = 3.0  # joint-speed bound [rad/s] used only by ee_margin_bound
SETTLE_TOL = 0.02  # settled: within this distance [rad] of the goal, below this speed [rad/s]
ROWS = ("q1_max", "q1_min", "q2_max", "q2_min")

_G = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])


@dataclass
class ArmRun:
    """One closed-loop run, filtered or not.

    Attributes
    ----------
    t : ndarray, shape (T + 1,)
        Times of the fine (integration) grid [s].
    states : ndarray, shape (T + 1, 4)
        States on the fine grid [rad, rad, rad/s, rad/s].
    h : ndarray, shape (T + 1, 5)
        The barrier rows on the fine grid: ``ROWS`` [rad], then ``ee_height`` [m].
    commands, nominal : ndarray, shape (K, 2)
        Applied and nominal joint accelerations per control period [rad/s²].
    statuses : list of str
        Filter status per control period (empty without a filter).
    filter_s : ndarray, shape (K,)
        ``FilterResult.timings.total_s`` of every call [s].
    result_keys : tuple of str
        Keys of the filter's result dicts (empty without a filter).
    active_counts : dict[str, int]
        Control periods in which each row was active in the QP.
    settle_time : float or None
        When the arm settled at :func:`goal` (None: not within the time limit) [s].
    """

    t: np.ndarray
    states: np.ndarray
    h: np.ndarray
    commands: np.ndarray
    nominal: np.ndarray
    statuses: list[str] = field(default_factory=list)
    filter_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    result_keys: tuple[str, ...] = ()
    active_counts: dict[str, int] = field(default_factory=dict)
    settle_time: float | None = None

    @property
    def min_h_joints(self) -> float:
        """Smallest joint-limit row along the continuous trajectory [rad]."""
        return float(self.h[:, :4].min())

    @property
    def min_h_ee(self) -> float:
        """Smallest hand height above the floor along the continuous trajectory [m]."""
        return float(self.h[:, 4].min())

    @property
    def mean_filter_ms(self) -> float:
        """Mean wall time of a filter call [ms] (NaN without a filter)."""
        return float(self.filter_s.mean() * 1e3) if self.filter_s.size else math.nan

    @property
    def median_filter_ms(self) -> float:
        """Median wall time of a filter call [ms] (NaN without a filter; the first call pays torch's
        one-off set-up, see the ``first`` in :func:`summary`)."""
        return float(np.median(self.filter_s) * 1e3) if self.filter_s.size else math.nan


# -- model -------------------------------------------------------------------------------------
def xdot(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """True dynamics ``(q̇, u)`` (numpy)."""
    return np.array([x[2], x[3], u[0], u[1]])


def forward_kinematics(q: np.ndarray) -> np.ndarray:
    """Elbow and hand positions of joint angles (..., 2): shape (..., 2, 2) [m]."""
    q1, s = q[..., 0], q[..., 0] + q[..., 1]
    elbow = np.stack([L1 * np.cos(q1), L1 * np.sin(q1)], -1)
    hand = elbow + np.stack([L2 * np.cos(s), L2 * np.sin(s)], -1)
    return np.stack([elbow, hand], -2)


def barrier_rows(states: np.ndarray) -> np.ndarray:
    """The five rows ``(q1_max − q1, q1 − q1_min, q2_max − q2, q2 − q2_min, y_ee − Y_MIN)`` of states (..., 4)."""
    q = states[..., :2]
    y = forward_kinematics(q)[..., 1, 1]
    return np.stack(
        [Q_MAX[0] - q[..., 0], q[..., 0] - Q_MIN[0], Q_MAX[1] - q[..., 1], q[..., 1] - Q_MIN[1], y - Y_MIN], -1
    )


def goal() -> np.ndarray:
    """Where the filtered arm should settle: the target clipped into the joint limits [rad]
    (the hand is above the floor there)."""
    return np.clip(np.asarray(Q_TARGET), Q_MIN, Q_MAX)


def pd_controller(x: np.ndarray) -> np.ndarray:
    """Nominal joint accelerations: PD to ``Q_TARGET``, clipped into the box. Ignores every limit."""
    return np.clip(KP * (np.asarray(Q_TARGET) - x[:2]) - KD * x[2:], -U_MAX, U_MAX)


# -- the barriers ------------------------------------------------------------------------------
def _f(x: torch.Tensor) -> torch.Tensor:
    return torch.cat([x[2:], torch.zeros(2, dtype=x.dtype)])


def _h_joints(x: torch.Tensor) -> torch.Tensor:
    q = x[:2]
    return torch.stack([Q_MAX[0] - q[0], q[0] - Q_MIN[0], Q_MAX[1] - q[1], q[1] - Q_MIN[1]])


def _h_ee(x: torch.Tensor) -> torch.Tensor:
    return L1 * torch.sin(x[0]) + L2 * torch.sin(x[0] + x[1]) - Y_MIN


def joints_exact(alpha: tuple[float, float], dt: float) -> bool:
    """Whether the joint rows stay invariant under a held command with margin 0 (module notes)."""
    a1, a2 = alpha
    return 1.0 - a2 * dt - a1 * (a1 + a2) * dt**2 / 2 >= 0.0 and (a1 + a2) * dt <= 2.0


def ee_margin_bound(alpha: tuple[float, float], dt: float, v_joint: float = V_JOINT) -> float:
    """The sampled-data margin of ``ee_height`` from a global Lipschitz bound [m/s²] (not used).

    The condition is ``c = l1 F(q1, q̇1, u1) + l2 F(s, ṡ, u1 + u2) − α₁α₂ Y_MIN`` with
    ``s = q1 + q2`` and ``F(θ, ω, v) = −ω² sin θ + (v + βω) cos θ + γ sin θ``
    (β = α₁ + α₂, γ = α₁α₂), so ``|∂F/∂θ| ≤ √(max(γ, ω²)² + (|v| + β|ω|)²)`` and
    ``|∂F/∂ω| ≤ √(4ω² + β²)``; bounded for ``|q̇_i| ≤ v_joint`` and the box, and
    multiplied by ``‖ẋ‖ ≤ √(‖q̇‖² + ‖u‖²)`` and ``dt``.
    """
    beta, gamma = alpha[0] + alpha[1], alpha[0] * alpha[1]

    def bounds(w: float, v: float) -> tuple[float, float]:
        return math.hypot(max(gamma, w * w), v + beta * w), math.hypot(2 * w, beta)

    a1, b1 = bounds(v_joint, U_MAX)
    a_s, b_s = bounds(2 * v_joint, 2 * U_MAX)
    lip = math.sqrt((L1 * a1 + L2 * a_s) ** 2 + (L2 * a_s) ** 2 + (L1 * b1 + L2 * b_s) ** 2 + (L2 * b_s) ** 2)
    return sampled_data_margin(dt, lip, math.sqrt(2 * v_joint**2 + 2 * U_MAX**2))


def make_barriers(alpha: tuple[float, float] = ALPHA, dt: float = DT) -> list[ControlAffineBarrier]:
    """``joints`` (a 4-row vector HOCBF) and ``ee_height`` (HOCBF through the forward kinematics)."""
    if not joints_exact(alpha, dt):
        raise ValueError(f"α = {alpha}, dt = {dt}: the joint rows are not invariant under a held command")
    joints = ControlAffineBarrier(
        h=_h_joints, f=_f, g=lambda x: _G, alpha=list(alpha), relative_degree=2, rows=ROWS, name="joints"
    )
    ee = ControlAffineBarrier(h=_h_ee, f=_f, g=lambda x: _G, alpha=list(alpha), relative_degree=2, name="ee_height")
    return [joints, ee]


def make_filter(alpha: tuple[float, float] = ALPHA, dt: float = DT) -> SafetyFilter:
    """The filter of this example: both barriers and the acceleration box."""
    return SafetyFilter(make_barriers(alpha, dt), [-U_MAX, -U_MAX], [U_MAX, U_MAX])


# -- the closed loop ---------------------------------------------------------------------------
def simulate(
    safety_filter: SafetyFilter | None = None, *, dt: float = DT, t_max: float = 6.0, substeps: int = SUBSTEPS
) -> ArmRun:
    """Run for ``t_max`` [s] (or until settled at :func:`goal`): each command, filtered when
    ``safety_filter`` is given (its observation is the state), is held for ``dt`` [s] while RK4
    integrates the true dynamics."""
    x = np.array([*Q_START, 0.0, 0.0])
    fine, commands, nominal, statuses, times = [x[None]], [], [], [], []
    keys: tuple[str, ...] = ()
    active: dict[str, int] = {}
    settle_time = None
    target = goal()
    for k in range(int(round(t_max / dt))):
        if np.linalg.norm(x[:2] - target) < SETTLE_TOL and np.linalg.norm(x[2:]) < SETTLE_TOL:
            settle_time = k * dt
            break
        u_nom = pd_controller(x)
        u = u_nom
        if safety_filter is not None:
            res = safety_filter.filter(u_nom, x)
            u, keys = res.u, tuple(res.h_now)
            statuses.append(res.status.value)
            times.append(res.timings.total_s)
            for key, is_active in res.active.items():
                active[key] = active.get(key, 0) + int(is_active)
        seg = rk4_hold(xdot, x, u, dt, substeps)
        fine.append(seg)
        commands.append(u)
        nominal.append(u_nom)
        x = seg[-1]
    states = np.concatenate(fine)
    return ArmRun(
        t=np.arange(states.shape[0]) * (dt / substeps),
        states=states,
        h=barrier_rows(states),
        commands=np.array(commands).reshape(-1, 2),
        nominal=np.array(nominal).reshape(-1, 2),
        statuses=statuses,
        filter_s=np.array(times),
        result_keys=keys,
        active_counts=active,
        settle_time=settle_time,
    )


def run(*, alpha: tuple[float, float] = ALPHA, dt: float = DT, t_max: float = 6.0) -> dict[str, ArmRun]:
    """Both runs: ``{"unfiltered": ..., "filtered": ...}``."""
    torch.set_num_threads(1)
    return {
        "unfiltered": simulate(None, dt=dt, t_max=t_max),
        "filtered": simulate(make_filter(alpha, dt), dt=dt, t_max=t_max),
    }


def plot_runs(runs: dict[str, ArmRun], path: Path) -> Path:
    """The hand's path with the arm at start and end (left), the joint-space path with the limits
    and the region below the floor (middle), every row of h over time (right), into a PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, axq, axh) = plt.subplots(1, 3, figsize=(15, 4.2))
    ax.axhspan(Y_MIN - 1.0, Y_MIN, color="tab:brown", alpha=0.3, label="floor")
    for (label, r), color in zip(runs.items(), ("tab:blue", "tab:orange")):
        pts = forward_kinematics(r.states[:, :2])
        ax.plot(pts[:, 1, 0], pts[:, 1, 1], color=color, label=f"hand, {label}")
        for i, ls in ((0, ":"), (-1, "-")):
            e, hnd = pts[i]
            ax.plot([0, e[0], hnd[0]], [0, e[1], hnd[1]], ls, color=color, marker="o", lw=2, alpha=0.6)
        axq.plot(r.states[:, 0], r.states[:, 1], color=color, label=label)
        for j, name in enumerate((*ROWS, "ee_height")):
            solid = label == "filtered"
            axh.plot(r.t, r.h[:, j], color=f"C{j + 2}", ls="-" if solid else ":", lw=1.2, label=name if solid else None)
    ax.set_aspect("equal")
    ax.set_xlim(-2.0, 2.0)
    ax.set_ylim(-2.0, 1.0)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="upper left", fontsize=7)
    ax.set_title("dotted: start, solid: end", fontsize=8)
    g1, g2 = np.meshgrid(np.linspace(-2.0, 2.0, 200), np.linspace(-3.0, 3.0, 200))
    y = forward_kinematics(np.stack([g1, g2], -1))[..., 1, 1]
    axq.contourf(g1, g2, y < Y_MIN, levels=[0.5, 1.5], colors=["tab:brown"], alpha=0.3)
    axq.add_patch(plt.Rectangle(Q_MIN, Q_MAX[0] - Q_MIN[0], Q_MAX[1] - Q_MIN[1], fill=False, label="joint limits"))
    axq.plot(*Q_TARGET, "k*", markersize=12, label="PD target")
    axq.set_xlabel("q1 [rad]")
    axq.set_ylabel("q2 [rad]  (shaded: hand below the floor)")
    axq.legend(loc="lower left", fontsize=7)
    axh.axhline(0.0, color="k", lw=0.8)
    axh.set_xlabel("t [s]")
    axh.set_ylabel("h [rad | m] (solid filtered, dotted unfiltered)")
    axh.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def summary(label: str, r: ArmRun) -> str:
    """One line per run."""
    settled = (
        f"settled at the clipped target after {r.settle_time:.2f} s" if r.settle_time is not None else "did not settle"
    )
    q = r.states[-1, :2]
    line = (
        f"{label:>10}: min joint h {r.min_h_joints:.4f} rad, min hand height above the floor {r.min_h_ee:.4f} m, "
        f"final q ({q[0]:.3f}, {q[1]:.3f}) rad, {settled}"
    )
    if r.statuses:
        counts = {s: r.statuses.count(s) for s in sorted(set(r.statuses))}
        line += f", statuses {counts}, active periods {r.active_counts}, filter call mean {r.mean_filter_ms:.2f} ms (median {r.median_filter_ms:.2f}, first {r.filter_s[0] * 1e3:.1f})"
    return line


def main(argv: list[str] | None = None) -> dict[str, ArmRun]:
    """Run both and print a summary; returns ``{"unfiltered": ..., "filtered": ...}``."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=None, help="folder for the PNG (none: no plot)")
    p.add_argument("--alpha", type=float, nargs=2, default=ALPHA, metavar=("A1", "A2"), help="α₁ α₂ [1/s]")
    p.add_argument("--dt", type=float, default=DT, help="control period [s]")
    p.add_argument("--t-max", type=float, default=6.0, help="simulated seconds per run")
    args = p.parse_args(argv)
    alpha = tuple(args.alpha)
    runs = run(alpha=alpha, dt=args.dt, t_max=args.t_max)
    for label, r in runs.items():
        print(summary(label, r))
    m = ee_margin_bound(alpha, args.dt)
    print(
        f"(a sampled-data margin for ee_height from a global Lipschitz bound would be {m:.1f} m/s²: "
        f"{m / (alpha[0] * alpha[1]):.2f} m of clearance at rest, the arm reaches {L1 + L2} m: not used)"
    )
    if args.out is not None:
        print("wrote", plot_runs(runs, args.out / "arm_joint_limits.png"))
    return runs


if __name__ == "__main__":
    main()
