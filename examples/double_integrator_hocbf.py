"""A planar double integrator kept out of a disc by a high-order CBF (relative degree 2).

The robot is a point mass: state ``x = (px, py, vx, vy)`` [m, m, m/s, m/s],
command ``u = (ax, ay)`` [m/s²] in the box ``|ax|, |ay| ≤ A_MAX``, dynamics
``ẋ = f(x) + g(x) u`` with ``f = (vx, vy, 0, 0)`` and ``g = [0; I]``. A PD
controller drives it to a goal behind a disc. The barrier
``h = ‖p − c‖² − r²`` [m²] is a position constraint: the command does not
appear in ``ḣ = 2 (p − c)·v``, so it has relative degree 2 and
:class:`~safefilter.barriers.ControlAffineBarrier` builds the high-order CBF
(by autograd)::

    ψ₁ = ḣ + α₁ h,     condition  L_f ψ₁ + L_g ψ₁ · u + α₂ ψ₁ ≥ margin.

Both sets ``{h ≥ 0}`` and ``{ψ₁ ≥ 0}`` stay forward invariant for the
continuous-time closed loop. The command here is held for ``DT`` seconds
(zero-order hold) and the true dynamics are integrated with RK4 in between, so
by default the condition is asked with the **sampled-data margin** of
:func:`~safefilter.barriers.sampled_data_margin`: ``L · ‖ẋ‖_max · dt`` with a
Lipschitz bound ``L`` of the condition in ``x`` (:func:`condition_lipschitz`)
over the operating region ``‖p − c‖ ≤ D_MAX``, ``‖v‖ ≤ V_MAX``. Then the
condition holds over every hold period and ``h ≥ 0`` holds *exactly* along the
continuous trajectory, as long as the run stays inside that region (the run
records whether it did: :attr:`DoubleIntegratorRun.in_region`). The price: a
constant margin also acts at rest, where the condition reads ``α₁α₂ h ≥ margin``,
so the robot keeps about ``margin / (α₁α₂)`` [m²] of extra ``h`` from the disc.
``--no-margin`` runs the plain continuous-time condition instead.

Run::

    python examples/double_integrator_hocbf.py            # prints a summary
    python examples/double_integrator_hocbf.py --out out  # also writes out/double_integrator_hocbf.png
    python examples/double_integrator_hocbf.py --alpha 2 4 --no-margin
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from safefilter import ControlAffineBarrier, SafetyFilter
from safefilter.barriers import sampled_data_margin
from safefilter.loop.integrate import rk4_hold

START = (0.0, 0.0, 0.0, 0.0)  # px [m], py [m], vx [m/s], vy [m/s]: at rest
GOAL = (5.0, 0.0)  # [m]
CENTRE = (2.5, 0.15)  # disc centre [m], slightly off the start→goal line (no symmetric deadlock)
RADIUS = 1.0  # [m]
A_MAX = 2.0  # [m/s²] per axis
KP, KD = 1.0, 2.0  # PD gains [1/s², 1/s] (critically damped)
ALPHA = (1.0, 2.0)  # α₁, α₂ [1/s] of the linear class-K functions α_i(s) = α_i·s
DT = 0.02  # control period [s]
SUBSTEPS = 10  # RK4 steps per control period
D_MAX = 3.0  # operating region of the margin: distance to the centre [m] ...
V_MAX = 1.5  # ... and speed [m/s]
GOAL_TOL = 0.05  # reached: within this distance [m] and below this speed [m/s]

_G = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])


@dataclass
class DoubleIntegratorRun:
    """One closed-loop run, filtered or not.

    Attributes
    ----------
    t : ndarray, shape (T + 1,)
        Times of the fine (integration) grid [s].
    states : ndarray, shape (T + 1, 4)
        States on the fine grid [m, m, m/s, m/s].
    h, psi1 : ndarray, shape (T + 1,)
        ``h`` [m²] and ``ψ₁ = ḣ + α₁ h`` [m²/s] on the fine grid.
    commands, nominal : ndarray, shape (K, 2)
        Applied and nominal commands per control period [m/s²].
    statuses : list of str
        Filter status per control period (empty without a filter).
    filter_s : ndarray, shape (K,)
        Wall time of every filter call (``FilterResult.timings.total_s``) [s].
    time_to_goal : float or None
        When the goal was reached [s] (None: not within the time limit).
    alpha : tuple of float
        α₁, α₂ [1/s] of the barrier (and of ``psi1``).
    margin : float
        The margin the barrier asked [m²/s²] (0 without a filter or with ``--no-margin``).
    in_region : bool
        The whole run stayed in ``‖p − c‖ ≤ D_MAX``, ``‖v‖ ≤ V_MAX`` (where the margin's bound holds).
    """

    t: np.ndarray
    states: np.ndarray
    h: np.ndarray
    psi1: np.ndarray
    commands: np.ndarray
    nominal: np.ndarray
    statuses: list[str] = field(default_factory=list)
    filter_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    time_to_goal: float | None = None
    alpha: tuple[float, float] = ALPHA
    margin: float = 0.0
    in_region: bool = True

    @property
    def min_h(self) -> float:
        """Smallest ``h`` along the continuous trajectory [m²]."""
        return float(self.h.min())

    @property
    def min_psi1(self) -> float:
        """Smallest ``ψ₁`` along the continuous trajectory [m²/s]."""
        return float(self.psi1.min())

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
    """True dynamics ``ẋ = f(x) + g(x) u`` (numpy)."""
    return np.array([x[2], x[3], u[0], u[1]])


def pd_controller(x: np.ndarray) -> np.ndarray:
    """Nominal command: PD to ``GOAL``, clipped into the box [m/s²]. Ignores the disc."""
    return np.clip(KP * (np.asarray(GOAL) - x[:2]) - KD * x[2:], -A_MAX, A_MAX)


def h_and_psi1(states: np.ndarray, alpha: tuple[float, float] = ALPHA) -> tuple[np.ndarray, np.ndarray]:
    """``h`` [m²] and ``ψ₁ = 2 (p − c)·v + α₁ h`` [m²/s] of states (..., 4)."""
    d = states[..., :2] - np.asarray(CENTRE)
    h = (d**2).sum(-1) - RADIUS**2
    return h, 2 * (d * states[..., 2:]).sum(-1) + alpha[0] * h


# -- the barrier -------------------------------------------------------------------------------
def condition_lipschitz(alpha: tuple[float, float], *, d_max: float, v_max: float, a_max: float) -> float:
    """A Lipschitz constant in ``x`` of the HOCBF condition over the operating region.

    The condition is ``c(x, u) = 2‖v‖² + 2(α₁+α₂) d·v + 2 d·u + α₁α₂ (‖d‖² − r²)``
    with ``d = p − c``; its gradient is ``∂c/∂p = 2(α₁+α₂) v + 2u + 2α₁α₂ d`` and
    ``∂c/∂v = 4v + 2(α₁+α₂) d``, bounded for ``‖d‖ ≤ d_max``, ``‖v‖ ≤ v_max``,
    ``|u_i| ≤ a_max``.

    Returns
    -------
    float
        L [m²/s² per unit of state].
    """
    a1, a2 = alpha
    u_max = a_max * math.sqrt(2.0)
    dp = 2 * (a1 + a2) * v_max + 2 * u_max + 2 * a1 * a2 * d_max
    dv = 4 * v_max + 2 * (a1 + a2) * d_max
    return math.hypot(dp, dv)


def margin_for(alpha: tuple[float, float], dt: float) -> float:
    """The sampled-data margin [m²/s²] over the region ``D_MAX``, ``V_MAX`` for period ``dt`` [s]."""
    lip = condition_lipschitz(alpha, d_max=D_MAX, v_max=V_MAX, a_max=A_MAX)
    return sampled_data_margin(dt, lip, math.hypot(V_MAX, A_MAX * math.sqrt(2.0)))  # ‖ẋ‖ ≤ ‖(v, u)‖


def disc_barrier(alpha: tuple[float, float] = ALPHA, margin: float = 0.0) -> ControlAffineBarrier:
    """The disc as a relative-degree-2 :class:`ControlAffineBarrier` (h and f in torch)."""
    c = torch.tensor(CENTRE, dtype=torch.float64)
    zeros = torch.zeros(2, dtype=torch.float64)
    return ControlAffineBarrier(
        h=lambda x: ((x[:2] - c) ** 2).sum() - RADIUS**2,
        f=lambda x: torch.cat([x[2:], zeros]),
        g=lambda x: _G,
        alpha=list(alpha),
        relative_degree=2,
        margin=margin,
        name="disc",
    )


def make_filter(alpha: tuple[float, float] = ALPHA, margin: float = 0.0) -> SafetyFilter:
    """The filter of this example: the disc barrier and the acceleration box."""
    return SafetyFilter([disc_barrier(alpha, margin)], [-A_MAX, -A_MAX], [A_MAX, A_MAX])


# -- the closed loop ---------------------------------------------------------------------------
def simulate(
    safety_filter: SafetyFilter | None = None,
    *,
    alpha: tuple[float, float] = ALPHA,
    dt: float = DT,
    t_max: float = 20.0,
    substeps: int = SUBSTEPS,
    controller: Callable[[np.ndarray], np.ndarray] = pd_controller,
) -> DoubleIntegratorRun:
    """Drive from ``START`` until the goal is reached or ``t_max`` [s] has passed.

    Every ``dt`` [s] the nominal command is filtered (if ``safety_filter`` is
    given; its observation is the state) and held while RK4 integrates the true
    dynamics with ``substeps`` steps.
    """
    x = np.asarray(START, dtype=np.float64)
    fine, commands, nominal, statuses, times = [x[None]], [], [], [], []
    time_to_goal = None
    goal = np.asarray(GOAL)
    for k in range(int(round(t_max / dt))):
        if np.linalg.norm(x[:2] - goal) < GOAL_TOL and np.linalg.norm(x[2:]) < GOAL_TOL:
            time_to_goal = k * dt
            break
        u_nom = controller(x)
        u = u_nom
        if safety_filter is not None:
            res = safety_filter.filter(u_nom, x)
            u = res.u
            statuses.append(res.status.value)
            times.append(res.timings.total_s)
        seg = rk4_hold(xdot, x, u, dt, substeps)
        fine.append(seg)
        commands.append(u)
        nominal.append(u_nom)
        x = seg[-1]
    states = np.concatenate(fine)
    h, psi1 = h_and_psi1(states, alpha)
    dist = np.linalg.norm(states[:, :2] - np.asarray(CENTRE), axis=1)
    margin = 0.0 if safety_filter is None else float(safety_filter.barriers[0].margin)
    return DoubleIntegratorRun(
        t=np.arange(states.shape[0]) * (dt / substeps),
        states=states,
        h=h,
        psi1=psi1,
        commands=np.array(commands).reshape(-1, 2),
        nominal=np.array(nominal).reshape(-1, 2),
        statuses=statuses,
        filter_s=np.array(times),
        time_to_goal=time_to_goal,
        alpha=tuple(alpha),
        margin=margin,
        in_region=bool(dist.max() <= D_MAX and np.linalg.norm(states[:, 2:], axis=1).max() <= V_MAX),
    )


def run(
    *, alpha: tuple[float, float] = ALPHA, dt: float = DT, t_max: float = 20.0, sampled_margin: bool = True
) -> dict[str, DoubleIntegratorRun]:
    """Both drives: ``{"unfiltered": ..., "filtered": ...}``; the filter asks the sampled-data
    margin of :func:`margin_for` unless ``sampled_margin`` is False."""
    torch.set_num_threads(1)
    margin = margin_for(alpha, dt) if sampled_margin else 0.0
    return {
        "unfiltered": simulate(None, alpha=alpha, dt=dt, t_max=t_max),
        "filtered": simulate(make_filter(alpha, margin), alpha=alpha, dt=dt, t_max=t_max),
    }


def plot_runs(runs: dict[str, DoubleIntegratorRun], path: Path) -> Path:
    """Trajectories with the disc (left) and ``h`` over time (right) into a PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, axh) = plt.subplots(1, 2, figsize=(11, 3.8))
    ax.add_patch(plt.Circle(CENTRE, RADIUS, color="tab:red", alpha=0.3, label="disc"))
    safe = runs.get("filtered")
    if safe is not None and safe.margin > 0:  # at rest the margin keeps α₁α₂ h ≥ margin
        r_rest = math.sqrt(RADIUS**2 + safe.margin / (safe.alpha[0] * safe.alpha[1]))
        ax.add_patch(plt.Circle(CENTRE, r_rest, fill=False, ls="--", color="tab:red", label="h = margin / (α₁α₂)"))
    for label, r in runs.items():
        ax.plot(r.states[:, 0], r.states[:, 1], label=f"{label} (min h {r.min_h:.3f} m²)")
        axh.plot(r.t, r.h, label=label)
    ax.plot(*START[:2], "ko", label="start")
    ax.plot(*GOAL, "k*", markersize=12, label="goal")
    ax.set_aspect("equal")
    ax.set_xlabel("px [m]")
    ax.set_ylabel("py [m]")
    ax.legend(loc="upper left", fontsize=8)
    axh.axhline(0.0, color="k", lw=0.8)
    axh.set_xlabel("t [s]")
    axh.set_ylabel("h = ‖p − c‖² − r² [m²]")
    axh.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def summary(label: str, r: DoubleIntegratorRun) -> str:
    """One line per run."""
    clear = "stays clear" if r.min_h >= 0 else "ENTERS the disc"
    goal = f"goal after {r.time_to_goal:.2f} s" if r.time_to_goal is not None else "goal NOT reached"
    line = f"{label:>10}: min h {r.min_h:.4f} m² ({clear}), min ψ₁ {r.min_psi1:.4f} m²/s, {goal}"
    if r.statuses:
        counts = {s: r.statuses.count(s) for s in sorted(set(r.statuses))}
        line += f", margin {r.margin:.3f} m²/s², statuses {counts}, filter call mean {r.mean_filter_ms:.2f} ms (median {r.median_filter_ms:.2f}, first {r.filter_s[0] * 1e3:.1f})"
        line += "" if r.in_region else " (LEFT the margin's region)"
    return line


def main(argv: list[str] | None = None) -> dict[str, DoubleIntegratorRun]:
    """Run both drives and print a summary; returns ``{"unfiltered": ..., "filtered": ...}``."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=None, help="folder for the PNG (none: no plot)")
    p.add_argument("--alpha", type=float, nargs=2, default=ALPHA, metavar=("A1", "A2"), help="α₁ α₂ [1/s]")
    p.add_argument("--dt", type=float, default=DT, help="control period [s]")
    p.add_argument("--t-max", type=float, default=20.0, help="simulated seconds per drive")
    p.add_argument("--no-margin", action="store_true", help="continuous-time condition (margin 0)")
    args = p.parse_args(argv)
    runs = run(alpha=tuple(args.alpha), dt=args.dt, t_max=args.t_max, sampled_margin=not args.no_margin)
    for label, r in runs.items():
        print(summary(label, r))
    if args.out is not None:
        print("wrote", plot_runs(runs, args.out / "double_integrator_hocbf.png"))
    return runs


if __name__ == "__main__":
    main()
