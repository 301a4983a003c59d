"""find_conflict: an irreducible infeasible subset of a filter QP's rows and box; FilterResult's one-line str."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.optimize import linprog

from safefilter.filter import Conflict, FilterResult, FilterStatus, FilterTimings, find_conflict
from safefilter.filter.results import BatchFilterResult

INF = math.inf
FREE = np.array([-INF, -INF]), np.array([INF, INF])


def _feasible(A, b, lb, ub, rows, sides, slack=1e-7):
    """Independent check: is there a u with A[rows] u ≥ b[rows] − slack and the given box
    sides widened by slack? A plain LP with the box as variable bounds."""
    n = A.shape[1]
    lo, hi = [None] * n, [None] * n
    for j, side in sides:
        if side == "lb":
            lo[j] = lb[j] - slack
        else:
            hi[j] = ub[j] + slack
    if any(l is not None and h is not None and l > h for l, h in zip(lo, hi)):
        return False
    rows = list(rows)
    if not rows:
        return True
    res = linprog(np.zeros(n), A_ub=-A[rows], b_ub=-b[rows] + slack, bounds=list(zip(lo, hi)), method="highs")
    assert res.status in (0, 2), res.message
    return res.status == 0


def _members(conflict):
    return [("row", i) for i in conflict.rows] + [("box", s) for s in conflict.box_sides]


def _check_irreducible(A, b, lb, ub, conflict):
    members = _members(conflict)

    def feasible(subset):
        rows = [i for kind, i in subset if kind == "row"]
        sides = [s for kind, s in subset if kind == "box"]
        return _feasible(A, b, lb, ub, rows, sides)

    assert not feasible(members), "the conflict itself must be infeasible"
    for size in range(len(members)):
        for subset in itertools.combinations(members, size):
            assert feasible(subset), f"proper subset {subset} of {members} is infeasible"


def test_two_contradicting_parallel_rows():
    A = np.array([[1.0], [-1.0]])
    b = np.array([1.0, 0.0])  # v ≥ 1 and −v ≥ 0
    c = find_conflict(A, b, np.array([-INF]), np.array([INF]), ["go", "stop"])
    assert c == Conflict(rows=(0, 1), barriers=("go", "stop"), box=(), box_sides=())
    assert str(c) == "infeasible: 'go' and 'stop' conflict"


def test_a_row_against_a_box_side():
    A = np.array([[1.0, 0.0]])
    b = np.array([2.0])  # v ≥ 2, but v ≤ 1
    lb, ub = np.array([-1.0, -1.5]), np.array([1.0, 1.5])
    c = find_conflict(A, b, lb, ub, ["wall"])
    assert c == Conflict(rows=(0,), barriers=("wall",), box=("u[0] ≤ 1",), box_sides=((0, "ub"),))
    assert str(c) == "infeasible: 'wall' conflicts with u[0] ≤ 1"
    named = find_conflict(A, b, lb, ub, ["wall"], components=("v", "omega"))
    assert named.box == ("v ≤ 1",)


def test_a_feasible_system_has_no_conflict():
    A = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, -1.0]])
    b = np.array([0.1, 0.1, -1.0])
    assert find_conflict(A, b, np.array([-1.0, -1.0]), np.array([1.0, 1.0]), ["a", "b", "c"]) is None
    assert find_conflict(np.zeros((0, 2)), np.zeros(0), np.array([-1.0, -1.0]), np.array([1.0, 1.0]), []) is None
    assert find_conflict(np.zeros((0, 2)), np.zeros(0), *FREE, []) is None


def test_touching_rows_count_as_feasible():
    """v ≥ 1 and v ≤ 1 (a single point), and the same off by less than tol: feasible."""
    A = np.array([[1.0], [-1.0]])
    assert find_conflict(A, np.array([1.0, -1.0]), np.array([-INF]), np.array([INF]), ["a", "b"]) is None
    assert find_conflict(A, np.array([1.0 + 1e-12, -1.0]), np.array([-INF]), np.array([INF]), ["a", "b"]) is None
    assert find_conflict(A, np.array([1.0 + 1e-6, -1.0]), np.array([-INF]), np.array([INF]), ["a", "b"]) is not None


def test_only_the_two_conflicting_rows_of_five():
    A = np.array(
        [
            [1.0, 0.0],  # 0: v ≥ -0.5
            [0.0, 1.0],  # 1: ω ≥ 0.6
            [1.0, 1.0],  # 2: v + ω ≥ -3
            [0.0, -1.0],  # 3: ω ≤ 0.2   (conflicts with 1)
            [-1.0, 0.5],  # 4: -v + ω/2 ≥ -2
        ]
    )
    b = np.array([-0.5, 0.6, -3.0, -0.2, -2.0])
    names = ["a", "b", "c", "d", "e"]
    c = find_conflict(A, b, np.array([-1.0, -1.5]), np.array([1.0, 1.5]), names)
    assert c.rows == (1, 3)
    assert c.barriers == ("b", "d")
    assert c.box == ()
    assert str(c) == "infeasible: 'b' and 'd' conflict"


def test_duplicated_linearizations_of_one_barrier():
    # 'wall' linearized three times (rows 0, 2, 4), 'speed' twice (1, 3); the first two cuts of
    # 'wall' together conflict with 'speed' row 3 and the box: v ≤ 1.
    A = np.array(
        [
            [1.0, 1.0],  # wall:  v + ω ≥ 1.5
            [0.0, 1.0],  # speed: ω ≥ -5 (slack)
            [1.0, -1.0],  # wall:  v − ω ≥ 1.5
            [0.0, -1.0],  # speed: ω ≤ 10 (slack)
            [1.0, 1.0],  # wall:  v + ω ≥ 1.5 again (an exact duplicate of row 0)
        ]
    )
    b = np.array([1.5, -5.0, 1.5, -10.0, 1.5])
    names = ["wall", "speed", "wall", "speed", "wall"]
    lb, ub = np.array([-1.0, -10.0]), np.array([1.0, 10.0])
    c = find_conflict(A, b, lb, ub, names)
    # v + ω ≥ 1.5 and v − ω ≥ 1.5 give v ≥ 1.5 > 1: one of the duplicates, row 2 and v ≤ 1
    assert c.rows in ((0, 2), (2, 4))
    assert c.barriers == ("wall",)
    assert c.box == ("u[0] ≤ 1",)
    assert str(c) == "infeasible: 'wall' conflicts with u[0] ≤ 1"
    _check_irreducible(A, b, lb, ub, c)


def test_one_barrier_conflicting_with_itself():
    A = np.array([[1.0], [-1.0], [1.0]])
    b = np.array([0.5, 0.0, -3.0])
    c = find_conflict(A, b, np.array([-INF]), np.array([INF]), ["wall", "wall", "speed"])
    assert c.rows == (0, 1)
    assert c.barriers == ("wall",)
    assert str(c) == "infeasible: 'wall' conflicts with itself (2 linearizations)"


def test_a_row_no_command_satisfies():
    A = np.array([[0.0, 0.0], [1.0, 0.0]])
    b = np.array([0.3, 0.0])  # 0 ≥ 0.3
    c = find_conflict(A, b, np.array([-1.0, -1.0]), np.array([1.0, 1.0]), ["dead", "ok"])
    assert c.rows == (0,)
    assert str(c) == "infeasible: 'dead' cannot be satisfied"
    # b = +inf is reported alone, b = -inf is no constraint
    assert find_conflict(A[1:], np.array([INF]), np.array([-1.0, -1.0]), np.array([1.0, 1.0]), ["x"]).rows == (0,)
    assert find_conflict(A, np.array([-INF, 0.0]), np.array([-1.0, -1.0]), np.array([1.0, 1.0]), ["a", "b"]) is None


def test_infinite_box_entries_are_no_constraint():
    A = np.array([[1.0, 0.0], [0.0, -1.0]])
    b = np.array([50.0, 70.0])  # v ≥ 50, ω ≤ -70
    assert find_conflict(A, b, np.array([-INF, -INF]), np.array([INF, INF]), ["a", "b"]) is None
    # only the finite side u[0] ≤ 1 can conflict; u[1] has no lower bound
    c = find_conflict(A, b, np.array([-1.0, -INF]), np.array([1.0, INF]), ["a", "b"])
    assert (c.rows, c.box, c.box_sides) == ((0,), ("u[0] ≤ 1",), ((0, "ub"),))
    c = find_conflict(A, b, np.array([-INF, -2.5]), np.array([INF, INF]), ["a", "b"])
    assert (c.rows, c.box) == ((1,), ("u[1] ≥ -2.5",))


def test_two_box_sides_and_two_barriers():
    # v + ω ≥ 2.5 and v − ω ≥ 0 with v ≤ 1, ω ≤ 1: v + ω ≤ 2 → needs both upper sides?
    # v + ω ≥ 2.5 alone conflicts with v ≤ 1, ω ≤ 1.
    A = np.array([[1.0, 1.0], [1.0, -1.0]])
    b = np.array([2.5, 0.0])
    lb, ub = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    c = find_conflict(A, b, lb, ub, ["wall", "speed"], components=("v", "omega"))
    assert (c.rows, c.box) == ((0,), ("v ≤ 1", "omega ≤ 1"))
    assert str(c) == "infeasible: 'wall' conflicts with v ≤ 1 and omega ≤ 1"
    # lb > ub: the box alone
    c = find_conflict(np.zeros((0, 1)), np.zeros(0), np.array([0.5]), np.array([0.2]), [])
    assert (c.rows, c.box) == ((), ("u[0] ≥ 0.5", "u[0] ≤ 0.2"))
    assert str(c) == "infeasible: u[0] ≥ 0.5 and u[0] ≤ 0.2 conflict"


def test_scaled_rows_give_the_same_answer():
    A = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])
    b = np.array([0.5, 0.5, -0.8, -5.0])
    lb, ub = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    c = find_conflict(A, b, lb, ub, list("abcd"))
    assert c.rows == (0, 1, 2) and c.box == ()
    k = np.array([1e-4, 1e3, 7.0, 1e-2])[:, None]
    assert find_conflict(A * k, b * k[:, 0], lb, ub, list("abcd")).rows == (0, 1, 2)


@pytest.mark.parametrize("seed", range(40))
def test_irreducible_on_random_small_infeasible_systems(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 4))
    r = int(rng.integers(1, 7))
    while True:
        A = rng.normal(size=(r, n))
        b = rng.normal(size=r) + rng.uniform(0.0, 1.5)  # pushed towards infeasible
        lb = np.where(rng.random(n) < 0.2, -INF, rng.uniform(-1.5, -0.2, n))
        ub = np.where(rng.random(n) < 0.2, INF, rng.uniform(0.2, 1.5, n))
        sides = [(j, "lb") for j in range(n) if np.isfinite(lb[j])] + [
            (j, "ub") for j in range(n) if np.isfinite(ub[j])
        ]
        if not _feasible(A, b, lb, ub, range(r), sides, slack=1e-3):  # clearly infeasible
            break
    names = [f"h{i % 3}" for i in range(r)]
    c = find_conflict(A, b, lb, ub, names)
    assert c is not None
    assert list(c.rows) == sorted(set(c.rows))
    assert c.barriers == tuple(dict.fromkeys(names[i] for i in c.rows))
    assert len(c.rows) + len(c.box) <= n + 1
    _check_irreducible(A, b, lb, ub, c)


@pytest.mark.parametrize("seed", range(10))
def test_random_feasible_systems_give_none(seed):
    rng = np.random.default_rng(100 + seed)
    n, r = 2, 6
    u_star = rng.uniform(-0.5, 0.5, n)
    A = rng.normal(size=(r, n))
    b = A @ u_star - rng.uniform(0.0, 1.0, r)  # u_star satisfies every row
    assert find_conflict(A, b, np.full(n, -1.0), np.full(n, 1.0), ["h"] * r) is None


def test_bad_input_is_refused():
    A, b = np.array([[1.0]]), np.array([0.0])
    with pytest.raises(ValueError):
        find_conflict(A, b, np.array([0.0, 0.0]), np.array([1.0]), ["a"])
    with pytest.raises(ValueError):
        find_conflict(A, b, np.array([0.0]), np.array([1.0]), ["a", "b"])
    with pytest.raises(ValueError):
        find_conflict(A, np.array([np.nan]), np.array([0.0]), np.array([1.0]), ["a"])
    with pytest.raises(ValueError):
        find_conflict(A, b, np.array([INF]), np.array([INF]), ["a"])
    with pytest.raises(ValueError):
        find_conflict(A, b, np.array([0.0]), np.array([1.0]), ["a"], components=("v", "w"))


def _result(**kw):
    base = dict(
        u=np.array([0.2, 0.2]),
        status=FilterStatus.PROJECTED,
        h_now={"wall": 0.1},
        h_next={"wall": 0.07},
        margin={"wall": 0.0},
        active={"wall": True},
        slack=0.0,
        n_linearizations=1,
        solver_status=None,
        timings=FilterTimings(0.0, 0.0, 0.0),
        message="",
        clipped=False,
    )
    base.update(kw)
    return FilterResult(**base)


def test_filter_result_str_is_one_line():
    r = _result()
    assert r.conflict is None
    assert str(r) == "projected u=[0.2, 0.2] min margin 0"
    assert repr(r).startswith("FilterResult(u=array([0.2, 0.2]), status=<FilterStatus.PROJECTED")
    assert repr(r).endswith("_conflict=None)")

    c = Conflict(rows=(0, 1), barriers=("wall", "speed"), box=("u[0] ≤ 1",), box_sides=((0, "ub"),))
    assert str(c) == "infeasible: 'wall' and 'speed' conflict with u[0] ≤ 1"
    r = _result(
        u=np.array([0.0, -0.0]),
        status=FilterStatus.FALLBACK_BRAKE,
        margin={"wall": -0.0512345, "speed": 0.3},
        _conflict=c,
    )
    assert (
        str(r) == "fallback_brake u=[0, 0] min margin -0.05123: infeasible: 'wall' and 'speed' conflict with u[0] ≤ 1"
    )
    assert "\n" not in str(r)
    assert str(_result(margin={})) == "projected u=[0.2, 0.2] min margin inf"


def test_conflict_is_frozen_and_batch_default_is_all_none():
    c = Conflict(rows=(0,), barriers=("a",), box=())
    with pytest.raises(AttributeError):
        c.rows = (1,)  # type: ignore[misc]
    batch = BatchFilterResult.nothing_verified(("a",), np.zeros((3, 2)), np.zeros(3, dtype=bool), "x", 0.0)
    assert batch.conflict.shape == (3,) and all(c is None for c in batch.conflict)
