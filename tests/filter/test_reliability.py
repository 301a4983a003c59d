"""Reliability (issue 7): bad inputs, hostile terrain, injected solver faults, time budgets,
and property tests that the filter never returns NaN or a command outside the box.

Bad inputs already tried in tests/filter/test_filter.py (not repeated here): u_nom NaN, inf, of
the wrong shape, strings, complex, bool; a batch with a NaN row or of the wrong shape;
u_min > u_max; zero, negative, asymmetric, indefinite or misshapen weights; a backup
outside the box; barriers returning NaN / wrong shapes or raising (single and batch);
a solver returning NaN, a point outside the box or a SOLVER_ERROR status.
"""

from __future__ import annotations

import math
import time
import warnings

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from safefilter import (
    BarrierError,
    ConfigError,
    FilterStatus,
    FunctionBarrier,
    InfeasibleError,
    InputError,
    SafetyFilter,
)
from safefilter.barriers import GradientBarrier, LazyLinearization, Linearization
from safefilter.barriers.observation import TerrainObservation
from safefilter.barriers.tcbf import TCBF, load_default
from safefilter.barriers.tcbf.probes import GROUND
from safefilter.barriers.terrain import RollPitchBarrier
from safefilter.dynamics import HeightField, KinodynamicModel
from safefilter.errors import FileFormatError, SafeFilterError, TerrainError
from safefilter.qp import QPSolution, QPStatus
from safefilter.qp.registry import SOLVERS, register_solver
from safefilter.terrain import HeightMap
from safefilter.terrain.patches import MapTensor, extract_patches, extract_patches_torch

BOX = ([-1.0, -2.0], [1.5, 2.0])


def wall(bound: float = 0.5, *, name: str = "wall", gamma: float = 0.5) -> FunctionBarrier:
    """h_next = bound − u0, h_now = 0: the condition is u0 ≤ bound (γ irrelevant)."""
    return FunctionBarrier(h_now=lambda o: 0.0, h_next=lambda o, u: bound - u[..., 0] + 0.0 * u[..., 1],
                           gamma=gamma, name=name)


# ============================================================================ bad commands
@pytest.mark.parametrize(
    "u, match",
    [
        (np.array([None, 1.0], dtype=object), "real numbers"),
        ([[0.1, 0.2], [0.3]], "array of real numbers"),  # ragged
        (None, "real numbers"),
        ("0.1 0.2", "real numbers"),
        ({"v": 0.1, "w": 0.2}, "real numbers"),
        (torch.tensor([0.1, 0.2], requires_grad=True), "array of real numbers"),
        (np.float64(0.3), r"shape \(2,\)"),
        (np.zeros((2, 1)), r"shape \(2,\)"),
    ],
)
def test_hostile_nominal_commands_are_input_errors(u, match):
    flt = SafetyFilter([wall()], *BOX)
    with pytest.raises(InputError, match=match):
        flt.filter(u, None)


def test_numeric_array_likes_are_accepted_as_documented():
    """Lists, integer arrays, float32 and torch tensors (without grad) are numbers: accepted."""
    flt = SafetyFilter([wall()], *BOX)
    ref = flt.filter(np.array([1.0, 0.5]), None)
    assert ref.status is FilterStatus.PROJECTED and ref.u.tolist() == pytest.approx([0.5, 0.5])
    for u in ([1.0, 0.5], (1, 0), np.array([1, 0], dtype=np.int32), np.array([1.0, 0.5], np.float32),
              torch.tensor([1.0, 0.5])):
        res = flt.filter(u, None)
        assert res.u.dtype == np.float64 and res.u[0] == pytest.approx(0.5)


@pytest.mark.parametrize(
    "U, match",
    [
        ([[0.1, 0.2], [0.3]], "array of real numbers"),
        (np.array([["a", "b"]]), "real numbers"),
        (np.array([[True, False]]), "real numbers"),
        (np.array([[np.inf, 0.0], [0.0, 0.0]]), r"rows \[0\]"),
        (np.zeros((2, 3)), r"shape \(B, 2\)"),
    ],
)
def test_hostile_batches_are_input_errors(U, match):
    flt = SafetyFilter([wall()], *BOX)
    with pytest.raises(InputError, match=match):
        flt.filter_batch(U, None)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(backup=[np.nan, 0.0]), "finite"),
        (dict(backup=[np.inf, 0.0]), "finite"),
        (dict(backup=["a", "b"]), "backup must be numeric"),
        (dict(weights=[np.nan, 1.0]), "finite"),
        (dict(weights=[np.inf, 1.0]), "finite"),
        (dict(weights=[[1.0, 0.0], [0.0, 0.0]]), "positive definite"),
        (dict(u_min=[0.0, -np.inf], u_max=[-1.0, np.inf]), r"u_min > u_max at component\(s\) \[0\]"),
        (dict(u_min=[np.inf, 0.0], u_max=[np.inf, 1.0]), "must not be \\+inf"),
        (dict(u_min=["a", 0], u_max=[1, 1]), "numeric"),
        (dict(time_budget=0.0), "time_budget"),
        (dict(time_budget=np.nan), "time_budget"),
        (dict(restart_at_backup="yes"), "restart_at_backup"),
    ],
)
def test_hostile_configuration_is_config_error(kwargs, match):
    args = dict(u_min=BOX[0], u_max=BOX[1])
    args.update(kwargs)
    with pytest.raises(ConfigError, match=match):
        SafetyFilter([wall()], args.pop("u_min"), args.pop("u_max"), **args)


# ============================================================================ broken barriers
class OwnGradient(GradientBarrier):
    """h_next = 1 − u0 with a supplied gradient that may be broken."""

    def __init__(self, grad, *, name="own"):
        super().__init__(name=name, gamma=0.5)
        self.grad = grad

    def h_now(self, obs):
        return 0.0

    def h_next(self, obs, u):
        return 1.0 - u[..., 0]

    def linearize(self, obs, u0):
        return Linearization(1.0 - float(u0[0]), self.grad)  # unchecked: the filter checks it

    def evaluate_next(self, obs, u):
        return 1.0 - u[..., 0] if u.ndim == 2 else 1.0 - float(u[0])


class _RaisingBackward(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x):
        return x.clone()

    @staticmethod
    def backward(ctx, g):
        raise RuntimeError("backward exploded")


@pytest.mark.parametrize(
    "barrier, match",
    [
        (OwnGradient(np.array([np.nan, 0.0])), "gradient returned non-finite"),
        (OwnGradient(np.array([1.0, 2.0, 3.0])), r"shape \(3,\), expected \(2,\)"),
        (OwnGradient(["a", "b"]), "gradient returned list, not numbers"),
        # the value is fine at u_nom but the gradient pass raises
        (FunctionBarrier(h_now=lambda o: 0.0, h_next=lambda o, u: 0.5 - _RaisingBackward.apply(u)[..., 0],
                         gamma=0.5, name="bwd"), "raised in the gradient of h_next: RuntimeError: backward exploded"),
        # NaN only at the QP's answer (u0 < 0.6), not at u_nom: caught at the check (a pass that
        # keeps its graph for the next cut)
        (FunctionBarrier(h_now=lambda o: 0.0,
                         h_next=lambda o, u: torch.where(u[..., 0] < 0.6, torch.nan, 0.5 - u[..., 0]),
                         gamma=0.5, name="nan_at_answer"), "'nan_at_answer': h_next returned a non-finite"),
        (FunctionBarrier(h_now=lambda o: "high", h_next=lambda o, u: 0.5 - u[..., 0], gamma=0.5, name="str"),
         "h_now returned str, not a number"),
        (FunctionBarrier(h_now=lambda o: 0.0, h_next=lambda o, u: [0.5], gamma=0.5, name="list"),
         "must return a torch tensor"),
    ],
)
def test_broken_barrier_pieces_are_barrier_errors_naming_them(barrier, match):
    flt = SafetyFilter([barrier], *BOX)
    with pytest.raises(BarrierError, match=match):
        flt.filter(np.array([1.2, 0.0]), None)


def test_begin_linearize_returning_junk_is_a_barrier_error():
    class Junk(OwnGradient):
        def begin_linearize(self, obs, u0):
            return (1.0, np.zeros(2))  # not a LazyLinearization

    with pytest.raises(BarrierError, match="must return a LazyLinearization"):
        SafetyFilter([Junk([-1.0, 0.0])], *BOX).filter(np.array([1.2, 0.0]), None)


def test_lazy_linearization_skips_the_backward_pass_when_the_nominal_passes():
    calls = {"backward": 0}

    class Counting(torch.autograd.Function):
        @staticmethod
        def forward(ctx, x):
            return x.clone()

        @staticmethod
        def backward(ctx, g):
            calls["backward"] += 1
            return g

    bar = FunctionBarrier(h_now=lambda o: 0.0, h_next=lambda o, u: 0.5 - Counting.apply(u)[..., 0],
                          gamma=0.5, name="count")
    flt = SafetyFilter([bar], *BOX)
    res = flt.filter(np.array([0.2, 0.0]), None)
    assert res.status is FilterStatus.PASSED and res.n_linearizations == 0 and calls["backward"] == 0
    res = flt.filter(np.array([1.0, 0.0]), None)
    assert res.status is FilterStatus.PROJECTED and res.n_linearizations == 1 and calls["backward"] == 1
    assert res.u[0] == pytest.approx(0.5)
    batch = flt.filter_batch(np.array([[0.2, 0.0], [0.1, 1.0]]), None)
    assert (batch.status == FilterStatus.PASSED).all() and calls["backward"] == 1
    batch = flt.filter_batch(np.array([[0.2, 0.0], [1.2, 1.0]]), None)
    assert batch.n_linearizations.tolist() == [0, 1] and calls["backward"] == 2


def test_lazy_linearization_object():
    lz = LazyLinearization(1.5, grad_fn=lambda: np.array([1.0, 2.0]))
    assert not lz.computed and lz.gradient().tolist() == [1.0, 2.0] and lz.computed
    with pytest.raises(ConfigError):
        LazyLinearization(1.0)


def test_begin_linearize_with_now_override_is_used():
    """A barrier that evaluates h_now and h_next in one pass (one call) is honoured."""
    seen = []

    class Joint(OwnGradient):
        def begin_linearize_with_now(self, obs, u0):
            seen.append(u0.tolist())
            return 0.0, LazyLinearization(1.0 - float(u0[0]), grad=np.array([-1.0, 0.0]))

    res = SafetyFilter([Joint([-1.0, 0.0])], *BOX).filter(np.array([1.2, 0.0]), None)
    assert seen == [[1.2, 0.0]] and res.status is FilterStatus.PROJECTED and res.u[0] == pytest.approx(1.0)


# ============================================================================ terrain inputs
def _maps():
    x = np.arange(60)[:, None] * np.ones((60, 40))
    return {
        "all_nan": np.full((60, 40), np.nan),
        "half_nan": np.where(x < 30, 0.0, np.nan),
        "1e6": np.full((60, 40), 1e6),
        "step_1e6": np.where(x < 30, 0.0, 1e6),
    }


@pytest.mark.parametrize("name", list(_maps()))
def test_hostile_maps_give_finite_patches_and_gradients(name):
    hm = HeightMap(_maps()[name], 0.02)
    pose = [0.45, 0.4, 0.0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the all-unknown map warns (tested below)
        p = extract_patches(hm, pose)
        assert np.isfinite(p.heights).all() and p.heights.shape == (100, 40)
        assert np.isnan(extract_patches(hm, pose, nan_unknown=True).heights).sum() == (~p.valid).sum()
        mt = MapTensor(hm, dtype=torch.float64)
        pose_t = torch.tensor(pose, dtype=torch.float64, requires_grad=True)
        pt = extract_patches_torch(mt, pose_t, nan_unknown=True)
        (g,) = torch.autograd.grad(torch.nan_to_num(pt.heights).sum(), pose_t)
        assert torch.isfinite(g).all()
        np.testing.assert_array_equal(pt.valid.numpy(), p.valid)
    if name == "all_nan":
        assert not p.valid.any()
    if name == "half_nan":
        assert 0 < p.valid.mean() < 1
    if name.endswith("1e6"):
        assert p.valid.all()


@pytest.mark.parametrize("name", list(_maps()))
def test_tcbf_network_gives_finite_values_and_gradients_on_hostile_patches(name):
    torch.manual_seed(0)
    net = TCBF().double().eval()
    hm = HeightMap(_maps()[name], 0.02)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        p = extract_patches(hm, [0.45, 0.4, 0.0], nan_unknown=True)
    patch = torch.tensor(p.heights)[None].requires_grad_(True)
    u = torch.tensor([[0.5, 0.1]], dtype=torch.float64, requires_grad=True)
    h = net(patch, u)
    gp, gu = torch.autograd.grad(h.sum(), (patch, u))
    assert torch.isfinite(h).all() and torch.isfinite(gu).all() and torch.isfinite(gp).all()
    h_inf = net(torch.full((1, 100, 40), math.inf, dtype=torch.float64), u)  # clipped like 1e6
    assert torch.isfinite(h_inf).all()


@pytest.mark.parametrize(
    "patch_shape, u_shape, match",
    [
        ((1, 99, 40), (1, 2), r"patch must have shape \(B, 100, 40\), got \(1, 99, 40\)"),
        ((100, 40), (1, 2), r"patch must have shape \(B, 100, 40\)"),
        ((2, 100, 40), (1, 2), r"u must have shape \(2, 2\)"),
        ((1, 100, 40), (1, 3), r"u must have shape \(1, 2\)"),
    ],
)
def test_tcbf_network_names_wrong_sizes(patch_shape, u_shape, match):
    with pytest.raises(InputError, match=match):
        TCBF()(torch.zeros(patch_shape), torch.zeros(u_shape))


def test_all_unknown_map_warns_and_is_level_ground_to_the_model():
    """The documented handling: no known cell → HeightField fills 0 m and warns."""
    with pytest.warns(RuntimeWarning, match="no known cell"):
        hf = HeightField(HeightMap(np.full((20, 20), np.nan), 0.05))
    assert hf.fill == 0.0 and float(hf.heights.abs().max()) == 0.0


def test_heightmap_rejects_inf_and_bad_sizes():
    with pytest.raises(TerrainError, match="inf"):
        HeightMap(np.full((5, 5), np.inf), 0.1)
    with pytest.raises(TerrainError, match="2-D"):
        HeightMap(np.zeros((1, 5)), 0.1)
    with pytest.raises(TerrainError, match="2-D"):
        HeightMap(np.zeros(25), 0.1)


def test_roll_pitch_barrier_on_a_cliff_of_1e6_is_finite_and_the_filter_brakes():
    x = np.arange(100)[:, None] * np.ones((100, 60))
    hm = HeightMap(np.where(x < 60, 0.0, 1e6), 0.02)  # a wall of 1e6 m at x = 1.2 m
    model = KinodynamicModel()
    state = model.pose_on_terrain(*(torch.tensor(v, dtype=torch.float64) for v in (0.95, 0.6, 0.0)), hm).numpy()
    obs = TerrainObservation(state, hm, dt=0.2)  # at 1 m/s the front wheels climb the wall
    bar = RollPitchBarrier(roll_max=0.35, pitch_max=0.35)
    flt = SafetyFilter([bar], (-0.8, -1.0), (1.0, 1.0))
    h_into = bar.evaluate_next(obs, np.array([1.0, 0.0]))
    assert math.isfinite(h_into) and h_into < -1.0  # driving onto the wall: pitch near 90°
    res = flt.filter(np.array([1.0, 0.0]), obs)
    assert np.isfinite(res.u).all() and res.margin["roll_pitch"] >= -flt.tol
    assert res.u[0] < 0.2


# ============================================================================ unknown cells
def _plateau_with_pit(unknown_ahead: bool) -> HeightMap:
    """Level ground at 0 m with a pit of −0.3 m in a corner (so the lowest known height is
    −0.3 m); optionally every cell ahead of x = 1.1 m unknown."""
    h = np.zeros((120, 80))
    h[:10, :10] = -0.3
    if unknown_ahead:
        h[55:, :] = np.nan
    return HeightMap(h, 0.02)


def test_roll_pitch_barrier_never_judges_unknown_terrain_safer_than_known_flat():
    """Construction-level property: unknown cells are filled with the lowest known height,
    so a wheel over them drops and the predicted tilt can only grow."""
    model = KinodynamicModel()
    state = model.pose_on_terrain(*(torch.tensor(v, dtype=torch.float64) for v in (1.0, 0.8, 0.0)),
                                  _plateau_with_pit(False)).numpy()
    bar = RollPitchBarrier(roll_max=0.35, pitch_max=0.35, dt=0.2)
    U = np.array([[v, w] for v in np.linspace(-0.8, 1.0, 10) for w in np.linspace(-1.0, 1.0, 7)])
    known = bar.evaluate_next(TerrainObservation(state, _plateau_with_pit(False)), U)
    unknown = bar.evaluate_next(TerrainObservation(state, _plateau_with_pit(True)), U)
    assert (unknown <= known + 1e-12).all()
    ahead = U[:, 0] > 0.5  # the front wheels reach the unknown cells (x > 1.1 m)
    assert (unknown[ahead] < known[ahead] - 0.05).all()


@pytest.mark.parametrize("level", [-0.08, GROUND, -0.05])
def test_trained_tcbf_does_not_judge_unknown_cells_ahead_safer_than_flat(level):
    """The shipped model, on level ground at heights other than its ``ground_fill``.

    The conservative pass compares the patch with its unknown cells known at ``ground_fill``;
    a reference patch *at* ``ground_fill`` would make the check true by construction (the pass
    computes exactly that h and takes the minimum). Level ground that reads a few millimetres
    higher or lower (wheel sinkage: the probes' ground is −0.065 m) leaves the answer to the
    trained weights: the raw network must see "unknown ahead" as no safer than known ground.
    (An untrained network fails this for some seeds.)
    """
    net = load_default()
    rows, cols = net.config.rows, net.config.cols
    assert abs(level - net.config.ground_fill) >= 0.005  # not the fill value: the test can fail
    flat = torch.full((1, rows, cols), level)  # known level ground under and ahead of the wheels
    unknown = flat.clone()
    unknown[:, rows // 2:, :] = torch.nan  # every cell ahead of the robot's centre
    U = torch.tensor([[v, w] for v in np.linspace(0.1, 1.5, 8) for w in np.linspace(-1.0, 1.0, 5)],
                     dtype=torch.float32)
    with torch.no_grad():
        h_flat = net(flat.expand(len(U), rows, cols), U)
        h_unknown = net(unknown.expand(len(U), rows, cols), U)
    assert (h_unknown <= h_flat).all(), (h_unknown - h_flat).max()


# ============================================================================ solver faults
@pytest.fixture
def backend():
    """Register a fake backend in the global registry for one test; returns its name."""
    added = []

    def add(factory):
        name = f"fake_{len(added)}_{id(factory)}"
        register_solver(name, factory)
        added.append(name)
        return name

    yield add
    for name in added:
        SOLVERS.pop(name, None)


class Fake:
    """A backend whose answer is ``behaviour(qp)``."""

    name = "fake"

    def __init__(self, behaviour):
        self.behaviour = behaviour
        self.calls = 0

    def solve(self, qp):
        self.calls += 1
        return self.behaviour(qp)


def _raise(qp):
    raise RuntimeError("the solver crashed")


FAULTS = {
    "raises": (_raise, QPStatus.SOLVER_ERROR, "raised RuntimeError: the solver crashed"),
    "iteration_limit": (lambda qp: QPSolution(x=None, status=QPStatus.ITERATION_LIMIT, iterations=20000),
                        QPStatus.ITERATION_LIMIT, "returned iteration_limit"),
    "returns_none": (lambda qp: None, QPStatus.SOLVER_ERROR, "returned NoneType, not a QPSolution"),
    "status_string": (lambda qp: QPSolution(x=np.zeros(qp.n), status="optimal"), QPStatus.SOLVER_ERROR,
                      "not a QPSolution with a QPStatus"),
    "nan_x": (lambda qp: QPSolution(x=np.full(qp.n, np.nan), status=QPStatus.OPTIMAL), QPStatus.OPTIMAL,
              "unusable solution"),
    "wrong_shape": (lambda qp: QPSolution(x=np.zeros(qp.n + 1), status=QPStatus.OPTIMAL), QPStatus.OPTIMAL,
                    "unusable solution"),
    # inside the box but on the wrong side of the row u0 ≤ 0.5: it would even pass the true check
    # for a barrier that is looser than its linearization, so the rows are checked too
    "violates_rows": (lambda qp: QPSolution(x=np.array([1.0, 0.0]), status=QPStatus.OPTIMAL), QPStatus.OPTIMAL,
                      "violates its linearized rows"),
}


@pytest.mark.parametrize("fault", list(FAULTS))
@pytest.mark.parametrize("policy", ["brake", "hold", "slack"])
def test_solver_faults_apply_the_policy_and_say_so(backend, fault, policy):
    behaviour, solver_status, match = FAULTS[fault]
    name = backend(lambda: Fake(behaviour))
    flt = SafetyFilter([wall()], *BOX, solver=name, on_infeasible=policy, backup=[0.0, 0.3],
                       restart_at_backup=False)
    res = flt.filter(np.array([1.2, 0.7]), None)
    assert np.isfinite(res.u).all() and (res.u >= BOX[0]).all() and (res.u <= BOX[1]).all()
    assert match in res.message and f"{name!r}" in res.message
    if policy == "slack":  # the slack QP goes to the same broken backend: then the backup command
        assert res.status is FilterStatus.FALLBACK_BRAKE and "slack QP failed" in res.message
    elif policy == "hold":
        assert res.status is FilterStatus.FALLBACK_HOLD and res.u.tolist() == [0.0, 0.3]
    else:
        assert res.status is FilterStatus.FALLBACK_BRAKE and res.u.tolist() == [0.0, 0.3]
    if policy != "slack":
        assert res.solver_status is solver_status
    assert res.h_next["wall"] == pytest.approx(0.5)  # reported at the command returned


@pytest.mark.parametrize("fault", list(FAULTS))
def test_solver_faults_with_raise_policy_raise_infeasible_error(backend, fault):
    behaviour, _, match = FAULTS[fault]
    flt = SafetyFilter([wall()], *BOX, solver=backend(lambda: Fake(behaviour)), on_infeasible="raise")
    with pytest.raises(InfeasibleError, match=match):
        flt.filter(np.array([1.2, 0.7]), None)


def test_a_passing_command_never_calls_the_broken_solver(backend):
    fake = Fake(_raise)
    flt = SafetyFilter([wall()], *BOX, solver=backend(lambda: fake))
    assert flt.filter(np.array([0.2, 0.7]), None).status is FilterStatus.PASSED and fake.calls == 0


def test_batch_with_the_general_solver_survives_faults(backend):
    """n = 4 commands: filter_batch solves row by row with the filter's (broken) backend."""
    name = backend(lambda: Fake(_raise))
    bar = FunctionBarrier(h_now=lambda o: 0.0, h_next=lambda o, u: 0.5 - u[..., 0] + 0.0 * u[..., 1:].sum(-1),
                          gamma=0.5, name="wall4")
    flt = SafetyFilter([bar], [-1.0] * 4, [1.0] * 4, solver=name)
    res = flt.filter_batch(np.array([[0.9, 0, 0, 0], [0.1, 0, 0, 0]]), None)
    assert res.status.tolist() == [FilterStatus.FALLBACK_BRAKE, FilterStatus.PASSED]
    assert res.solver_status[0] is QPStatus.SOLVER_ERROR and np.isfinite(res.u).all()
    assert res.u[0].tolist() == [0.0] * 4 and res.u[1].tolist() == [0.1, 0, 0, 0]


# ============================================================================ time budget
def sleepy(seconds: float, *, where: str, calls: dict | None = None) -> FunctionBarrier:
    """The wall barrier (u0 ≤ 0.5), sleeping ``seconds`` in h_now or in h_next; counts its calls."""
    calls = {} if calls is None else calls

    def h_now(o):
        calls["h_now"] = calls.get("h_now", 0) + 1
        if where == "h_now":
            time.sleep(seconds)
        return 0.0

    def h_next(o, u):
        calls["h_next"] = calls.get("h_next", 0) + 1
        if where == "h_next":
            time.sleep(seconds)
        return 0.5 - u[..., 0] + 0.0 * u[..., 1]

    return FunctionBarrier(h_now=h_now, h_next=h_next, gamma=0.5, name="sleepy")


@pytest.mark.parametrize("where", ["h_now", "h_next"])
def test_time_budget_falls_back_without_more_barrier_calls(where):
    calls: dict = {}
    flt = SafetyFilter([sleepy(0.03, where=where, calls=calls)], *BOX, time_budget=0.01, backup=[0.0, 0.1])
    res = flt.filter(np.array([1.2, 0.7]), None)
    assert res.status is FilterStatus.FALLBACK_BRAKE and res.u.tolist() == [0.0, 0.1]
    assert "time budget of 0.01 s exhausted after 1 linearization" in res.message
    assert "not evaluated (time budget)" in res.message and math.isnan(res.h_next["sleepy"])
    assert res.solver_status is None  # no QP was solved
    # h_now and the first h_next only: no check of a QP answer, no evaluation of the backup
    assert calls == {"h_now": 1, "h_next": 1}
    batch = flt.filter_batch(np.array([[1.2, 0.7], [0.1, 0.0]]), None)
    assert batch.status.tolist() == [FilterStatus.FALLBACK_BRAKE, FilterStatus.PASSED]
    assert "time budget" in batch.message and math.isnan(batch.h_next["sleepy"][0])
    assert calls == {"h_now": 2, "h_next": 2}


def test_time_budget_keeps_a_verified_command_and_a_generous_budget_changes_nothing():
    slow = SafetyFilter([sleepy(0.02, where="h_next")], *BOX, time_budget=0.005)
    assert slow.filter(np.array([0.2, 0.7]), None).status is FilterStatus.PASSED  # verified for free
    fast = SafetyFilter([sleepy(0.0, where="h_next")], *BOX, time_budget=10.0)
    res = fast.filter(np.array([1.2, 0.7]), None)
    assert res.status is FilterStatus.PROJECTED and res.u.tolist() == pytest.approx([0.5, 0.7])


# ============================================================================ restart at the backup
def saturating(name="saturating"):
    """h_next = 0.3 − tanh(3 u0): safe for u0 ≤ atanh(0.3)/3 ≈ 0.1032, flat (gradient ≈ 7e-5)
    at u0 = 2, so the linearization at u_nom = (2, ·) finds nothing safe in the box."""
    return FunctionBarrier(h_now=lambda o: 0.0, h_next=lambda o, u: 0.3 - torch.tanh(3.0 * u[..., 0]) + 0 * u[..., 1],
                           gamma=0.5, name=name)


def test_infeasible_linearization_restarts_at_the_backup_command():
    flt = SafetyFilter([saturating()], [-1.0, -1.0], [2.0, 1.0])
    res = flt.filter(np.array([2.0, 0.4]), None)
    # the row at the backup 0: 0.3 − 3 u0 ≥ 0, whose projection u0 = 0.1 is truly safe
    assert res.status is FilterStatus.PROJECTED and res.n_linearizations == 2
    np.testing.assert_allclose(res.u, [0.1, 0.4], atol=1e-12)
    assert res.margin["saturating"] >= 0
    batch = flt.filter_batch(np.array([[2.0, 0.4], [0.05, 0.0]]), None)
    np.testing.assert_allclose(batch.u, [[0.1, 0.4], [0.05, 0.0]], atol=1e-12)
    assert batch.n_linearizations.tolist() == [2, 0]
    off = SafetyFilter([saturating()], [-1.0, -1.0], [2.0, 1.0], restart_at_backup=False)
    res = off.filter(np.array([2.0, 0.4]), None)
    assert res.status is FilterStatus.FALLBACK_BRAKE and "infeasible" in res.message


def test_no_restart_when_the_backup_itself_is_unsafe():
    bar = FunctionBarrier(h_now=lambda o: 0.0, h_next=lambda o, u: -0.3 - torch.tanh(3.0 * u[..., 0]) + 0 * u[..., 1],
                          gamma=0.5, name="hopeless")  # safe only for u0 ≤ −0.103
    res = SafetyFilter([bar], [0.0, -1.0], [2.0, 1.0]).filter(np.array([2.0, 0.0]), None)
    assert res.status is FilterStatus.FALLBACK_BRAKE
    assert "the backup command violates the condition as well" in res.message


# ============================================================================ properties
def _barrier(kind: str, p: list, name: str) -> FunctionBarrier:
    """A random barrier of a family; ``p`` are 8 numbers in [−1, 1]."""
    a = torch.tensor(p[:2], dtype=torch.float64)
    c, h0 = p[2], p[3]
    if kind == "affine":
        f = lambda o, u: u @ a + c  # noqa: E731
    elif kind == "concave":
        f = lambda o, u: c + 0.5 - ((u - a) ** 2).sum(-1)  # noqa: E731
    elif kind == "convex":
        f = lambda o, u: c - 0.3 + ((u - a) ** 2).sum(-1)  # noqa: E731
    elif kind == "sine":
        w = 3.0 * torch.tensor(p[4:6], dtype=torch.float64)
        f = lambda o, u: c + torch.sin(u @ w + 3.0 * p[6])  # noqa: E731
    elif kind == "nan_sometimes":
        f = lambda o, u: torch.where(u[..., 0] > p[4], torch.nan, c - u[..., 1])  # noqa: E731
    elif kind == "raises_sometimes":
        def f(o, u):
            if bool((u[..., 1] < p[4]).any()):
                raise ValueError("out of its domain")
            return c + u[..., 0]
    else:  # "wall_up" / "wall_down": together a contradiction (u0 ≥ 0.6 and u0 ≤ −0.6)
        s = 1.0 if kind == "wall_up" else -1.0
        f = lambda o, u: s * u[..., 0] - 0.6 + 0.0 * u[..., 1]  # noqa: E731
        h0 = 0.0
    return FunctionBarrier(h_now=lambda o, h0=h0: h0, h_next=f, gamma=0.1 + 0.9 * abs(p[7]), name=name)


KINDS = ["affine", "concave", "convex", "sine", "nan_sometimes", "raises_sometimes", "wall_up", "wall_down"]
FAULTY = {"nan_sometimes", "raises_sometimes"}
unit = st.floats(-1.0, 1.0, allow_nan=False)
barrier_specs = st.lists(st.tuples(st.sampled_from(KINDS), st.lists(unit, min_size=8, max_size=8)),
                         min_size=1, max_size=3)
boxes = st.tuples(st.floats(-2.0, 0.0), st.floats(0.0, 2.0), st.floats(-2.0, 0.0), st.floats(0.0, 2.0))
commands = st.tuples(st.floats(-4.0, 4.0), st.floats(-4.0, 4.0))
POLICIES = ["brake", "slack", "hold", "raise"]


def _build(specs, box, policy, solver="closed_form"):
    bars = [_barrier(kind, p, f"{kind}{i}") for i, (kind, p) in enumerate(specs)]
    lb, ub = np.array([box[0], box[2]]), np.array([box[1], box[3]])
    return bars, lb, ub, SafetyFilter(bars, lb, ub, solver=solver, on_infeasible=policy)


def _check_result(u, status, margins, lb, ub, policy, tol):
    assert u.shape == (2,) and np.isfinite(u).all()
    assert (u >= lb).all() and (u <= ub).all()
    if status in (FilterStatus.PASSED, FilterStatus.PROJECTED) or policy == "raise":
        assert status in (FilterStatus.PASSED, FilterStatus.PROJECTED)
        assert all(m >= -tol for m in margins)  # verified on the true condition


@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(barrier_specs, boxes, commands, commands, st.sampled_from(POLICIES))
def test_filter_never_returns_nan_or_leaves_the_box(specs, box, u1, u2, policy):
    bars, lb, ub, flt = _build(specs, box, policy)
    faulty = {b.name for b, (kind, _) in zip(bars, specs) if kind in FAULTY}
    for u in (u1, u2):  # a second call exercises "hold" and the filter's state
        try:
            res = flt.filter(np.array(u), None)
        except BarrierError as exc:  # only a barrier that really is broken may stop the filter
            assert faulty and any(repr(n) in str(exc) for n in faulty)
            event("BarrierError")
            continue
        except InfeasibleError:
            assert policy == "raise"
            event("InfeasibleError")
            continue
        event(res.status.value)
        _check_result(res.u, res.status, res.margin.values(), lb, ub, policy, flt.tol)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(barrier_specs, boxes, st.lists(commands, min_size=1, max_size=6), st.sampled_from(POLICIES))
def test_filter_batch_never_returns_nan_or_leaves_the_box(specs, box, U, policy):
    bars, lb, ub, flt = _build(specs, box, policy)
    faulty = {b.name for b, (kind, _) in zip(bars, specs) if kind in FAULTY}
    try:
        res = flt.filter_batch(np.array(U), None)
    except BarrierError as exc:
        assert faulty and any(repr(n) in str(exc) for n in faulty)
        return
    except InfeasibleError:
        assert policy == "raise"
        return
    for i in range(len(U)):
        event(res.status[i].value)
        margins = [res.margin[b.name][i] for b in bars]
        _check_result(res.u[i], res.status[i], margins, lb, ub, policy, flt.tol)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(barrier_specs, boxes, commands, st.sampled_from(["brake", "slack", "hold"]))
def test_filter_never_returns_nan_with_the_iterative_backends(specs, box, u, policy):
    for solver in ("osqp", "clarabel"):
        bars, lb, ub, flt = _build(specs, box, policy, solver=solver)
        try:
            res = flt.filter(np.array(u), None)
        except BarrierError:
            assert any(kind in FAULTY for kind, _ in specs)
            continue
        _check_result(res.u, res.status, res.margin.values(), lb, ub, policy, flt.tol)


def test_every_error_raised_is_a_safefilter_error():
    """The base class catches everything above (a caller needs one except clause)."""
    for exc in (BarrierError, InfeasibleError, InputError, ConfigError, FileFormatError, TerrainError):
        assert issubclass(exc, SafeFilterError)
