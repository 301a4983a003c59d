"""The ControlAffineBarrier examples: forward invariance over a simulated run.

Each example integrates the true continuous dynamics with RK4 (10 steps per
control period, the command held in between), so ``h`` is checked on the fine
grid, not only at the samples. The unfiltered run must violate the constraint
(so each test can fail), the filtered one must keep ``h ≥ 0`` and still get
where it was going, with every call verified (PASSED / PROJECTED, no fallback).

Tolerance ``TOL = 1e-6``: the filter accepts a condition within its ``tol``
(1e-6) and RK4's error on these smooth trajectories is far below it. Where the
example has an inter-sample guarantee (a sampled-data margin for the nonlinear
obstacle barriers; exactness under a held command for the linear rows — see
each module's notes), ``h ≥ −TOL`` is a guarantee; the arm's ``ee_height`` has
none (margin 0), and its check pins what this run does.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
TOL = 1e-6
VERIFIED = {"passed", "projected"}


def _load(name: str):
    """Import examples/<name>.py (registered in sys.modules: its dataclasses need that)."""
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def _in_box(commands: np.ndarray, lo, hi) -> bool:
    return bool((commands >= np.asarray(lo) - 1e-12).all() and (commands <= np.asarray(hi) + 1e-12).all())


def test_double_integrator_hocbf(tmp_path, capsys):
    ex = _load("double_integrator_hocbf")
    runs = ex.main(["--out", str(tmp_path)])
    free, safe = runs["unfiltered"], runs["filtered"]
    # unfiltered: the PD drives straight through the disc
    assert free.min_h < -0.5
    # filtered: h ≥ 0 and ψ₁ ≥ 0 along the whole continuous trajectory (sampled-data margin)
    assert safe.margin == pytest.approx(ex.margin_for(ex.ALPHA, ex.DT)) and safe.margin > 0
    assert safe.in_region  # the Lipschitz bound behind the margin held along the run
    assert safe.min_h >= -TOL and safe.min_psi1 >= -TOL
    # ... and it still reaches the goal (at rest), later than the unfiltered run
    assert safe.time_to_goal is not None and free.time_to_goal is not None
    assert safe.time_to_goal > free.time_to_goal
    assert np.linalg.norm(safe.states[-1, :2] - np.asarray(ex.GOAL)) < ex.GOAL_TOL
    assert set(safe.statuses) <= VERIFIED and "projected" in safe.statuses
    assert _in_box(safe.commands, [-ex.A_MAX] * 2, [ex.A_MAX] * 2)
    assert np.isfinite(safe.mean_filter_ms)
    assert (tmp_path / "double_integrator_hocbf.png").stat().st_size > 1000
    out = capsys.readouterr().out
    assert "ENTERS the disc" in out and "stays clear" in out


def test_double_integrator_rows_match_the_hand_derived_condition():
    """The margin's Lipschitz bound is derived from c(x, u); the barrier must compute that c."""
    ex = _load("double_integrator_hocbf")
    a1, a2 = 1.5, 3.0
    bar = ex.disc_barrier((a1, a2), margin=0.25)
    x = np.array([0.4, -0.7, 0.9, 0.3])
    h, A, c = bar.affine_rows(x)
    d, v = x[:2] - np.asarray(ex.CENTRE), x[2:]
    hv = d @ d - ex.RADIUS**2
    np.testing.assert_allclose(h, [hv])
    np.testing.assert_allclose(A, [2 * d])
    np.testing.assert_allclose(c, [2 * v @ v + 2 * (a1 + a2) * d @ v + a1 * a2 * hv - 0.25])


def test_unicycle_control_affine(tmp_path, capsys):
    ex = _load("unicycle_control_affine")
    runs = ex.main(["--out", str(tmp_path)])
    free, safe = runs["unfiltered"], runs["filtered"]
    # unfiltered: through the obstacle and over the speed limit
    assert free.min_h_rock < -0.2 and free.max_speed > ex.V_MAX + 0.3
    # filtered: all three constraints hold along the continuous trajectory
    assert safe.margin > 0 and safe.in_region
    assert safe.min_h_rock >= -TOL  # HOCBF + sampled-data margin
    assert safe.max_speed <= ex.V_MAX + TOL  # relative-degree-1 CBF, exact under a held command
    assert safe.min_speed >= -TOL  # discrete-time barrier, exact under a held command
    assert safe.time_to_goal is not None
    assert set(safe.statuses) <= VERIFIED and "projected" in safe.statuses
    # mixing: both CBFs and the discrete-time barrier in one filter, each keyed by its name
    assert safe.result_keys == ("rock", "speed", "no_reverse")
    rock, speed, no_reverse = ex.make_barriers()
    assert (rock.relative_degree, speed.relative_degree) == (2, 1) and not hasattr(no_reverse, "relative_degree")
    assert _in_box(safe.commands, [-ex.A_MAX, -ex.W_MAX], [ex.A_MAX, ex.W_MAX])
    assert (tmp_path / "unicycle_control_affine.png").stat().st_size > 1000
    out = capsys.readouterr().out
    assert "ENTERS the obstacle" in out and "stays clear" in out


def test_arm_joint_limits(tmp_path, capsys):
    ex = _load("arm_joint_limits")
    runs = ex.main(["--out", str(tmp_path)])
    free, safe = runs["unfiltered"], runs["filtered"]
    # unfiltered: the PD target lies beyond q1_min, and the way there puts the hand into the floor
    assert free.min_h_joints < -0.3 and free.min_h_ee < -0.2
    # filtered: every joint row ≥ 0 on the fine grid (exact under a held command: joints_exact) ...
    assert ex.joints_exact(ex.ALPHA, ex.DT)
    assert safe.min_h_joints >= -TOL
    # ... and the hand above the floor (margin 0: no inter-sample guarantee, this run's behaviour)
    assert safe.min_h_ee >= -TOL
    # it settles at the target clipped into the joint limits
    assert safe.settle_time is not None
    assert np.linalg.norm(safe.states[-1, :2] - ex.goal()) < ex.SETTLE_TOL
    assert set(safe.statuses) <= VERIFIED
    # one vector barrier of four rows keyed "joints[row]", and the nonlinear barrier; both acted
    assert safe.result_keys == ("joints[q1_max]", "joints[q1_min]", "joints[q2_max]", "joints[q2_min]", "ee_height")
    assert safe.active_counts["joints[q1_min]"] > 0 and safe.active_counts["ee_height"] > 0
    assert _in_box(safe.commands, [-ex.U_MAX] * 2, [ex.U_MAX] * 2)
    assert (tmp_path / "arm_joint_limits.png").stat().st_size > 1000
    assert "settled at the clipped target" in capsys.readouterr().out


def test_arm_refuses_a_period_where_the_joint_rows_are_not_exact():
    ex = _load("arm_joint_limits")
    assert not ex.joints_exact((2.0, 2.0), 0.5)
    with pytest.raises(ValueError, match="not invariant"):
        ex.make_barriers((2.0, 2.0), 0.5)
