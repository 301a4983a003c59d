"""Latency of the safety filter, measured (not asserted) on one thread.

Sections, every number measured in this process (median and p99 over many calls):

1. **QP per backend** (2 variables; 1, 3 and 10 rows): ``benchmarks/qp_latency.py``'s
   ``run()`` (updated solves, fresh set-ups, the vectorized batch).
2. **filter(), analytic barrier with its own gradient**: ``UnicycleCircleBarrier``
   (closed-form value and gradient, no torch) on (state, nominal) pairs recorded
   where the unicycle example's filter had to project. Target ≤ 50 µs.
3. **filter(), the same barrier through autograd**: a ``FunctionBarrier`` over the
   barrier's torch ``h_next``; reference: that ``h_next``'s own forward + backward
   (gradient w.r.t. u) + forward (the check), in the same process. Target ≤ 2×.
4. **filter(), a CNN barrier** (90,649 parameters, float32) on a 100 × 40 patch; the
   command enters as two constant input channels, so the gradient w.r.t. u runs the
   full backward through the convolutions. ``h_now`` is the network at the
   previous command (one more forward). Reference: the barrier's own forward, and
   forward + backward (the CNN and an affine rescaling), timed alone, interleaved
   with the filter calls. The filter needs one forward + backward
   (linearize) and one forward (check), plus one forward for ``h_now``; the overhead
   is reported both against "linearize + check" (the target's count, ≤ 15 %) and
   against "h_now + linearize + check" (every network evaluation the call makes).
   Also measured: a command that passes (the filter needs h_now and the value of
   h_next(u_nom): two forwards, no backward — the lazy linearization), and the same
   barrier with ``begin_linearize_with_now`` evaluating h_now and h_next(u0) as one
   batch of 2 (against the same evaluations done by hand).
5. **filter_batch() of 1024 commands** with the analytic barrier (1024 robots):
   µs per command of the QP part (``timings.qp_s``; target ≤ 2) and of the whole call.
6. **filter(), a control-affine CBF** (``ControlAffineBarrier``: kinematic unicycle,
   h = ‖p − c‖² − r², one exact row) with ∇h supplied (numpy; target ≤ 20 µs) and by
   autograd (target ≤ 80 µs), on commands that project and that pass; reference: the
   closed-form QP alone on the same row, in the same run.
7. **m disc obstacles as one vector barrier** (``ControlAffineBarrier(rows=m)``, ∇h
   supplied) for m = 1, 10, 50, 200 on every installed backend (target: 50 rows
   ≤ 150 µs on OSQP or Clarabel), beside the same 50 discs as 50 scalar discrete-time
   ``FunctionBarrier`` objects (the only way before vector barriers) and as one
   vector ``FunctionBarrier`` through autograd.

8. **filter(), the shipped T-CBF** on the observations of two MPPI drives (below).
9. **filter(), the ONNX T-CBF next to the torch T-CBF** (``safefilter export --onnx``; needs the
   ``onnx`` extra): :class:`~safefilter.barriers.tcbf.OnnxTCBFBarrier` (onnxruntime, NumPy, the
   exact forward-mode gradient) against :class:`~safefilter.barriers.tcbf.TCBFBarrier` (torch,
   autograd), each as ``from_dir`` / ``from_file`` read them (γ and the guard from the files), with
   the analytic and with the learned dynamics, on the same fresh observations of section 8's drives,
   interleaved: per-step filter() time (medians, p99, the ratio of the medians) and the agreement —
   max |Δh| (h_now, h_next at u_nom), of the gradient at u_nom (relative to max(1, |∇h|)), max |Δu|
   of the filtered commands, the share of steps within
   1e-4, equal statuses — and the same agreement with the central-difference gradient
   (``gradient="fd"``) and, as the floor float32 rounding sets, of the torch barrier run in float64
   (its network and learned dynamics in float64). The export goes to a temporary folder
   (``--onnx-dir`` reuses one).

Run ``python benchmarks/filter_latency.py [--n-iter N] [--skip-qp] [--sections 8,9] [--onnx-dir DIR]``.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from safefilter import ControlAffineBarrier, FilterStatus, FunctionBarrier, SafetyFilter, UnicycleCircleBarrier
from safefilter.barriers.analytic import go_to_goal, unicycle_step
from safefilter.barriers.base import Barrier, LazyLinearization

# the unicycle example's set-up (examples/unicycle_obstacle.py)
OBSTACLE, RADIUS, DT = (2.0, 0.1), 0.5, 0.05
U_MIN, U_MAX = (0.0, -2.0), (1.0, 2.0)
WEIGHTS = (1.0, 0.01)


def stats(seconds: list[float] | np.ndarray) -> tuple[float, float]:
    """(median, p99) in µs."""
    a = np.asarray(seconds) * 1e6
    return float(np.median(a)), float(np.percentile(a, 99))


def time_each(fn: Callable[[int], object], count: int, warmup: int = 50) -> np.ndarray:
    """Wall time [s] of ``fn(i)`` for i in range(count), after ``warmup`` untimed calls."""
    for i in range(warmup):
        fn(i)
    out = np.empty(count)
    clock = time.perf_counter
    for i in range(count):
        t = clock()
        fn(i)
        out[i] = clock() - t
    return out


def time_interleaved(fns: dict[str, Callable[[int], object]], count: int, warmup: int = 20) -> dict[str, np.ndarray]:
    """Wall times [s] of several callables measured in turn (round robin), so that
    load from other processes hits all of them alike; ``fn(i)`` for i in range(count)."""
    for i in range(warmup):
        for fn in fns.values():
            fn(i)
    out = {k: np.empty(count) for k in fns}
    clock = time.perf_counter
    for i in range(count):
        for k, fn in fns.items():
            t = clock()
            fn(i)
            out[k][i] = clock() - t
    return out


# ------------------------------------------------------------------------------ cases
def projected_cases(seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """(state, nominal command) pairs where the example's filter projects.

    Drives the unicycle example from a few start points and keeps every step at
    which the filter returned PROJECTED.
    """
    rng = np.random.default_rng(seed)
    bar = UnicycleCircleBarrier(OBSTACLE, RADIUS, dt=DT, lookahead=0.2, gamma=0.2)
    flt = SafetyFilter([bar], U_MIN, U_MAX, weights=WEIGHTS)
    cases = []
    for _ in range(8):
        state = np.array([0.0, rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3)])
        for _ in range(300):
            u_nom = go_to_goal(state, np.array([4.0, 0.0]))
            res = flt.filter(u_nom, state)
            if res.status is FilterStatus.PROJECTED:
                cases.append((state.copy(), u_nom))
            state = unicycle_step(state, res.u, DT)
    return cases


# ------------------------------------------------------------------------------ 1. QP
def bench_qp(n_iter: int, seed: int) -> list[dict]:
    path = Path(__file__).with_name("qp_latency.py")
    if not path.exists():
        print("(benchmarks/qp_latency.py not found: QP section skipped)")
        return []
    spec = importlib.util.spec_from_file_location("qp_latency", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.run(n_iter, seed=seed, progress=True)


# ------------------------------------------------------------------------------ 2.-3. analytic
def bench_analytic(cases, n_iter: int) -> dict:
    bar = UnicycleCircleBarrier(OBSTACLE, RADIUS, dt=DT, lookahead=0.2, gamma=0.2)
    flt = SafetyFilter([bar], U_MIN, U_MAX, weights=WEIGHTS)
    k = len(cases)
    statuses = [flt.filter(u, s).status for s, u in cases]
    t_proj = time_each(lambda i: flt.filter(cases[i % k][1], cases[i % k][0]), n_iter)
    # the pass-through path: a command that is already safe
    far = np.array([0.0, 0.0, 0.0])
    t_pass = time_each(lambda i: flt.filter(np.array([0.3, 0.1]), far), n_iter)
    return dict(
        projected=stats(t_proj), passed=stats(t_pass),
        share_projected=sum(s is FilterStatus.PROJECTED for s in statuses) / k,
    )


def bench_autograd(cases, n_iter: int) -> dict:
    bar = UnicycleCircleBarrier(OBSTACLE, RADIUS, dt=DT, lookahead=0.2, gamma=0.2)
    auto = FunctionBarrier(h_now=bar.h_now, h_next=bar.h_next, gamma=bar.gamma, name="obstacle")
    flt = SafetyFilter([auto], U_MIN, U_MAX, weights=WEIGHTS)
    fast = SafetyFilter([bar], U_MIN, U_MAX, weights=WEIGHTS)
    k = len(cases)
    answers = [fast.filter(u, s).u for s, u in cases]
    diff = max(float(np.abs(flt.filter(u, s).u - a).max()) for (s, u), a in zip(cases, answers))

    def reference(i: int) -> None:
        """The barrier's own torch forward + backward (∂h/∂u) + forward (check)."""
        s, u = cases[i % k]
        ut = torch.from_numpy(u.copy()).requires_grad_(True)
        h = bar.h_next(s, ut)
        (g,) = torch.autograd.grad(h, ut)
        h.item(), g.numpy()
        with torch.no_grad():
            bar.h_next(s, torch.from_numpy(answers[i % k])).item()

    t = time_interleaved(
        dict(filter=lambda i: flt.filter(cases[i % k][1], cases[i % k][0]), reference=reference), n_iter
    )
    return dict(filter=stats(t["filter"]), reference=stats(t["reference"]), max_diff=diff)


# ------------------------------------------------------------------------------ 4. CNN
class PatchCNN(nn.Module):
    """h(patch, u): 100 × 40 patch plus the command as two constant channels → scalar.

    A T-CBF-like trunk (a non-overlapping 2 × 2 stem of stride 2, then 3 × 3 convolutions
    of stride 2: 3→8→16→32→32 channels, 100 × 40 → 7 × 3), SiLU, then 672 → 112 → 1:
    90,649 parameters. The command enters at the input, so ∂h/∂u needs the full
    input-gradient pass, as in T-CBF, where u moves the patch.
    """

    def __init__(self) -> None:
        super().__init__()
        act = nn.SiLU
        self.trunk = nn.Sequential(
            nn.Conv2d(3, 8, 2, stride=2), act(),
            nn.Conv2d(8, 16, 3, stride=2, padding=1), act(),
            nn.Conv2d(16, 32, 3, stride=2, padding=1), act(),
            nn.Conv2d(32, 32, 3, stride=2, padding=1), act(),
        )
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(32 * 7 * 3, 112), act(), nn.Linear(112, 1))

    def forward(self, patch: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """patch (B, 1, 100, 40), u (B, 2) → h (B,)."""
        B, _, H, W = patch.shape
        cmd = u[:, :, None, None].expand(B, 2, H, W)
        return self.head(self.trunk(torch.cat([patch, cmd], dim=1))).squeeze(-1)


def bench_cnn(n_iter: int, seed: int) -> dict:
    torch.manual_seed(seed)
    net = PatchCNN().float().eval()
    n_params = sum(p.numel() for p in net.parameters())
    gen = torch.Generator().manual_seed(seed)
    patch_now = torch.rand((1, 1, 100, 40), generator=gen) - 0.5
    patch_next = torch.rand((1, 1, 100, 40), generator=gen) - 0.5
    patches = torch.cat([patch_now, patch_next])
    u_prev = torch.tensor([[0.5, 0.0]])
    u_nom = np.array([0.8, 0.3])
    gamma = 0.3
    with torch.no_grad():
        h0 = float(net(patch_now, u_prev))
    u0 = torch.tensor(u_nom, dtype=torch.float32)[None].requires_grad_(True)
    hn = net(patch_next, u0)[0]
    (g0,) = torch.autograd.grad(hn, u0)
    # an untrained network barely depends on u: scale h_next to a unit gradient and shift it
    # so that u_nom violates the condition by 0.01 (one linearization then suffices)
    scale = 1.0 / float(g0.norm())
    offset = (1 - gamma) * h0 - scale * hn.item() - 1e-2

    def h_now(obs):
        return net(obs["patch_now"], obs["u_prev"])[0]

    def h_next(obs, u):
        return scale * net(obs["patch_next"], u.reshape(1, 2))[0] + offset

    def h_next_pass(obs, u):  # the same network, shifted so that u_nom satisfies it by 0.01
        return h_next(obs, u) + 2e-2

    class JointCNN(Barrier):
        """The same barrier with ``begin_linearize_with_now`` evaluating h_now and h_next(u0) as
        one batch of 2 (what the hook is for on a GPU)."""

        def h_now(self, obs):
            return h_now(obs)

        def h_next(self, obs, u):
            return h_next(obs, u)

        def begin_linearize_with_now(self, obs, u0):
            u = self._command_tensor(u0).requires_grad_(True)
            with torch.enable_grad():
                h = net(patches, torch.cat([obs["u_prev"], u.reshape(1, 2)]))
            hx = scale * h[1] + offset

            def grad() -> np.ndarray:
                return torch.autograd.grad(hx, u)[0].numpy().astype(np.float64)

            return h[0].item(), LazyLinearization(hx.item(), grad_fn=grad)

    obs = dict(patch_now=patch_now, patch_next=patch_next, u_prev=u_prev)
    bar = FunctionBarrier(h_now=h_now, h_next=h_next, gamma=gamma, name="cnn", dtype=torch.float32)
    flt = SafetyFilter([bar], [-0.8, -2.0], [2.1, 2.0])
    res = flt.filter(u_nom, obs)
    x = res.u
    bar_pass = FunctionBarrier(h_now=h_now, h_next=h_next_pass, gamma=gamma, name="cnn", dtype=torch.float32)
    flt_pass = SafetyFilter([bar_pass], [-0.8, -2.0], [2.1, 2.0])
    status_pass = flt_pass.filter(u_nom, obs).status.value
    flt_joint = SafetyFilter([JointCNN(name="cnn", gamma=gamma, dtype=torch.float32)], [-0.8, -2.0], [2.1, 2.0])
    joint = flt_joint.filter(u_nom, obs)
    joint_diff = float(np.abs(joint.u - x).max())

    u32, x32 = u_nom.astype(np.float32), x.astype(np.float32)

    def fwd(i: int) -> None:
        """The barrier's own forward: h_next at the returned command (the check)."""
        with torch.no_grad():
            h_next(obs, torch.from_numpy(x32)).item()

    def fwd_bwd(i: int) -> None:
        """The barrier's own forward + backward: h_next and ∂h_next/∂u at u_nom (the linearization)."""
        u = torch.from_numpy(u32.copy()).requires_grad_(True)
        h = h_next(obs, u)
        (g,) = torch.autograd.grad(h, u)
        h.item(), g.numpy()

    def needed(i: int) -> None:
        fwd_bwd(i)
        fwd(i)

    def all_evals(i: int) -> None:
        with torch.no_grad():
            h_now(obs).item()
        needed(i)

    def pass_evals(i: int) -> None:
        """What a passing command needs: h_now and h_next(u_nom), two forwards."""
        with torch.no_grad():
            h_now(obs).item()
            h_next_pass(obs, torch.from_numpy(u32)).item()

    def joint_evals(i: int) -> None:
        """One batch-2 forward + backward (h_now and h_next(u_nom)), then the check forward."""
        u = torch.from_numpy(u32.copy()).requires_grad_(True)
        h = net(patches, torch.cat([u_prev, u.reshape(1, 2)]))
        (g,) = torch.autograd.grad(scale * h[1] + offset, u)
        h.tolist(), g.numpy()
        fwd(i)

    t = time_interleaved(
        dict(
            filter=lambda i: flt.filter(u_nom, obs), fwd=fwd, fwd_bwd=fwd_bwd, needed=needed, all_evals=all_evals,
            filter_pass=lambda i: flt_pass.filter(u_nom, obs), pass_evals=pass_evals,
            filter_joint=lambda i: flt_joint.filter(u_nom, obs), joint_evals=joint_evals,
        ),
        n_iter,
    )
    return dict(n_params=n_params, status=res.status.value, n_lin=res.n_linearizations, status_pass=status_pass,
                joint_status=joint.status.value, joint_diff=joint_diff, **{k: stats(v) for k, v in t.items()})


# ------------------------------------------------------------------------------ 5. batch
def bench_batch(cases, reps: int, batch: int = 1024, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    pick = rng.integers(0, len(cases), size=batch)
    S = np.array([cases[i][0] for i in pick])
    U = np.array([cases[i][1] for i in pick])
    bar = UnicycleCircleBarrier(OBSTACLE, RADIUS, dt=DT, lookahead=0.2, gamma=0.2)
    flt = SafetyFilter([bar], U_MIN, U_MAX, weights=WEIGHTS)
    res = flt.filter_batch(U, S)
    qp, total = [], []
    for _ in range(reps):
        r = flt.filter_batch(U, S)
        qp.append(r.timings.qp_s / batch)
        total.append(r.timings.total_s / batch)
    t_loop = time_each(lambda i: flt.filter(U[i % batch], S[i % batch]), batch, warmup=10)
    return dict(
        qp=stats(qp), total=stats(total), loop=stats(t_loop),
        share_projected=float((res.status == FilterStatus.PROJECTED).mean()),
    )


# ------------------------------------------------------------------------------ 6.-7. control-affine
def unicycle_g(x) -> np.ndarray:
    th = float(x[2])
    return np.array([[np.cos(th), 0.0], [np.sin(th), 0.0], [0.0, 1.0]])


def disc_barrier(centres: np.ndarray, radius: float, *, grad: bool) -> ControlAffineBarrier:
    """m discs around a kinematic unicycle (x, y, θ), u = (v, ω): h_j = ‖p − c_j‖² − r², α(h) = h."""
    m = centres.shape[0]
    zeros = np.zeros(3)
    ct = torch.as_tensor(centres)

    def h(x):
        if isinstance(x, torch.Tensor):
            return ((x[None, :2] - ct) ** 2).sum(1) - radius**2
        d = x[None, :2] - centres
        return (d * d).sum(1) - radius**2

    def grad_h(x):
        out = np.zeros((m, 3))
        out[:, :2] = 2.0 * (x[None, :2] - centres)
        return out

    return ControlAffineBarrier(
        h, lambda x: zeros, unicycle_g, grad_h=grad_h if grad else None, rows=m if m > 1 else None, name="discs"
    )


def disc_cases(centres: np.ndarray, radius: float, count: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """(state, u_nom) pairs: safe states between the discs, full speed ahead."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < count:
        x = np.array([rng.uniform(0.0, 5.0), rng.uniform(-2.0, 2.0), rng.uniform(-np.pi, np.pi)])
        if (((x[None, :2] - centres) ** 2).sum(1) > (radius + 0.05) ** 2).all():
            out.append((x, np.array([1.0, rng.uniform(-0.5, 0.5)])))
    return out


def bench_control_affine(n_iter: int, seed: int) -> dict:
    centre = np.array([[2.0, 0.0]])
    rng = np.random.default_rng(seed)
    proj, passing = [], []
    probe = SafetyFilter([disc_barrier(centre, 0.5, grad=True)], [0.0, -2.0], [1.0, 2.0])
    while len(proj) < 200 or len(passing) < 200:
        x = np.array([rng.uniform(0.5, 1.6), rng.uniform(-0.6, 0.6), rng.uniform(-0.5, 0.5)])
        u = np.array([1.0, rng.uniform(-0.5, 0.5)])
        st = probe.filter(u, x).status
        if st is FilterStatus.PROJECTED and len(proj) < 200:
            proj.append((x, u))
        elif st is FilterStatus.PASSED and len(passing) < 200:
            passing.append((x, u))
    from safefilter.qp.registry import make_solver

    # the closed-form QP alone on the same rows (plain lists, as the filter's exact path hands them)
    qp = make_solver("closed_form")
    rows = []
    for x, u in proj:
        _, A, c = disc_barrier(centre, 0.5, grad=True).rows_at(x)
        rows.append((A.tolist(), (-c).tolist(), (-u).tolist()))
    P, lb, ub = [[1.0, 0.0], [0.0, 1.0]], [0.0, -2.0], [1.0, 2.0]
    # h's own forward + backward through torch (what autograd must do at least)
    ct = torch.as_tensor(centre)

    def h_fwd_bwd(i: int) -> None:
        xt = torch.from_numpy(proj[i % 200][0].copy()).requires_grad_(True)
        h = ((xt[None, :2] - ct) ** 2).sum(1) - 0.25
        torch.autograd.grad(h[0], xt)

    own_bar = disc_barrier(centre, 0.5, grad=True)
    own = SafetyFilter([own_bar], [0.0, -2.0], [1.0, 2.0])
    auto = SafetyFilter([disc_barrier(centre, 0.5, grad=False)], [0.0, -2.0], [1.0, 2.0])

    def callables(i: int) -> None:
        """What the user's h, grad_h, f and g cost at one state (every filter call makes these calls)."""
        x = proj[i % 200][0]
        own_bar._h(x), own_bar._grad_h(x), own_bar._f(x), own_bar._g(x)
    t = time_interleaved(
        dict(
            qp=lambda i: qp.solve_lists(P, rows[i % 200][2], rows[i % 200][0], rows[i % 200][1], lb, ub),
            grad_h_projected=lambda i: own.filter(proj[i % 200][1], proj[i % 200][0]),
            grad_h_passed=lambda i: own.filter(passing[i % 200][1], passing[i % 200][0]),
            autograd_projected=lambda i: auto.filter(proj[i % 200][1], proj[i % 200][0]),
            autograd_passed=lambda i: auto.filter(passing[i % 200][1], passing[i % 200][0]),
            h_fwd_bwd=h_fwd_bwd,
            callables=callables,
        ),
        max(500, n_iter // 2),
    )
    return {k: stats(v) for k, v in t.items()}


def bench_many_rows(n_iter: int, seed: int) -> dict:
    from safefilter.qp.registry import available_solvers

    radius = 0.15
    rng = np.random.default_rng(seed)
    all_centres = np.column_stack([rng.uniform(0.0, 5.0, 200), rng.uniform(-2.0, 2.0, 200)])
    solvers = [s for s in ("closed_form", "osqp", "clarabel") if s in available_solvers()]
    solvers += [s for s in available_solvers() if s.startswith("qpsolvers:")]
    table: dict = {}
    count = max(200, n_iter // 10)
    for m in (1, 10, 50, 200):
        centres = all_centres[:m]
        cases = disc_cases(centres, radius, 200, seed + m)
        for solver in solvers:
            flt = SafetyFilter([disc_barrier(centres, radius, grad=True)], [0.0, -2.0], [1.0, 2.0], solver=solver)
            res = [flt.filter(u, x) for x, u in cases]
            share = float(np.mean([r.status is FilterStatus.PROJECTED for r in res]))
            fallbacks = sum(r.status not in (FilterStatus.PASSED, FilterStatus.PROJECTED) for r in res)
            t = time_each(lambda i: flt.filter(cases[i % 200][1], cases[i % 200][0]), count)
            # the solver's own time inside those calls (the calls that solved a QP)
            qp_s = [r.timings.qp_s for r in (flt.filter(u, x) for x, u in cases) if r.timings.qp_s > 0]
            qp = stats(qp_s) if qp_s else (math.nan, math.nan)
            table[(m, solver)] = dict(t=stats(t), projected=share, fallbacks=fallbacks, qp=qp)
    # 50 discs the old way: 50 scalar discrete-time FunctionBarriers (one unicycle step, autograd), and one vector
    centres = torch.as_tensor(all_centres[:50])
    cases = disc_cases(all_centres[:50], radius, 200, seed + 50)

    def step(x, u):
        x = torch.as_tensor(x, dtype=torch.float64)
        return torch.stack([x[0] + DT * u[..., 0] * torch.cos(x[2]), x[1] + DT * u[..., 0] * torch.sin(x[2])], -1)

    def vec_next(x, u):
        return ((step(x, u)[..., None, :] - centres) ** 2).sum(-1) - radius**2

    def vec_now(x):
        return ((torch.as_tensor(x[:2])[None, :] - centres) ** 2).sum(-1) - radius**2

    scalars = [
        FunctionBarrier(lambda x, j=j: vec_now(x)[j], lambda x, u, j=j: vec_next(x, u)[..., j], gamma=0.5, name=f"d{j}")
        for j in range(50)
    ]
    vector = FunctionBarrier(vec_now, vec_next, gamma=0.5, name="d", rows=50)
    old = dict(
        scalar_50=SafetyFilter(scalars, [0.0, -2.0], [1.0, 2.0], solver="osqp"),
        vector_50=SafetyFilter([vector], [0.0, -2.0], [1.0, 2.0], solver="osqp"),
    )
    for k, flt in old.items():
        res = [flt.filter(u, x) for x, u in cases]
        t = time_each(lambda i: flt.filter(cases[i % 200][1], cases[i % 200][0]), max(100, n_iter // 50), warmup=10)
        table[k] = dict(t=stats(t), projected=float(np.mean([r.status is FilterStatus.PROJECTED for r in res])))
    return dict(table=table, solvers=solvers)


# ------------------------------------------------------------------------------ 8. T-CBF on an episode
class _Recorder:
    """A filter wrapper that keeps every (u_nom, observation pieces) pair it is given."""

    def __init__(self, flt: SafetyFilter) -> None:
        self.flt, self.rows = flt, []

    def filter(self, u_nom, obs):
        self.rows.append((np.array(u_nom, dtype=float), obs.state.copy(), obs.heightmap, obs.last_command.copy(), obs.dt))
        return self.flt.filter(u_nom, obs)

    def reset(self) -> None:
        self.flt.reset()

    @property
    def barriers(self):
        return self.flt.barriers


def tcbf_episode_cases(steps: int = 120, testbeds: int = 2, seed: int = 0) -> list[tuple]:
    """(u_nom, state, local map, last command, dt) along T-CBF-filtered MPPI drives (K = 800, T = 10,
    slack policy, as benchmarks/closed_loop.py) on medium *training-split* testbeds (seeds from 200 on)."""
    from safefilter.barriers.tcbf import TCBFBarrier, load_default
    from safefilter.loop.episode import run_episode
    from safefilter.nominal import GoalStabilityMPC
    from safefilter.sim import TerrainEnv
    from safefilter.terrain.generate import generate, testbed_seeds

    box = ((-0.8, -1.5), (1.0, 1.5))
    rows: list[tuple] = []
    for tb_seed in testbed_seeds("medium", testbeds, split="train", offset=200):
        tb = generate("medium", seed=tb_seed)
        env = TerrainEnv(heightmap=tb.heightmap, start=tb.start, goal=tb.goal, timeout=30.0)
        planner = GoalStabilityMPC(samples=800, horizon=10, u_min=box[0], u_max=box[1])
        rec = _Recorder(SafetyFilter([TCBFBarrier(load_default())], *box, on_infeasible="slack"))
        run_episode(env, planner, rec, seed=seed, max_steps=steps)
        rows += rec.rows
    return rows


def bench_tcbf(cases: list[tuple], reps: int) -> dict:
    """filter() of the shipped T-CBF on fresh observations (the cache emptied before each call), with
    the verify pass keeping its graph and the call's values kept (today) and without either (every
    evaluation anew), and as ``TCBFBarrier.from_file()`` builds it (with the guard file beside the
    model; its guard checked by the NumPy twin, today, and in torch), interleaved with the network's
    own forward + backward at batch 1 (gradients w.r.t. the patch and u, as in the filter, where the
    patch depends on u) on the patches of the same observations."""
    from safefilter.barriers.observation import TerrainObservation
    from safefilter.barriers.tcbf import TCBFBarrier, load_default
    from safefilter.filter.engine import SingleEvaluator
    from safefilter.terrain.patches import extract_patches_torch

    box = ((-0.8, -1.5), (1.0, 1.5))
    bar = TCBFBarrier(load_default())
    flt = SafetyFilter([bar], *box, on_infeasible="slack")
    guarded = SafetyFilter([TCBFBarrier.from_file()], *box, on_infeasible="slack")  # as shipped: with its guard
    obs = [TerrainObservation(state=s, heightmap=hm, last_command=lc, dt=dt) for _, s, hm, lc, dt in cases]
    inputs = []
    for o in obs:
        prep = bar._prepare(o)
        with torch.no_grad():
            patch = extract_patches_torch(
                prep.map_tensor, prep.state[[0, 1, 5]][None], bar.patch_spec, z_ref=prep.state[2:3], nan_unknown=True
            ).heights
        inputs.append((patch, torch.tensor(o.last_command, dtype=bar.dtype)[None], prep.state[3:5][None]))
        o.cache.clear()
    count = {"h_next": 0, "backward": 0}
    real_h_next, real_grad = TCBFBarrier.h_next, torch.autograd.grad

    def counted_h_next(self, o, u):
        count["h_next"] += 1
        return real_h_next(self, o, u)

    def counted_grad(*a, **k):
        count["backward"] += 1
        return real_grad(*a, **k)

    statuses: dict = {}

    def call(reuse: bool) -> Callable[[int], object]:
        def fn(i: int) -> None:
            k = i % len(obs)
            obs[k].cache.clear()
            SingleEvaluator.reuse_verify = SingleEvaluator.reuse_values = reuse
            r = flt.filter(cases[k][0], obs[k])
            statuses.setdefault(reuse, []).append(r.status.value)

        return fn

    def call_guarded(numpy_guard: bool) -> Callable[[int], object]:
        def fn(i: int) -> None:
            k = i % len(obs)
            obs[k].cache.clear()
            TCBFBarrier.numpy_guard = numpy_guard
            guarded.filter(cases[k][0], obs[k])

        return fn

    def net_fwd_bwd(i: int) -> None:
        patch, u, att = inputs[i % len(inputs)]
        p, uu = patch.clone().requires_grad_(True), u.clone().requires_grad_(True)
        real_grad(bar.model(p, uu, att).sum(), (p, uu))

    def net_fwd(i: int) -> None:
        patch, u, att = inputs[i % len(inputs)]
        with torch.no_grad():
            bar.model(patch, u, att)

    count_of = {}
    try:
        TCBFBarrier.h_next = counted_h_next  # type: ignore[method-assign]
        torch.autograd.grad = counted_grad  # type: ignore[assignment]
        for reuse in (False, True):  # passes per call over one sweep of the episode
            count.update(h_next=0, backward=0)
            for i in range(len(obs)):
                call(reuse)(i)
            count_of[reuse] = (count["h_next"] / len(obs), count["backward"] / len(obs))
    finally:
        TCBFBarrier.h_next = real_h_next  # type: ignore[method-assign]
        torch.autograd.grad = real_grad  # type: ignore[assignment]
    statuses.clear()
    times = time_interleaved(
        {
            "reuse": call(True),
            "plain": call(False),
            "guard_numpy": call_guarded(True),
            "guard_torch": call_guarded(False),
            "net_fwd_bwd": net_fwd_bwd,
            "net_fwd": net_fwd,
        },
        count=reps * len(obs),
        warmup=10,
    )
    SingleEvaluator.reuse_verify = SingleEvaluator.reuse_values = True
    TCBFBarrier.numpy_guard = True
    share = {k: {s: v.count(s) / len(v) for s in set(v)} for k, v in statuses.items()}
    return {k: stats(v) for k, v in times.items()} | {"passes": count_of, "n_obs": len(obs), "statuses": share}


# ------------------------------------------------------------------------------ 9. ONNX T-CBF
def bench_onnx(cases: list[tuple], reps: int, onnx_dir: str | None = None) -> dict:
    """The ONNX T-CBF next to the torch T-CBF on the same fresh observations (module docstring, 9.)."""
    import tempfile

    from safefilter.barriers.observation import TerrainObservation
    from safefilter.barriers.tcbf import OnnxTCBFBarrier, TCBFBarrier, load_default
    from safefilter.barriers.tcbf.onnx_export import export_onnx
    from safefilter.dynamics.learned import load_default_dynamics

    box = ((-0.8, -1.5), (1.0, 1.5))
    tmp = None
    if onnx_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="safefilter-onnx-")
        onnx_dir = tmp.name
        t0 = time.perf_counter()
        export_onnx(onnx_dir)
        export_s = time.perf_counter() - t0
    else:
        export_s = float("nan")

    def obs_list() -> list:
        return [TerrainObservation(state=s, heightmap=hm, last_command=lc, dt=dt) for _, s, hm, lc, dt in cases]

    out: dict = {"n_obs": len(cases), "export_s": export_s}
    try:
        for variant in ("analytic", "learned"):
            learned = variant == "learned"
            torch_bar = TCBFBarrier.from_file(model_dynamics=load_default_dynamics() if learned else None)
            onnx_bar = OnnxTCBFBarrier.from_dir(onnx_dir, learned_dynamics=learned)
            fd_bar = OnnxTCBFBarrier.from_dir(onnx_dir, learned_dynamics=learned, gradient="fd")
            dyn64 = load_default_dynamics() if learned else None
            if dyn64 is not None:
                dyn64.net.double()
            # the same torch barrier in float64: how far float32 rounding alone moves the filtered commands
            torch64 = TCBFBarrier(load_default().double(), gamma=torch_bar.gamma, guard=torch_bar.guard,
                                  model_dynamics=dyn64)  # fmt: skip
            filters = {k: SafetyFilter([b], *box, on_infeasible="slack")
                       for k, b in (("torch", torch_bar), ("onnx", onnx_bar), ("fd", fd_bar), ("float64", torch64))}  # fmt: skip
            obs = {k: obs_list() for k in filters}
            res = {k: [filters[k].filter(c[0], o) for c, o in zip(cases, obs[k])] for k in filters}
            dh = max(
                max(abs(torch_bar.h_now(a) - onnx_bar.h_now(b)),
                    abs(torch_bar.evaluate_next(a, c[0]) - onnx_bar.evaluate_next(b, c[0])))
                for c, a, b in zip(cases, obs["torch"], obs["onnx"])
            )  # fmt: skip
            dg = max(
                float(np.abs(ga - gb).max() / max(1.0, np.abs(ga).max()))
                for ga, gb in (
                    (torch_bar.linearize(a, c[0]).grad, onnx_bar.linearize(b, c[0]).grad)
                    for c, a, b in zip(cases, obs["torch"], obs["onnx"])
                )
            )
            agree = {}
            for k in ("onnx", "fd", "float64"):
                du = np.array([np.abs(r1.u - r2.u).max() for r1, r2 in zip(res["torch"], res[k])])
                same = sum(r1.status is r2.status for r1, r2 in zip(res["torch"], res[k]))
                agree[k] = dict(max_du=float(du.max()), median_du=float(np.median(du)),
                                within=float((du <= 1e-4).mean()), same_status=same)  # fmt: skip
            statuses = [r.status.value for r in res["torch"]]

            def call(flt: SafetyFilter, observations: list) -> Callable[[int], object]:
                def fn(i: int) -> None:
                    j = i % len(cases)
                    observations[j].cache.clear()
                    flt.filter(cases[j][0], observations[j])

                return fn

            t = time_interleaved(
                {k: call(filters[k], obs[k]) for k in ("torch", "onnx")}, count=reps * len(cases), warmup=10
            )
            out[variant] = dict(
                torch=stats(t["torch"]), onnx=stats(t["onnx"]), max_dh=dh, max_dg=dg, agree=agree,
                statuses={v: statuses.count(v) / len(statuses) for v in sorted(set(statuses))},
            )  # fmt: skip
    finally:
        if tmp is not None:
            tmp.cleanup()
    return out


# ------------------------------------------------------------------------------ main
def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-iter", type=int, default=5000, help="timed calls per measurement")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--skip-qp", action="store_true", help="skip the QP backend section")
    parser.add_argument(
        "--sections", default="1,2,3,4,5,6,7,8,9", help="comma-separated section numbers to run (default: all)"
    )
    parser.add_argument("--onnx-dir", default=None, help="section 9: an existing `safefilter export --onnx` folder")
    parser.add_argument(
        "--tcbf-testbeds", type=int, default=2, help="sections 8 and 9: medium training testbeds driven (120 steps each)"
    )
    args = parser.parse_args(argv)
    wanted = {int(k) for k in args.sections.split(",") if k.strip()}
    torch.set_num_threads(1)
    n = args.n_iter

    section_of = dict(qp=1, analytic=2, autograd=3, cnn=4, batch=5, control_affine=6, many_rows=7, tcbf=8, onnx=9)
    steps = ["cases"] + [k for k, v in section_of.items() if v in wanted]
    bar = tqdm(steps, desc="filter latency", leave=False, file=sys.stderr)
    results: dict = {}
    tcbf_cases = None  # the drives of sections 8 and 9, recorded once
    for step in bar:
        bar.set_postfix_str(step)
        if step == "cases":
            cases = projected_cases(args.seed)
        elif step == "qp":
            results["qp"] = [] if args.skip_qp else bench_qp(max(200, n // 2), args.seed)
        elif step == "analytic":
            results["analytic"] = bench_analytic(cases, n)
        elif step == "autograd":
            results["autograd"] = bench_autograd(cases, n)
        elif step == "cnn":
            results["cnn"] = bench_cnn(max(200, n // 5), args.seed)
        elif step == "batch":
            results["batch"] = bench_batch(cases, reps=max(20, n // 100), seed=args.seed)
        elif step == "control_affine":
            results["control_affine"] = bench_control_affine(n, args.seed)
        elif step == "many_rows":
            results["many_rows"] = bench_many_rows(n, args.seed)
        elif step in ("tcbf", "onnx"):
            if tcbf_cases is None:
                tcbf_cases = tcbf_episode_cases(testbeds=args.tcbf_testbeds, seed=args.seed)
            if step == "tcbf":
                results["tcbf"] = bench_tcbf(tcbf_cases, reps=max(1, n // 2000))
            else:
                results["onnx"] = bench_onnx(tcbf_cases, reps=max(1, n // 2000), onnx_dir=args.onnx_dir)

    print(f"safefilter filter latency — torch {torch.__version__}, 1 thread; µs (median / p99)")
    print(f"cases: {len(cases)} (state, u_nom) pairs where the unicycle example's filter projects\n")
    _report(results)


def _report(results: dict) -> None:
    """Print every section that was run."""
    if results.get("qp"):
        print("1. QP solve, 2 variables (benchmarks/qp_latency.py)")
        print(f"   {'solver':<20}{'mode':<9}{'m':>3}{'median':>10}{'p99':>10}")
        for r in results["qp"]:
            print(f"   {r['solver']:<20}{r['mode']:<9}{r['m']:>3}{r['median_us']:>10.2f}{r['p99_us']:>10.2f}")
        print()
    if "analytic" in results:
        a = results["analytic"]
        print("2. filter(), analytic barrier with its own gradient (closed_form)")
        print(f"   projecting ({a['share_projected']:.0%} PROJECTED): {a['projected'][0]:8.2f} / {a['projected'][1]:8.2f}   target ≤ 50")
        print(f"   passing through:            {a['passed'][0]:8.2f} / {a['passed'][1]:8.2f}\n")
    if "autograd" in results:
        g = results["autograd"]
        ratio = g["filter"][0] / g["reference"][0]
        print("3. filter(), the same barrier through autograd")
        print(f"   filter():                   {g['filter'][0]:8.2f} / {g['filter'][1]:8.2f}")
        print(f"   h_next fwd + bwd + fwd:     {g['reference'][0]:8.2f} / {g['reference'][1]:8.2f}")
        print(f"   ratio (medians):            {ratio:8.2f}   target ≤ 2   (max |u − analytic u| {g['max_diff']:.1e})\n")
    if "cnn" in results:
        c = results["cnn"]
        over_needed = c["filter"][0] / c["needed"][0] - 1
        over_all = c["filter"][0] / c["all_evals"][0] - 1
        print(f"4. filter(), CNN barrier ({c['n_params']:,} parameters, 100 × 40; status {c['status']}, "
              f"{c['n_lin']} linearization)")
        print(f"   CNN forward (check):        {c['fwd'][0]:8.2f} / {c['fwd'][1]:8.2f}")
        print(f"   CNN fwd + bwd (linearize):  {c['fwd_bwd'][0]:8.2f} / {c['fwd_bwd'][1]:8.2f}")
        print(f"   fwd+bwd + fwd (needed):     {c['needed'][0]:8.2f} / {c['needed'][1]:8.2f}")
        print(f"   + h_now fwd (all evals):    {c['all_evals'][0]:8.2f} / {c['all_evals'][1]:8.2f}")
        print(f"   filter():                   {c['filter'][0]:8.2f} / {c['filter'][1]:8.2f}")
        print(f"   overhead vs needed:         {over_needed:8.1%}   target ≤ 15 % (h_now's forward counted as overhead)")
        print(f"   overhead vs all evals:      {over_all:8.1%}   (h_now's forward counted as a needed evaluation)")
        print(f"   passing command ({c['status_pass']}): filter {c['filter_pass'][0]:8.2f} / {c['filter_pass'][1]:8.2f}; "
              f"h_now + h_next forwards {c['pass_evals'][0]:8.2f} / {c['pass_evals'][1]:8.2f}; "
              f"overhead {c['filter_pass'][0] / c['pass_evals'][0] - 1:.1%}")
        print(f"   h_now batched with h_next(u0) (begin_linearize_with_now, batch of 2; {c['joint_status']}, "
              f"max |Δu| {c['joint_diff']:.1e}):")
        print(f"     filter():                 {c['filter_joint'][0]:8.2f} / {c['filter_joint'][1]:8.2f}")
        print(f"     B=2 fwd+bwd + fwd:        {c['joint_evals'][0]:8.2f} / {c['joint_evals'][1]:8.2f}   "
              f"(vs {c['all_evals'][0]:.2f} unbatched: {c['joint_evals'][0] / c['all_evals'][0]:.2f}×)\n")
    if "batch" in results:
        b = results["batch"]
        print(f"5. filter_batch(), 1024 robots, analytic barrier ({b['share_projected']:.0%} PROJECTED), per command")
        print(f"   QP part (solve_batch):      {b['qp'][0]:8.3f} / {b['qp'][1]:8.3f}   target ≤ 2")
        print(f"   whole call:                 {b['total'][0]:8.3f} / {b['total'][1]:8.3f}")
        print(f"   filter() one by one:        {b['loop'][0]:8.3f} / {b['loop'][1]:8.3f}")
    if "control_affine" in results:
        ca = results["control_affine"]
        qp, fb = ca["qp"][0], ca["h_fwd_bwd"][0]
        print("\n6. filter(), control-affine CBF (unicycle and a disc, one exact row; closed_form), interleaved")
        print(f"   closed-form QP alone:              {ca['qp'][0]:8.2f} / {ca['qp'][1]:8.2f}")
        print(f"   h forward + backward (torch):      {ca['h_fwd_bwd'][0]:8.2f} / {ca['h_fwd_bwd'][1]:8.2f}")
        print(f"   the user's h, grad_h, f, g alone:  {ca['callables'][0]:8.2f} / {ca['callables'][1]:8.2f}   "
              f"(QP + these: {qp + ca['callables'][0]:.1f} µs, the floor of a projecting call with grad_h)")
        for label, target in (("grad_h", 20), ("autograd", 80)):
            for case in ("projected", "passed"):
                r = ca[f"{label}_{case}"]
                ref = f"{r[0] / qp:5.2f}× the QP" + (f", {r[0] / fb:5.2f}× h fwd+bwd" if label == "autograd" else "")
                print(f"   {label:<9} {case:<10}:            {r[0]:8.2f} / {r[1]:8.2f}   ({ref}; target ≤ {target})")
    if "many_rows" in results:
        mr = results["many_rows"]
        print("\n7. m disc obstacles as one vector ControlAffineBarrier (∇h supplied), µs median / p99 "
              "(share projected; fallbacks)")
        print("   " + f"{'solver':<20}" + "".join(f"{'m = ' + str(m):>24}" for m in (1, 10, 50, 200)))
        for solver in mr["solvers"]:
            cells = []
            for m in (1, 10, 50, 200):
                r = mr["table"][(m, solver)]
                cells.append(f"{r['t'][0]:8.1f} / {r['t'][1]:7.1f} ({r['projected']:.0%}; {r['fallbacks']})")
            print("   " + f"{solver:<20}" + "".join(f"{c:>24}" for c in cells))
        print("   target: m = 50 ≤ 150 µs on osqp or clarabel; the solver's own time in those calls (median):")
        print("   " + "".join(f"{s}: {mr['table'][(50, s)]['qp'][0]:.1f} µs   " for s in mr["solvers"][:3]))
        for k, label in (("scalar_50", "50 scalar FunctionBarriers (autograd, osqp)"),
                         ("vector_50", "one 50-row FunctionBarrier (autograd, osqp)")):
            r = mr["table"][k]
            print(f"   {label:<46} {r['t'][0]:9.1f} / {r['t'][1]:9.1f}   ({r['projected']:.0%} projected)")
    if "tcbf" in results:
        t = results["tcbf"]
        ref = t["net_fwd_bwd"][0]
        shares = ", ".join(f"{k} {v:.0%}" for k, v in sorted(t["statuses"][True].items()))
        print(f"\n8. filter(), shipped T-CBF on {t['n_obs']} fresh observations of two MPPI drives (medium training "
              f"testbeds; slack policy; {shares}), interleaved, µs median / p99")
        print(f"   network forward, batch 1:            {t['net_fwd'][0]:9.1f} / {t['net_fwd'][1]:9.1f}")
        print(f"   network forward + backward (patch, u): {ref:7.1f} / {t['net_fwd_bwd'][1]:9.1f}")
        for key, label in (("plain", "every evaluation anew"), ("reuse", "verify graph and values kept")):
            hn, bw = t["passes"][key == "reuse"]
            print(f"   filter(), {label:<27} {t[key][0]:9.1f} / {t[key][1]:9.1f}   ({t[key][0] / ref:5.2f}× the network's "
                  f"fwd+bwd; h_next {hn:.2f}, backward {bw:.2f} per call, h_now besides)")
        for key, label in (("guard_torch", "with its guard, checked in torch"), ("guard_numpy", "with its guard (NumPy twin)")):
            print(f"   filter(), {label:<33} {t[key][0]:9.1f} / {t[key][1]:9.1f}   ({t[key][0] / ref:5.2f}× the network's "
                  "fwd+bwd; TCBFBarrier.from_file(), as the benchmarks run it)")
        print("   targets: ≤ 2000 µs and ≤ 2.5× the network's fwd+bwd")
    if "onnx" in results:
        o = results["onnx"]
        made = f"exported in {o['export_s']:.0f} s" if o["export_s"] == o["export_s"] else "export reused"
        print(f"\n9. filter(), ONNX T-CBF (onnxruntime + NumPy, exact gradient) next to the torch T-CBF on the "
              f"{o['n_obs']} fresh observations of section 8, γ and guard from the files; {made}; µs median / p99")
        for variant, label in (("analytic", "analytic dynamics"), ("learned", "learned dynamics")):
            r = o[variant]
            shares = ", ".join(f"{k} {v:.0%}" for k, v in r["statuses"].items())
            print(f"   {label} ({shares}):")
            print(f"     torch filter():   {r['torch'][0]:9.1f} / {r['torch'][1]:9.1f}")
            print(f"     ONNX filter():    {r['onnx'][0]:9.1f} / {r['onnx'][1]:9.1f}   "
                  f"ratio ONNX/torch (medians) {r['onnx'][0] / r['torch'][0]:.2f}")
            for k, name in (("onnx", "ONNX, exact gradient"), ("fd", "ONNX, central diff."),
                            ("float64", "torch in float64")):  # fmt: skip
                a = r["agree"][k]
                print(f"     vs torch: {name:<21} max |Δu| {a['max_du']:.1e}, median {a['median_du']:.1e}, "
                      f"{a['within']:.1%} of steps ≤ 1e-4, statuses equal {a['same_status']}/{o['n_obs']}")
            print(f"     max |Δh| (h_now, h_next(u_nom)): {r['max_dh']:.1e}; max |Δ∇h(u_nom)| / max(1, |∇h|): "
                  f"{r['max_dg']:.1e}")


if __name__ == "__main__":
    main()
