"""A dynamic unicycle past an obstacle under a speed limit: CBFs of relative degree 2 and 1, and a
discrete-time barrier, in one filter.

State ``x = (px, py, θ, v)`` [m, m, rad, m/s], command ``u = (a, ω)``
[m/s², rad/s] in a box, dynamics ``ẋ = f(x) + g(x) u`` with
``f = (v cos θ, v sin θ, 0, 0)`` and ``g`` mapping ``a`` to ``v̇`` and ``ω`` to
``θ̇``. A go-to-goal controller heads for the goal through a disc and asks for
more than the speed limit. Three barriers filter it:

``rock`` (:class:`~safefilter.barriers.ControlAffineBarrier`, relative degree 2)
    ``h = ‖p − c‖² − r²`` [m²]; ``ḣ = 2v (p − c)·e`` (``e`` the heading) holds
    no command, so the high-order CBF ``ψ₁ = ḣ + α₁ h`` is built by autograd
    (``h`` and ``f`` in torch). Its row is
    ``L_g ψ₁ = (2 (p − c)·e, 2v (p − c)·e⊥)``: heading **straight at the centre**
    the ω-entry vanishes and only braking is left; the robot would stop in front
    of the disc (a deadlock, not a safety failure). The disc's centre is
    therefore placed ``0.2 m`` off the start→goal line, so steering always has
    authority on the way, and turning is made 10× cheaper than braking in the
    QP metric (``weights``). Sampled-data margin: :func:`rock_margin`, a
    Lipschitz bound of the condition over ``‖p − c‖ ≤ D_MAX``, ``0 ≤ v ≤ V_MAX``
    and the command box (the run records whether it stayed in that region:
    :attr:`UnicycleRun.in_region`), so ``h ≥ 0`` holds exactly along the
    continuous trajectory.
``speed`` (:class:`~safefilter.barriers.ControlAffineBarrier`, relative degree 1, numpy ``grad_h``)
    ``h = V_MAX − v`` [m/s], row ``−a + α (V_MAX − v) ≥ 0``. No margin needed:
    under a held command ``v`` is linear in time, so ``h(t_k + τ) =
    h_k − aτ ≥ h_k (1 − ατ) ≥ 0`` whenever ``α·dt ≤ 1``.
``no_reverse`` (:class:`~safefilter.barriers.FunctionBarrier`, discrete time)
    ``h = v`` [m/s] with ``h_next = v + dt·a`` (exact under a held command),
    ``h_next ≥ (1 − γ) h``. ``v`` is linear between samples, so it never
    becomes negative.

With the discrete-time barrier in the filter, the filter takes its general
path (the exact rows of the two CBFs are simply kept there).

Run::

    python examples/unicycle_control_affine.py            # prints a summary
    python examples/unicycle_control_affine.py --out out  # also writes out/unicycle_control_affine.png
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from safefilter import ControlAffineBarrier, FunctionBarrier, SafetyFilter
from safefilter.barriers import sampled_data_margin
from safefilter.loop.integrate import rk4_hold

START = (0.0, 0.0, 0.0, 0.0)  # px [m], py [m], θ [rad], v [m/s]: at rest, facing the goal
GOAL = (4.0, 0.0)  # [m]
CENTRE = (2.0, 0.2)  # [m]: 0.2 m off the start→goal line (see the module notes)
RADIUS = 0.6  # [m] obstacle + robot radius
V_MAX = 1.0  # speed limit [m/s]
V_CRUISE = 1.5  # speed the nominal controller asks for [m/s] (above the limit)
A_MAX, W_MAX = 2.0, 2.0  # command box |a| ≤ A_MAX [m/s²], |ω| ≤ W_MAX [rad/s]
ALPHA_ROCK = (2.0, 2.0)  # α₁, α₂ [1/s] of the obstacle's HOCBF
ALPHA_SPEED = 2.0  # [1/s]
GAMMA_REVERSE = 0.5  # γ of the discrete-time no-reverse barrier
WEIGHTS = (1.0, 0.1)  # QP metric on (a, ω): turning is cheaper than braking
DT = 0.02  # control period [s]
SUBSTEPS = 10  # RK4 steps per period
D_MAX = 2.2  # operating region of the margin: distance to the centre [m]
GOAL_TOL = 0.1  # [m]
K_D, K_V, K_W = 1.0, 2.0, 3.0  # nominal gains [1/s], [1/s], [1/s]

_G = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 1.0], [1.0, 0.0]])  # a → v̇, ω → θ̇


@dataclass
class UnicycleRun:
    """One closed-loop run, filtered or not.

    Attributes
    ----------
    t : ndarray, shape (T + 1,)
        Times of the fine (integration) grid [s].
    states : ndarray, shape (T + 1, 4)
        States on the fine grid [m, m, rad, m/s].
    h_rock : ndarray, shape (T + 1,)
        ``‖p − c‖² − r²`` on the fine grid [m²].
    commands, nominal : ndarray, shape (K, 2)
        Applied and nominal ``(a, ω)`` per control period.
    statuses : list of str
        Filter status per control period (empty without a filter).
    filter_s : ndarray, shape (K,)
        ``FilterResult.timings.total_s`` of every call [s].
    result_keys : tuple of str
        The keys of the filter's result dicts (empty without a filter).
    time_to_goal : float or None
        When the goal was reached [s] (None: not within the time limit).
    margin : float
        The rock barrier's margin [m²/s²].
    in_region : bool
        The run stayed within ``D_MAX`` of the centre (where the margin's bound holds).
    """

    t: np.ndarray
    states: np.ndarray
    h_rock: np.ndarray
    commands: np.ndarray
    nominal: np.ndarray
    statuses: list[str] = field(default_factory=list)
    filter_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    result_keys: tuple[str, ...] = ()
    time_to_goal: float | None = None
    margin: float = 0.0
    in_region: bool = True

    @property
    def min_h_rock(self) -> float:
        """Smallest ``h`` of the obstacle along the continuous trajectory [m²]."""
        return float(self.h_rock.min())

    @property
    def max_speed(self) -> float:
        """[m/s]"""
        return float(self.states[:, 3].max())

    @property
    def min_speed(self) -> float:
        """[m/s]"""
        return float(self.states[:, 3].min())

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
    """True dynamics (numpy)."""
    return np.array([x[3] * math.cos(x[2]), x[3] * math.sin(x[2]), u[1], u[0]])


def go_to_goal(x: np.ndarray) -> np.ndarray:
    """Nominal ``(a, ω)``: track ``min(K_D·distance, V_CRUISE)·max(cos e, 0)`` and turn by ``K_W·e``
    (``e`` the heading error), clipped into the box. Ignores the obstacle and the speed limit."""
    dx, dy = GOAL[0] - x[0], GOAL[1] - x[1]
    err = math.atan2(dy, dx) - x[2]
    err = math.atan2(math.sin(err), math.cos(err))
    v_des = min(K_D * math.hypot(dx, dy), V_CRUISE) * max(math.cos(err), 0.0)
    return np.clip([K_V * (v_des - x[3]), K_W * err], [-A_MAX, -W_MAX], [A_MAX, W_MAX])


# -- the barriers ------------------------------------------------------------------------------
def rock_lipschitz(alpha: tuple[float, float], *, d_max: float) -> float:
    """A Lipschitz constant in ``x`` of the obstacle's HOCBF condition.

    With ``d = p − c``, ``β = α₁ + α₂``, ``γ = α₁α₂`` the condition is
    ``c = 2v² + 2vω d·e⊥ + 2(a + βv) d·e + γ(‖d‖² − r²)``, so
    ``‖∂c/∂p‖ ≤ 2√((vω)² + (a + βv)²) + 2γ‖d‖``,
    ``|∂c/∂θ| ≤ 2‖d‖ √((vω)² + (a + βv)²)`` and ``|∂c/∂v| ≤ 4v + 2‖d‖ √(ω² + β²)``,
    bounded over ``‖d‖ ≤ d_max``, ``0 ≤ v ≤ V_MAX`` and the box.
    """
    beta, gamma = alpha[0] + alpha[1], alpha[0] * alpha[1]
    s = math.hypot(V_MAX * W_MAX, A_MAX + beta * V_MAX)
    dp = 2 * s + 2 * gamma * d_max
    dth = 2 * d_max * s
    dv = 4 * V_MAX + 2 * d_max * math.hypot(W_MAX, beta)
    return math.sqrt(dp**2 + dth**2 + dv**2)


def rock_margin(dt: float, alpha: tuple[float, float] = ALPHA_ROCK) -> float:
    """Sampled-data margin of the obstacle barrier [m²/s²]: ``‖ẋ‖ ≤ √(V_MAX² + W_MAX² + A_MAX²)``."""
    return sampled_data_margin(dt, rock_lipschitz(alpha, d_max=D_MAX), math.sqrt(V_MAX**2 + W_MAX**2 + A_MAX**2))


def _f_torch(x: torch.Tensor) -> torch.Tensor:
    zero = torch.zeros((), dtype=x.dtype)
    return torch.stack([x[3] * torch.cos(x[2]), x[3] * torch.sin(x[2]), zero, zero])


def _f_numpy(x: np.ndarray) -> np.ndarray:
    return np.array([x[3] * math.cos(x[2]), x[3] * math.sin(x[2]), 0.0, 0.0])


def make_barriers(*, dt: float = DT, sampled_margin: bool = True) -> list:
    """The three barriers of the module notes: ``rock`` (HOCBF), ``speed`` (CBF), ``no_reverse`` (discrete)."""
    c = torch.tensor(CENTRE, dtype=torch.float64)
    rock = ControlAffineBarrier(
        h=lambda x: ((x[:2] - c) ** 2).sum() - RADIUS**2,
        f=_f_torch,
        g=lambda x: _G,
        alpha=list(ALPHA_ROCK),
        relative_degree=2,
        margin=rock_margin(dt) if sampled_margin else 0.0,
        name="rock",
    )
    if ALPHA_SPEED * dt > 1.0:
        raise ValueError(f"the speed barrier is exact under a held command only for α·dt ≤ 1, got {ALPHA_SPEED * dt}")
    speed = ControlAffineBarrier(  # with grad_h every callable gets x as numpy
        h=lambda x: V_MAX - x[3],
        f=_f_numpy,
        g=lambda x: _G,
        grad_h=lambda x: np.array([0.0, 0.0, 0.0, -1.0]),
        alpha=ALPHA_SPEED,
        name="speed",
    )
    no_reverse = FunctionBarrier(
        h_now=lambda x: float(x[3]),
        h_next=lambda x, u: x[3] + dt * u[..., 0],
        gamma=GAMMA_REVERSE,
        name="no_reverse",
    )
    return [rock, speed, no_reverse]


def make_filter(*, dt: float = DT, sampled_margin: bool = True) -> SafetyFilter:
    """The filter of this example (turning 10× cheaper than braking)."""
    return SafetyFilter(
        make_barriers(dt=dt, sampled_margin=sampled_margin), [-A_MAX, -W_MAX], [A_MAX, W_MAX], weights=WEIGHTS
    )


# -- the closed loop ---------------------------------------------------------------------------
def simulate(
    safety_filter: SafetyFilter | None = None, *, dt: float = DT, t_max: float = 15.0, substeps: int = SUBSTEPS
) -> UnicycleRun:
    """Drive from ``START`` until within ``GOAL_TOL`` of the goal or ``t_max`` [s]; each command
    (filtered when ``safety_filter`` is given; its observation is the state) is held for ``dt`` [s]
    while RK4 integrates the true dynamics."""
    x = np.asarray(START, dtype=np.float64)
    fine, commands, nominal, statuses, times = [x[None]], [], [], [], []
    keys: tuple[str, ...] = ()
    time_to_goal = None
    for k in range(int(round(t_max / dt))):
        if math.hypot(x[0] - GOAL[0], x[1] - GOAL[1]) < GOAL_TOL:
            time_to_goal = k * dt
            break
        u_nom = go_to_goal(x)
        u = u_nom
        if safety_filter is not None:
            res = safety_filter.filter(u_nom, x)
            u, keys = res.u, tuple(res.h_now)
            statuses.append(res.status.value)
            times.append(res.timings.total_s)
        seg = rk4_hold(xdot, x, u, dt, substeps)
        fine.append(seg)
        commands.append(u)
        nominal.append(u_nom)
        x = seg[-1]
    states = np.concatenate(fine)
    dist = np.hypot(states[:, 0] - CENTRE[0], states[:, 1] - CENTRE[1])
    return UnicycleRun(
        t=np.arange(states.shape[0]) * (dt / substeps),
        states=states,
        h_rock=dist**2 - RADIUS**2,
        commands=np.array(commands).reshape(-1, 2),
        nominal=np.array(nominal).reshape(-1, 2),
        statuses=statuses,
        filter_s=np.array(times),
        result_keys=keys,
        time_to_goal=time_to_goal,
        margin=0.0 if safety_filter is None else float(safety_filter.barriers[0].margin),
        in_region=bool(dist.max() <= D_MAX),
    )


def run(*, dt: float = DT, t_max: float = 15.0, sampled_margin: bool = True) -> dict[str, UnicycleRun]:
    """Both drives: ``{"unfiltered": ..., "filtered": ...}``."""
    torch.set_num_threads(1)
    return {
        "unfiltered": simulate(None, dt=dt, t_max=t_max),
        "filtered": simulate(make_filter(dt=dt, sampled_margin=sampled_margin), dt=dt, t_max=t_max),
    }


def plot_runs(runs: dict[str, UnicycleRun], path: Path) -> Path:
    """Trajectories with the obstacle, ``h`` of the obstacle and the speed over time, into a PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, axh, axv) = plt.subplots(1, 3, figsize=(14, 3.8))
    ax.add_patch(plt.Circle(CENTRE, RADIUS, color="tab:red", alpha=0.3, label="obstacle (+ robot radius)"))
    for label, r in runs.items():
        ax.plot(r.states[:, 0], r.states[:, 1], label=f"{label} (min h {r.min_h_rock:.3f} m²)")
        axh.plot(r.t, r.h_rock, label=label)
        axv.plot(r.t, r.states[:, 3], label=label)
    ax.plot(*START[:2], "ko", label="start")
    ax.plot(*GOAL, "k*", markersize=12, label="goal")
    ax.set_aspect("equal")
    ax.set_ylim(-1.6, 1.6)
    ax.set_xlabel("px [m]")
    ax.set_ylabel("py [m]")
    ax.legend(loc="upper left", fontsize=7, ncol=2)
    axh.axhline(0.0, color="k", lw=0.8)
    axh.set_xlabel("t [s]")
    axh.set_ylabel("h_rock = ‖p − c‖² − r² [m²]")
    axh.legend(fontsize=8)
    axv.axhline(V_MAX, color="k", lw=0.8, ls="--", label="speed limit")
    axv.set_xlabel("t [s]")
    axv.set_ylabel("v [m/s]")
    axv.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def summary(label: str, r: UnicycleRun) -> str:
    """One line per run."""
    clear = "stays clear" if r.min_h_rock >= 0 else "ENTERS the obstacle"
    goal = f"goal after {r.time_to_goal:.2f} s" if r.time_to_goal is not None else "goal NOT reached"
    line = (
        f"{label:>10}: min h_rock {r.min_h_rock:.4f} m² ({clear}), speed {r.min_speed:.3f}…{r.max_speed:.3f} m/s "
        f"(limit {V_MAX}), {goal}"
    )
    if r.statuses:
        counts = {s: r.statuses.count(s) for s in sorted(set(r.statuses))}
        line += f", rock margin {r.margin:.3f} m²/s², statuses {counts}, filter call mean {r.mean_filter_ms:.2f} ms (median {r.median_filter_ms:.2f}, first {r.filter_s[0] * 1e3:.1f})"
        line += "" if r.in_region else " (LEFT the margin's region)"
    return line


def main(argv: list[str] | None = None) -> dict[str, UnicycleRun]:
    """Run both drives and print a summary; returns ``{"unfiltered": ..., "filtered": ...}``."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=None, help="folder for the PNG (none: no plot)")
    p.add_argument("--dt", type=float, default=DT, help="control period [s]")
    p.add_argument("--t-max", type=float, default=15.0, help="simulated seconds per drive")
    p.add_argument("--no-margin", action="store_true", help="obstacle: continuous-time condition (margin 0)")
    args = p.parse_args(argv)
    runs = run(dt=args.dt, t_max=args.t_max, sampled_margin=not args.no_margin)
    for label, r in runs.items():
        print(summary(label, r))
    if args.out is not None:
        print("wrote", plot_runs(runs, args.out / "unicycle_control_affine.png"))
    return runs


if __name__ == "__main__":
    main()
