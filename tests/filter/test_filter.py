"""SafetyFilter: exact answers where known, properties (hypothesis), policies, errors, batches."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog, nnls

from safefilter import (
    BarrierError,
    ConfigError,
    FilterStatus,
    FunctionBarrier,
    InfeasibleError,
    InputError,
    SafetyFilter,
    SolverNotFoundError,
    UnicycleCircleBarrier,
)
from safefilter.barriers import GradientBarrier, Linearization
from safefilter.filter import INFEASIBILITY_POLICIES
from safefilter.qp import QPSolution, QPStatus, available_solvers
from safefilter.qp.registry import SOLVERS, register_solver

SOLVER_NAMES = available_solvers()
GENERAL_SOLVERS = [s for s in SOLVER_NAMES if s != "closed_form"]
# Exact backends agree to rounding, OSQP (polished) to its tolerances. The interior-point
# backends (Clarabel, and cvxpy through Clarabel) lose accuracy on degenerate QPs — a
# constraint active with a zero multiplier, e.g. u_nom exactly on a row's boundary — where
# hypothesis found errors of 5e-5 at their default tolerances; hence the looser bound.
ATOL = {"closed_form": 1e-9, "osqp": 2e-6}


def atol(solver: str) -> float:
    return ATOL.get(solver, 1e-4)


# ---------------------------------------------------------------------------- barriers
class Affine(GradientBarrier):
    """h_next(u) = a·u + c, h_now = h0 (obs unused); own numpy gradient. Condition:
    a·u ≥ (1 − γ) h0 − c."""

    def __init__(self, a, c, h0, *, gamma=0.5, name="affine"):
        super().__init__(name=name, gamma=gamma)
        self.a = np.asarray(a, dtype=np.float64)
        self.c = float(c)
        self.h0 = float(h0)

    def h_now(self, obs):
        return self.h0

    def h_next(self, obs, u):
        return u @ torch.as_tensor(self.a, dtype=u.dtype) + self.c

    def linearize(self, obs, u0):
        return Linearization(float(self.a @ u0) + self.c, self.a.copy())

    def evaluate_next(self, obs, u):
        return u @ self.a + self.c

    def linearize_batch(self, obs, U0):
        return U0 @ self.a + self.c, np.tile(self.a, (U0.shape[0], 1))

    @property
    def bound(self) -> float:
        """The condition is a·u ≥ bound."""
        return (1 - self.gamma) * self.h0 - self.c


def stay_in_disk(center, radius, *, dt=0.5, gamma=0.5, name="geofence"):
    """Point robot p' = p + dt·u must stay inside a disk (obs = p): h = r² − ‖p' − c‖².
    Concave in u, so every linearization overestimates h and the filter has to re-linearize."""
    c = torch.as_tensor(np.asarray(center, dtype=np.float64))
    return FunctionBarrier(
        h_now=lambda p: radius**2 - float(np.sum((np.asarray(p) - center) ** 2)),
        h_next=lambda p, u: radius**2 - ((torch.as_tensor(p, dtype=u.dtype) + dt * u - c) ** 2).sum(-1),
        gamma=gamma,
        name=name,
    )


def halfplane_projection(u, a, bound, W=None):
    """Exact W-projection of u onto {a·x ≥ bound} (no box)."""
    Winv = np.eye(len(u)) if W is None else np.linalg.inv(W)
    lam = max(0.0, bound - a @ u) / (a @ Winv @ a)
    return u + lam * (Winv @ a)


def kkt_residual(x, ubar, W, A, b, lb, ub, act_tol=1e-7):
    """Optimality check of x for min ½‖x − ū‖²_W s.t. A x ≥ b, lb ≤ x ≤ ub, independent of
    every solver: the multipliers of the active constraints by NNLS, and the stationarity
    residual (0 at the optimum)."""
    normals = [A[i] for i in range(len(b)) if A[i] @ x - b[i] <= act_tol * (1 + abs(b[i]))]
    n = len(x)
    for j in range(n):
        e = np.zeros(n)
        e[j] = 1.0
        if x[j] <= lb[j] + act_tol:
            normals.append(e)
        if x[j] >= ub[j] - act_tol:
            normals.append(-e)
    grad = W @ (x - ubar)
    if not normals:
        return float(np.linalg.norm(grad))
    _, res = nnls(np.array(normals).T, grad)
    return float(res)


# ---------------------------------------------------------------------------- strategies
coord = st.floats(-2.0, 2.0, allow_nan=False, allow_infinity=False)
normal = st.tuples(coord, coord).filter(lambda a: math.hypot(*a) > 0.1)
BIG = [-100.0, -100.0], [100.0, 100.0]


@pytest.fixture(params=SOLVER_NAMES)
def solver(request):
    return request.param


# ---------------------------------------------------------------------------- passing
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(normal, coord, coord, st.tuples(coord, coord))
def test_safe_nominal_passes_unchanged(solver, a, c, h0, u):
    bar = Affine(a, c, h0)
    u = np.array(u)
    if bar.evaluate_next(None, u) - (1 - bar.gamma) * h0 < 0:
        u = halfplane_projection(u, bar.a, bar.bound + 0.1)  # make it strictly safe
    flt = SafetyFilter([bar], *BIG, solver=solver)
    res = flt.filter(u, None)
    assert res.status is FilterStatus.PASSED
    assert res.u.tolist() == u.tolist()
    assert res.solver_status is None and res.timings.qp_s == 0.0
    assert res.margin["affine"] >= 0 and not res.active["affine"]


# ---------------------------------------------------------------------------- exact answers
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(normal, coord, coord, st.tuples(coord, coord))
def test_halfplane_projection_is_exact(solver, a, c, h0, u):
    bar = Affine(a, c, h0)
    u = np.array(u)
    flt = SafetyFilter([bar], *BIG, solver=solver)
    res = flt.filter(u, None)
    expected = halfplane_projection(u, bar.a, bar.bound)
    np.testing.assert_allclose(res.u, expected, atol=atol(solver), rtol=0)
    if res.status is FilterStatus.PROJECTED:
        assert bar.a @ u < bar.bound  # only unsafe commands are projected
        assert res.active["affine"] and res.n_linearizations == 1
        assert res.solver_status is QPStatus.OPTIMAL
    else:
        assert res.status is FilterStatus.PASSED
    assert res.margin["affine"] >= -flt.tol


@settings(max_examples=40, deadline=None)
@given(normal, coord, coord, st.tuples(coord, coord), st.tuples(st.floats(0.1, 10), st.floats(0.1, 10)), st.floats(-0.9, 0.9))
def test_weighted_projection_is_exact(a, c, h0, u, w, corr):
    bar = Affine(a, c, h0)
    u = np.array(u)
    # a diagonal weight vector and a full SPD matrix
    d = np.array(w)
    M = np.array([[d[0], corr * math.sqrt(d[0] * d[1])], [corr * math.sqrt(d[0] * d[1]), d[1]]])
    for weights, W in ((d, np.diag(d)), (M, M)):
        flt = SafetyFilter([bar], *BIG, weights=weights)
        res = flt.filter(u, None)
        np.testing.assert_allclose(res.u, halfplane_projection(u, bar.a, bar.bound, W), atol=1e-8, rtol=1e-9)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(normal, coord, coord), min_size=1, max_size=4), st.tuples(coord, coord), st.floats(0.2, 2.0))
def test_result_satisfies_rows_and_box_and_is_optimal(solver, rows, u, box):
    bars = [Affine(a, c, h0, name=f"b{i}") for i, (a, c, h0) in enumerate(rows)]
    lb, ub = np.array([-box, -1.0]), np.array([box, 1.5])
    flt = SafetyFilter(bars, lb, ub, solver=solver, on_infeasible="brake")
    u = np.array(u) * 2
    A = np.array([b.a for b in bars])
    bvec = np.array([b.bound for b in bars])
    res = flt.filter(u, None)
    assert np.isfinite(res.u).all()
    assert (res.u >= lb).all() and (res.u <= ub).all()
    if res.status is FilterStatus.FALLBACK_BRAKE:
        # then the rows and the box must really be contradictory (checked by an LP); an
        # iterative backend may call a nearly-contradictory problem inaccurate instead
        assert res.solver_status is not QPStatus.OPTIMAL
        if solver == "closed_form":
            assert res.solver_status is QPStatus.INFEASIBLE
        assert res.u.tolist() == flt.backup.tolist()
        lp = linprog(np.zeros(2), A_ub=-A, b_ub=-bvec, bounds=list(zip(lb, ub)), method="highs")
        if solver == "closed_form":
            assert lp.status == 2
        else:  # infeasible, or feasible only with a margin below the backends' tolerances
            # max t  s.t.  A u − b ≥ t, u in the box
            deep = linprog([0.0, 0.0, -1.0], A_ub=np.hstack([-A, np.ones((len(A), 1))]), b_ub=-bvec,
                           bounds=[*zip(lb, ub), (None, 1.0)], method="highs")
            assert lp.status == 2 or -deep.fun < 1e-5
        return
    assert (A @ res.u - bvec >= -1e-6).all()
    for b in bars:
        assert res.margin[b.name] >= -flt.tol
    # optimal for the distance to the (unclipped) nominal
    tol = max(atol(solver), 1e-6)
    assert kkt_residual(res.u, u, np.eye(2), A, bvec, lb, ub, act_tol=tol) <= tol


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(normal, coord, coord), min_size=1, max_size=3), st.tuples(coord, coord))
def test_filtering_twice_changes_nothing(solver, rows, u):
    bars = [Affine(a, c, h0, name=f"b{i}") for i, (a, c, h0) in enumerate(rows)]
    flt = SafetyFilter(bars, [-1.5, -1.5], [1.5, 1.5], solver=solver, on_infeasible="brake")
    first = flt.filter(np.array(u), None)
    if first.status is not FilterStatus.PROJECTED:
        return
    second = flt.filter(first.u, None)
    assert second.status is FilterStatus.PASSED
    assert second.u.tolist() == first.u.tolist()


def test_box_clipping_of_the_nominal():
    bar = Affine([1.0, 0.0], 0.0, 0.0)  # u0 ≥ 0
    flt = SafetyFilter([bar], [-1.0, -1.0], [1.0, 1.0])
    res = flt.filter(np.array([3.0, -5.0]), None)
    assert res.status is FilterStatus.PASSED and res.clipped
    assert res.u.tolist() == [1.0, -1.0]
    res = flt.filter(np.array([-3.0, 0.5]), None)  # clipped to (-1, 0.5), then projected
    assert res.status is FilterStatus.PROJECTED and res.clipped
    np.testing.assert_allclose(res.u, [0.0, 0.5], atol=1e-12)
    assert not flt.filter(np.array([0.5, 0.5]), None).clipped


def test_distance_is_to_the_unclipped_nominal(solver):
    """u_nom = (3, 0), box |u0| ≤ 1, row u1 ≥ u0 − 0.5: the closest point to u_nom is (1, 0.5)
    (the closest point to the clipped (1, 0) would be (0.75, 0.25))."""
    bar = Affine([-1.0, 1.0], 0.0, -1.0, gamma=0.5)  # −u0 + u1 ≥ −0.5
    flt = SafetyFilter([bar], [-1, -2], [1, 2], solver=solver)
    res = flt.filter(np.array([3.0, 0.0]), None)
    assert res.status is FilterStatus.PROJECTED and res.clipped
    np.testing.assert_allclose(res.u, [1.0, 0.5], atol=atol(solver))


def test_full_weight_matrix_with_a_clipped_nominal_is_solved():
    """With a non-diagonal metric the clip is not the projection onto the box, so a safe
    clipped command still goes to the QP."""
    W = np.array([[2.0, 0.3], [0.3, 1.0]])
    bar = Affine([1.0, 0.0], 10.0, 0.0)  # always satisfied in the box
    flt = SafetyFilter([bar], [-1, -1], [1, 1], weights=W)
    u = np.array([3.0, 0.0])
    res = flt.filter(u, None)
    assert res.status is FilterStatus.PROJECTED
    # the bound u0 ≤ 1 is active; u1 minimizes the W-distance: W10·(u0 − 3) + W11·u1 = 0
    np.testing.assert_allclose(res.u, [1.0, 0.6], atol=1e-12)
    assert kkt_residual(res.u, u, W, np.zeros((0, 2)), np.zeros(0), [-1, -1], [1, 1]) <= 1e-9


# ---------------------------------------------------------------------------- nonlinear loop
@pytest.mark.parametrize("start", [(1.8, 0.1), (-1.5, 1.2), (0.3, -1.9)])
def test_relinearization_converges_to_the_disk_projection(solver, start):
    """Staying inside a disk: the exact answer is the projection of u_nom onto a disk in
    command space (centre (c − p)/dt, radius √(r² − (1−γ)h_now)/dt)."""
    p, c, r, dt, gamma = np.array([0.2, -0.1]), np.array([0.0, 0.0]), 1.0, 0.5, 0.5
    bar = stay_in_disk(c, r, dt=dt, gamma=gamma)
    flt = SafetyFilter([bar], *BIG, solver=solver, max_relinearizations=10, tol=1e-9)
    u = np.array(start) * 3
    res = flt.filter(u, p)
    h0 = r**2 - np.sum((p - c) ** 2)
    z, rho = (c - p) / dt, math.sqrt(r**2 - (1 - gamma) * h0) / dt
    exact = z + rho * (u - z) / np.linalg.norm(u - z)
    assert res.status is FilterStatus.PROJECTED
    assert res.n_linearizations >= 2  # the first linearization is not enough for a curved barrier
    assert res.margin["geofence"] >= -1e-9
    np.testing.assert_allclose(res.u, exact, atol=1e-4)


def test_relinearization_is_bounded():
    bar = stay_in_disk([0.0, 0.0], 1.0, dt=0.5)
    flt = SafetyFilter([bar], *BIG, max_relinearizations=0, tol=1e-12, backup=[0.0, 0.0])
    res = flt.filter(np.array([5.0, 5.0]), np.array([0.2, -0.1]))
    assert res.status is FilterStatus.FALLBACK_BRAKE
    assert res.n_linearizations == 1 and "still violated" in res.message
    assert res.u.tolist() == [0.0, 0.0]
    assert res.h_next["geofence"] == pytest.approx(bar.evaluate_next(np.array([0.2, -0.1]), np.zeros(2)))


def test_time_budget_stops_the_loop():
    bar = stay_in_disk([0.0, 0.0], 1.0, dt=0.5)
    flt = SafetyFilter([bar], *BIG, max_relinearizations=50, tol=1e-12, time_budget=1e-9)
    res = flt.filter(np.array([5.0, 5.0]), np.array([0.2, -0.1]))
    assert res.status is FilterStatus.FALLBACK_BRAKE and "time budget" in res.message


def test_linearize_at_last_command():
    bar = stay_in_disk([0.0, 0.0], 1.0, dt=0.5)
    flt = SafetyFilter([bar], *BIG, linearize_at="last", max_relinearizations=10, tol=1e-9)
    p = np.array([0.2, -0.1])
    first = flt.filter(np.array([4.0, 4.0]), p)
    second = flt.filter(np.array([4.1, 4.0]), p)  # linearized near the last answer
    assert first.status is second.status is FilterStatus.PROJECTED
    assert second.margin["geofence"] >= -1e-9
    # the answer does not depend on where the cuts started: the disk projection
    h0 = 1.0 - np.sum(p**2)
    z, rho = -p / 0.5, math.sqrt(1.0 - 0.5 * h0) / 0.5
    u = np.array([4.1, 4.0])
    np.testing.assert_allclose(second.u, z + rho * (u - z) / np.linalg.norm(u - z), atol=1e-4)
    assert flt.filter(np.zeros(2), p).status is FilterStatus.PASSED


# ---------------------------------------------------------------------------- policies
def contradiction(flag):
    """Barriers "up": u0 ≥ 1 and "down": u0 ≤ −1 if obs["conflict"], else u0 ≤ 5."""
    up = Affine([1.0, 0.0], -1.0, 0.0, gamma=0.5, name="up")  # h_next = u0 − 1 ≥ 0
    down = FunctionBarrier(
        h_now=lambda o: 0.0 if o["conflict"] else -8.0,
        h_next=lambda o, u: -u[..., 0] - 1.0 + 0.0 * u[..., 1],
        gamma=0.5,
        name="down",
    )  # −u0 − 1 ≥ 0.5·h_now
    return [up, down]


def test_policy_brake(solver):
    flt = SafetyFilter(contradiction(True), [-3, -3], [3, 3], solver=solver, backup=[0.0, 0.5])
    res = flt.filter(np.array([0.2, 0.7]), {"conflict": True})
    assert res.status is FilterStatus.FALLBACK_BRAKE
    assert res.u.tolist() == [0.0, 0.5]
    assert res.solver_status is QPStatus.INFEASIBLE and "infeasible" in res.message
    assert res.margin["up"] == pytest.approx(0.0 - 1.0) and res.margin["down"] == pytest.approx(-0.0 - 1.0)


def test_policy_hold(solver):
    flt = SafetyFilter(contradiction(True), [-3, -3], [3, 3], solver=solver, on_infeasible="hold")
    first = flt.filter(np.array([0.2, 0.7]), {"conflict": True})
    assert first.status is FilterStatus.FALLBACK_HOLD and first.u.tolist() == [0.0, 0.0]  # no last yet: backup
    ok = flt.filter(np.array([0.2, 0.7]), {"conflict": False})
    assert ok.status is FilterStatus.PROJECTED
    np.testing.assert_allclose(ok.u, [1.0, 0.7], atol=atol(solver))
    held = flt.filter(np.array([2.0, -1.0]), {"conflict": True})
    assert held.status is FilterStatus.FALLBACK_HOLD and held.u.tolist() == ok.u.tolist()


def test_policy_raise(solver):
    flt = SafetyFilter(contradiction(True), [-3, -3], [3, 3], solver=solver, on_infeasible="raise")
    with pytest.raises(InfeasibleError, match="infeasible"):
        flt.filter(np.array([0.2, 0.7]), {"conflict": True})


@pytest.mark.parametrize("u0", [0.0, 0.4, -2.5])
def test_policy_slack_minimizes_violation(solver, u0):
    """Rows u0 + s ≥ 1 and −u0 + s ≥ 1: the shared slack is s ≥ 1 + |u0|, so with
    ρ = 1e3 ≫ |ū0| the optimum is u0 = 0, s = 1, u1 = ū1."""
    flt = SafetyFilter(contradiction(True), [-3, -3], [3, 3], solver=solver, on_infeasible="slack")
    res = flt.filter(np.array([u0, 0.7]), {"conflict": True})
    assert res.status is FilterStatus.RELAXED
    np.testing.assert_allclose(res.u, [0.0, 0.7], atol=atol(solver))
    assert res.slack == pytest.approx(1.0, abs=atol(solver))
    assert res.active == {"up": True, "down": True}
    assert res.margin["up"] == pytest.approx(-1.0, abs=atol(solver))


def test_policy_slack_closed_form_1d():
    up = Affine([1.0], -1.0, 0.0, name="up")  # u ≥ 1
    down = Affine([-1.0], -1.0, 0.0, name="down")  # u ≤ −1
    flt = SafetyFilter([up, down], [-3], [3], on_infeasible="slack")
    res = flt.filter(np.array([0.4]), None)
    assert res.status is FilterStatus.RELAXED
    assert res.u[0] == pytest.approx(0.0, abs=1e-12) and res.slack == pytest.approx(1.0)
    # with a small slack weight the slack shares the cost: min ½(u−ū)² + ½ρ(1+|u|)² → u = (ū−ρ)/(1+ρ)
    flt = SafetyFilter([up, down], [-3], [3], on_infeasible="slack", slack_weight=0.1)
    res = flt.filter(np.array([0.4]), None)
    assert res.u[0] == pytest.approx((0.4 - 0.1) / 1.1, abs=1e-12)
    assert res.slack == pytest.approx(1 + (0.4 - 0.1) / 1.1, abs=1e-12)


def test_policy_registry_names():
    assert set(INFEASIBILITY_POLICIES) >= {"brake", "slack", "hold", "raise"}


# ---------------------------------------------------------------------------- broken solver
class _Garbage:
    """A backend that claims OPTIMAL but returns NaN (or a point outside the box)."""

    name = "garbage"

    def __init__(self, value=float("nan")):
        self.value = value

    def solve(self, qp):
        return QPSolution(x=np.full(qp.n, self.value), status=QPStatus.OPTIMAL)


@pytest.fixture
def temp_solver():
    """Register a test backend in the global registry for one test."""
    added = []

    def add(name, factory):
        register_solver(name, factory)
        added.append(name)

    yield add
    for name in added:
        SOLVERS.pop(name, None)


@pytest.mark.parametrize("value", [float("nan"), 50.0])
def test_unusable_solution_goes_to_the_policy(temp_solver, value):
    temp_solver("garbage_test", lambda: _Garbage(value))
    flt = SafetyFilter([Affine([1.0, 0.0], 0.0, 0.0)], [-1, -1], [1, 1], solver="garbage_test")
    res = flt.filter(np.array([-0.5, 0.0]), None)
    assert res.status is FilterStatus.FALLBACK_BRAKE and "unusable" in res.message
    assert res.u.tolist() == [0.0, 0.0]


def test_solver_error_status_goes_to_the_policy(temp_solver):
    class Failing:
        name = "failing"

        def solve(self, qp):
            return QPSolution(x=None, status=QPStatus.SOLVER_ERROR, info={"message": "boom"})

    temp_solver("failing_test", Failing)
    flt = SafetyFilter([Affine([1.0, 0.0], 0.0, 0.0)], [-1, -1], [1, 1], solver="failing_test", on_infeasible="hold")
    res = flt.filter(np.array([-0.5, 0.0]), None)
    assert res.status is FilterStatus.FALLBACK_HOLD and res.solver_status is QPStatus.SOLVER_ERROR
    assert "solver_error" in res.message and "boom" in res.message


# ---------------------------------------------------------------------------- dimensions
@pytest.mark.parametrize("n", [1, 3, 5])
def test_any_command_dimension(solver, n):
    if solver == "closed_form" and n > 3:
        with pytest.raises(ConfigError, match="at most 3 variables"):
            SafetyFilter([Affine(np.ones(n), 0.0, 0.0)], -np.ones(n), np.ones(n), solver=solver)
        return
    rng = np.random.default_rng(n)
    for _ in range(5):
        a = rng.normal(size=n)
        bar = Affine(a, rng.normal(), rng.normal())
        flt = SafetyFilter([bar], -10 * np.ones(n), 10 * np.ones(n), solver=solver)
        u = rng.normal(size=n) * 2
        res = flt.filter(u, None)
        assert res.u.shape == (n,)
        np.testing.assert_allclose(res.u, halfplane_projection(u, a, bar.bound), atol=atol(solver))


@pytest.mark.parametrize("solver_name", GENERAL_SOLVERS)
def test_slack_with_three_commands(solver_name):
    up = Affine([1.0, 0.0, 0.0], -1.0, 0.0, name="up")
    down = Affine([-1.0, 0.0, 0.0], -1.0, 0.0, name="down")
    flt = SafetyFilter([up, down], -3 * np.ones(3), 3 * np.ones(3), solver=solver_name, on_infeasible="slack")
    res = flt.filter(np.array([0.3, 0.5, -0.5]), None)
    assert res.status is FilterStatus.RELAXED
    np.testing.assert_allclose(res.u, [0.0, 0.5, -0.5], atol=atol(solver_name))


def test_closed_form_refuses_three_commands_with_slack():
    with pytest.raises(ConfigError, match=r"needs 4 \(n commands \+ 1 slack\)"):
        SafetyFilter([Affine(np.ones(3), 0.0, 0.0)], -np.ones(3), np.ones(3), on_infeasible="slack")


# ---------------------------------------------------------------------------- batches
def _compare_batch_with_loop(flt_batch, flt_loop, U, obs):
    res = flt_batch.filter_batch(U, obs)
    for i in range(U.shape[0]):
        single = flt_loop.filter(U[i], obs)
        assert res.status[i] is single.status, i
        np.testing.assert_allclose(res.u[i], single.u, atol=1e-9, rtol=0)
        assert res.n_linearizations[i] == single.n_linearizations
        assert res.solver_status[i] is single.solver_status
        for name in single.h_next:
            assert res.h_now[name][i] == pytest.approx(single.h_now[name], abs=1e-12)
            assert res.h_next[name][i] == pytest.approx(single.h_next[name], abs=1e-8)
            assert res.margin[name][i] == pytest.approx(single.margin[name], abs=1e-8)
            assert res.active[name][i] == single.active[name]
        assert res.slack[i] == pytest.approx(single.slack, abs=1e-9)
    return res


@pytest.mark.parametrize("policy", ["brake", "slack"])
def test_filter_batch_equals_looping_filter(policy):
    rng = np.random.default_rng(5)
    bars = [Affine([1.0, 0.3], 0.1, 0.5, name="a"), Affine([-0.2, 1.0], 0.0, 0.3, name="b")]
    bars.append(stay_in_disk([0.0, 0.0], 1.0, dt=0.5))
    kw = dict(on_infeasible=policy, max_relinearizations=4, tol=1e-9)
    U = rng.normal(size=(64, 2)) * 3
    res = _compare_batch_with_loop(
        SafetyFilter(bars, [-2, -2], [2, 2], **kw), SafetyFilter(bars, [-2, -2], [2, 2], **kw), U,
        np.array([0.2, -0.1]),
    )
    counts = {s: int((res.status == s).sum()) for s in FilterStatus}
    assert counts[FilterStatus.PASSED] > 0 and counts[FilterStatus.PROJECTED] > 0
    assert res.n_linearizations.max() > 1  # the disk needed re-linearizations somewhere


@pytest.mark.parametrize("policy", ["brake", "slack"])
def test_filter_batch_policies_equal_loop(policy):
    bars = contradiction(True)
    U = np.array([[0.2, 0.7], [-1.0, 0.0], [2.5, 2.9]])
    kw = dict(on_infeasible=policy)  # with "slack", 2 commands + 1 slack: the vectorized closed form
    res = _compare_batch_with_loop(
        SafetyFilter(bars, [-3, -3], [3, 3], **kw), SafetyFilter(bars, [-3, -3], [3, 3], **kw), U, {"conflict": True}
    )
    expected = FilterStatus.RELAXED if policy == "slack" else FilterStatus.FALLBACK_BRAKE
    assert (res.status == expected).all()


def test_filter_batch_raise_and_hold():
    flt = SafetyFilter(contradiction(True), [-3, -3], [3, 3], on_infeasible="raise")
    with pytest.raises(InfeasibleError, match="2 of 2 rows"):
        flt.filter_batch(np.zeros((2, 2)), {"conflict": True})
    flt = SafetyFilter(contradiction(True), [-3, -3], [3, 3], on_infeasible="hold", backup=[0.0, 1.0])
    first = flt.filter_batch(np.array([[0.0, 0.0], [0.5, 0.5]]), {"conflict": False})
    assert (first.status == FilterStatus.PROJECTED).all()
    held = flt.filter_batch(np.array([[2.0, 2.0], [0.5, 0.5]]), {"conflict": True})
    assert (held.status == FilterStatus.FALLBACK_HOLD).all()
    np.testing.assert_array_equal(held.u, first.u)
    other = flt.filter_batch(np.zeros((3, 2)), {"conflict": True})  # another B: backup
    np.testing.assert_array_equal(other.u, np.tile([0.0, 1.0], (3, 1)))


def test_filter_batch_of_many_robots():
    """obs describes B robots: row i of the commands belongs to robot i."""
    bar = UnicycleCircleBarrier((1.0, 0.0), 0.5, dt=0.1, lookahead=0.2, gamma=0.3)
    rng = np.random.default_rng(3)
    S = np.column_stack([rng.uniform(-0.5, 0.3, 32), rng.uniform(-0.5, 0.5, 32), rng.uniform(-0.5, 0.5, 32)])
    U = np.column_stack([rng.uniform(0, 2, 32), rng.uniform(-1, 1, 32)])
    flt = SafetyFilter([bar], [0.0, -2.0], [2.0, 2.0], weights=[1.0, 0.1])
    res = flt.filter_batch(U, S)
    for i in range(32):
        single = flt.filter(U[i], S[i])
        assert res.status[i] is single.status
        np.testing.assert_allclose(res.u[i], single.u, atol=1e-9)
    assert ((res.margin["obstacle"] >= -flt.tol) | (res.status == FilterStatus.FALLBACK_BRAKE)).all()


def test_filter_batch_five_commands_uses_the_general_solver():
    if not GENERAL_SOLVERS:
        pytest.skip("no general QP solver installed")
    rng = np.random.default_rng(7)
    a = rng.normal(size=5)
    bar = Affine(a, 0.0, 1.0)
    flt = SafetyFilter([bar], -10 * np.ones(5), 10 * np.ones(5), solver=GENERAL_SOLVERS[0])
    U = rng.normal(size=(6, 5))
    res = flt.filter_batch(U, None)
    for i in range(6):
        np.testing.assert_allclose(res.u[i], halfplane_projection(U[i], a, bar.bound), atol=2e-6)


# ---------------------------------------------------------------------------- errors
@pytest.mark.parametrize(
    "u, match",
    [
        ([float("nan"), 0.0], "finite"),
        ([float("inf"), 0.0], "finite"),
        ([0.0, 0.0, 0.0], r"shape \(2,\)"),
        ([[0.0, 0.0]], r"shape \(2,\)"),
        (["a", "b"], "real numbers"),
        ([1 + 1j, 0], "real numbers"),
        ([True, False], "real numbers"),
    ],
)
def test_bad_nominal_is_input_error(u, match):
    flt = SafetyFilter([Affine([1.0, 0.0], 0.0, 0.0)], [-1, -1], [1, 1])
    with pytest.raises(InputError, match=match):
        flt.filter(u, None)


def test_bad_batch_is_input_error():
    flt = SafetyFilter([Affine([1.0, 0.0], 0.0, 0.0)], [-1, -1], [1, 1])
    with pytest.raises(InputError, match=r"rows \[1\]"):
        flt.filter_batch(np.array([[0.0, 0.0], [np.nan, 0.0]]), None)
    with pytest.raises(InputError, match=r"shape \(B, 2\)"):
        flt.filter_batch(np.zeros(2), None)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(u_min=[1, 0], u_max=[0, 1]), r"u_min > u_max at component\(s\) \[0\]"),
        (dict(u_min=[0, 0], u_max=[1]), "same non-empty shape"),
        (dict(u_min=[np.nan, 0], u_max=[1, 1]), "NaN"),
        (dict(weights=[1.0, 0.0]), "positive"),
        (dict(weights=[1.0, -2.0]), "positive"),
        (dict(weights=[[1.0, 2.0], [2.0, 1.0]]), "positive definite"),
        (dict(weights=[[1.0, 0.5], [0.0, 1.0]]), "symmetric"),
        (dict(weights=[1.0, 1.0, 1.0]), "shape"),
        (dict(on_infeasible="pray"), "unknown on_infeasible"),
        (dict(linearize_at="future"), "linearize_at"),
        (dict(max_relinearizations=-1), "max_relinearizations"),
        (dict(tol=0.0), "tol"),
        (dict(slack_weight=-1.0), "slack_weight"),
        (dict(backup=[5.0, 0.0]), "outside the box"),
        (dict(backup=[0.0]), "backup"),
    ],
)
def test_bad_configuration_is_config_error(kwargs, match):
    args = dict(u_min=[-1, -1], u_max=[1, 1])
    args.update(kwargs)
    with pytest.raises(ConfigError, match=match):
        SafetyFilter([Affine([1.0, 0.0], 0.0, 0.0)], args.pop("u_min"), args.pop("u_max"), **args)


def test_barrier_list_errors():
    a = Affine([1.0, 0.0], 0.0, 0.0, name="same")
    with pytest.raises(ConfigError, match="named 'same'"):
        SafetyFilter([a, Affine([0.0, 1.0], 0.0, 0.0, name="same")], [-1, -1], [1, 1])
    with pytest.raises(ConfigError, match="Barrier"):
        SafetyFilter([lambda o, u: 1.0], [-1, -1], [1, 1])
    a.gamma = 2.0  # changed after construction: caught when the filter is built
    with pytest.raises(ConfigError, match="gamma"):
        SafetyFilter([a], [-1, -1], [1, 1])


def test_unknown_solver():
    with pytest.raises(SolverNotFoundError, match="unknown QP solver"):
        SafetyFilter([Affine([1.0, 0.0], 0.0, 0.0)], [-1, -1], [1, 1], solver="magic")


@pytest.mark.parametrize(
    "h_now, h_next, match",
    [
        (lambda o: float("nan"), lambda o, u: u[..., 0], "h_now returned a non-finite"),
        (lambda o: 1.0, lambda o, u: u[..., 0] / 0.0, "non-finite"),
        (lambda o: 1.0, lambda o, u: u[..., :1], r"shape \(1,\), expected \(\)"),
        (lambda o: 1 / 0, lambda o, u: u[..., 0], "raised in h_now: ZeroDivisionError"),
    ],
)
def test_broken_barrier_is_barrier_error(h_now, h_next, match):
    bar = FunctionBarrier(h_now=h_now, h_next=h_next, gamma=0.5, name="broken")
    flt = SafetyFilter([bar], [-1, -1], [1, 1])
    with pytest.raises(BarrierError, match=match):
        flt.filter(np.array([0.5, 0.0]), None)
    with pytest.raises(BarrierError, match="broken"):
        flt.filter_batch(np.array([[0.5, 0.0]]), None)


def test_result_fields():
    bar = Affine([1.0, 0.0], 0.0, 1.0, gamma=0.5)  # u0 ≥ 0.5
    flt = SafetyFilter([bar], [-1, -1], [1, 1])
    res = flt.filter(np.array([0.0, 0.2]), None)
    assert res.status is FilterStatus.PROJECTED
    assert res.h_now == {"affine": 1.0}
    assert res.h_next["affine"] == pytest.approx(0.5) and res.margin["affine"] == pytest.approx(0.0, abs=1e-12)
    assert res.min_margin == pytest.approx(0.0, abs=1e-12)
    assert res.u.dtype == np.float64 and res.u.shape == (2,)
    t = res.timings
    assert 0 < t.qp_s <= t.total_s and 0 < t.barrier_s <= t.total_s
    res.u[0] = 99.0  # the caller owns the returned array
    assert flt.filter(np.array([0.0, 0.2]), None).u[0] == pytest.approx(0.5)


def test_no_barriers_only_clips():
    flt = SafetyFilter([], [-1, -1], [1, 1])
    res = flt.filter(np.array([2.0, 0.5]), None)
    assert res.status is FilterStatus.PASSED and res.u.tolist() == [1.0, 0.5] and res.margin == {}
