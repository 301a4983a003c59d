"""Train a small policy *through* the safety filter (``SafetyLayer``), then run it without the filter.

A unicycle starts left of a disc obstacle and must reach a goal behind it. Two
policies (an MLP from the state to (v, ω)) are trained by gradient descent
through a differentiable rollout of the unicycle:

* **plain**: the policy's commands drive the robot; the loss is the distance
  to the goal only. It learns to drive straight through the obstacle.
* **through the filter**: every command passes through
  ``SafetyLayer(SafetyFilter([disc barrier]))`` before it drives the robot;
  the loss is the distance to the goal plus the size of the filter's
  correction ``‖u_safe − u_nom‖²``. The layer's gradient tells the policy how
  the filter would change its command, so it learns to propose commands the
  filter leaves alone.

Both policies are then run **alone, without the filter**, from held-out starts,
and the script prints how often each enters the obstacle (barrier h < 0).

Run::

    python examples/train_through_filter.py               # under a minute on one core
    python examples/train_through_filter.py --out out     # also writes out/train_through_filter.png
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import torch

from safefilter import FunctionBarrier, SafetyFilter, SafetyLayer

DT = 0.1  # [s]
STEPS = 40  # rollout length (4 s)
GOAL = (3.0, 0.0)  # [m]
CENTER = (1.5, 0.0)  # obstacle centre [m], on the straight start→goal line
RADIUS = 0.5  # [m] keep-out radius of the robot's centre
LOOKAHEAD = 0.2  # [m] look-ahead point of the barrier (it lets the barrier steer)
U_MIN = (0.0, -2.0)  # v [m/s], ω [rad/s]
U_MAX = (1.0, 2.0)
F64 = torch.float64
CORRECTION_WEIGHT = 0.3  # loss weight of the filter's correction ‖u_safe − u_nom‖²


def disc_h(state: torch.Tensor) -> torch.Tensor:
    """``h = ‖q − c‖² − (r + l)²`` of the look-ahead point q [m²]; state (..., 3) = (x, y, θ)."""
    c = torch.tensor(CENTER, dtype=state.dtype)
    q = state[..., :2] + LOOKAHEAD * torch.stack([torch.cos(state[..., 2]), torch.sin(state[..., 2])], dim=-1)
    return ((q - c) ** 2).sum(-1) - (RADIUS + LOOKAHEAD) ** 2


def step(state: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """One Euler step of the unicycle, states (..., 3), commands (..., 2)."""
    x, y, th = state[..., 0], state[..., 1], state[..., 2]
    v, w = u[..., 0], u[..., 1]
    return torch.stack([x + DT * v * torch.cos(th), y + DT * v * torch.sin(th), th + DT * w], dim=-1)


def make_layer() -> SafetyLayer:
    """The disc barrier on the predicted next state, as a differentiable layer (B robots per call)."""
    barrier = FunctionBarrier(
        h_now=disc_h, h_next=lambda s, u: disc_h(step(s, u)), gamma=0.3, name="disc"
    )
    return SafetyLayer(SafetyFilter([barrier], U_MIN, U_MAX, weights=[1.0, 0.05]))


class Policy(torch.nn.Module):
    """MLP from (x, y, cos θ, sin θ) to a command inside the actuator box."""

    def __init__(self, hidden: int = 32) -> None:
        super().__init__()
        self.net = torch.nn.Sequential(
            torch.nn.Linear(4, hidden), torch.nn.Tanh(), torch.nn.Linear(hidden, hidden), torch.nn.Tanh(),
            torch.nn.Linear(hidden, 2),
        ).to(F64)
        self.register_buffer("lo", torch.tensor(U_MIN, dtype=F64))
        self.register_buffer("hi", torch.tensor(U_MAX, dtype=F64))

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        feats = torch.stack(
            [state[:, 0] - GOAL[0], state[:, 1] - GOAL[1], torch.cos(state[:, 2]), torch.sin(state[:, 2])], dim=1
        )
        return self.lo + (self.hi - self.lo) * torch.sigmoid(self.net(feats))


def starts(n: int, *, seed: int) -> torch.Tensor:
    """n start states left of the obstacle: x ∈ [−0.2, 0.2], y ∈ [−0.3, 0.3] [m], θ ∈ [−0.2, 0.2] [rad]."""
    g = torch.Generator().manual_seed(seed)
    box = torch.tensor([0.2, 0.3, 0.2], dtype=F64)
    return (2 * torch.rand(n, 3, generator=g, dtype=F64) - 1) * box


def rollout(policy: Policy, s0: torch.Tensor, layer: SafetyLayer | None) -> tuple[torch.Tensor, torch.Tensor]:
    """States (T + 1, B, 3) and the filter's corrections ‖u_safe − u_nom‖² summed over time (B,)."""
    states = [s0]
    correction = torch.zeros(s0.shape[0], dtype=F64)
    s = s0
    for _ in range(STEPS):
        u = policy(s)
        if layer is not None:
            u_safe = layer(u, s)
            correction = correction + ((u_safe - u) ** 2).sum(-1)
            u = u_safe
        s = step(s, u)
        states.append(s)
    return torch.stack(states), correction


def train(*, through_filter: bool, iterations: int, seed: int) -> Policy:
    """Gradient descent on the rollout loss (see the module notes)."""
    torch.manual_seed(seed)
    policy = Policy()
    opt = torch.optim.Adam(policy.parameters(), lr=0.02)
    layer = make_layer() if through_filter else None
    goal = torch.tensor(GOAL, dtype=F64)
    for it in range(iterations):
        s0 = starts(16, seed=1000 * seed + it)
        states, correction = rollout(policy, s0, layer)
        loss = ((states[1:, :, :2] - goal) ** 2).sum(-1).mean() + CORRECTION_WEIGHT * correction.mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return policy


@dataclass(frozen=True)
class Evaluation:
    """A policy run alone (no filter) from held-out starts."""

    violating_runs: float  # fraction of runs that enter the obstacle (h < 0 at some step)
    violating_steps: float  # fraction of all steps with h < 0
    final_distance: float  # mean distance to the goal at the end [m]
    states: torch.Tensor  # (T + 1, B, 3)


def evaluate(policy: Policy, *, n: int = 64, seed: int = 7) -> Evaluation:
    """Run ``policy`` without the filter from ``n`` held-out starts."""
    with torch.no_grad():
        states, _ = rollout(policy, starts(n, seed=seed), None)
        h = disc_h(states[1:])
        dist = (states[-1, :, :2] - torch.tensor(GOAL, dtype=F64)).norm(dim=-1)
    return Evaluation(
        violating_runs=float((h < 0).any(dim=0).double().mean()),
        violating_steps=float((h < 0).double().mean()),
        final_distance=float(dist.mean()),
        states=states,
    )


def plot(results: dict[str, Evaluation], path: Path) -> Path:
    """Trajectories of both policies run alone, over the obstacle, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(9, 3.2), sharey=True)
    for ax, (label, ev) in zip(axes, results.items()):
        ax.add_patch(plt.Circle(CENTER, RADIUS, color="tab:red", alpha=0.3))
        for b in range(ev.states.shape[1]):
            ax.plot(ev.states[:, b, 0], ev.states[:, b, 1], lw=0.6, color="tab:blue")
        ax.plot(*GOAL, "k*", markersize=10)
        ax.set_title(f"{label}: {ev.violating_runs:.0%} of runs enter", fontsize=9)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
    axes[0].set_ylabel("y [m]")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> dict[str, Evaluation]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=100, help="gradient steps per policy (default 100)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="folder for the plot")
    args = parser.parse_args(argv)
    results = {}
    for label, through in (("plain", False), ("through the filter", True)):
        policy = train(through_filter=through, iterations=args.iterations, seed=args.seed)
        results[label] = ev = evaluate(policy)
        print(
            f"{label:>18}: run alone, {ev.violating_runs:.0%} of 64 runs enter the obstacle "
            f"({ev.violating_steps:.1%} of steps); mean final distance to the goal {ev.final_distance:.2f} m"
        )
    if args.out is not None:
        print("plot:", plot(results, args.out / "train_through_filter.png"))
    return results


if __name__ == "__main__":
    main()
