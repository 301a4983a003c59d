"""examples/train_through_filter.py: a policy trained through SafetyLayer, run alone, enters the obstacle
less often than one trained without the filter."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import torch

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "train_through_filter.py"


def _load():
    spec = importlib.util.spec_from_file_location("example_train_through_filter", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def test_policy_trained_through_the_layer_violates_less(tmp_path, capsys):
    ex = _load()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        res = ex.main(["--iterations", "40", "--out", str(tmp_path)])
    finally:
        torch.set_num_threads(threads)
    plain, through = res["plain"], res["through the filter"]
    # the plain policy heads straight for the goal, through the obstacle
    assert plain.violating_runs >= 0.9 and plain.final_distance < 0.5
    # trained through the filter, the policy alone keeps out of the obstacle far more often
    assert through.violating_runs <= 0.5 * plain.violating_runs
    assert through.violating_steps <= 0.25 * plain.violating_steps
    assert (tmp_path / "train_through_filter.png").stat().st_size > 10_000
    assert "run alone" in capsys.readouterr().out


def test_disc_barrier_and_step_agree_with_the_geometry():
    ex = _load()
    s = torch.tensor([[ex.CENTER[0] - ex.RADIUS - 2 * ex.LOOKAHEAD, ex.CENTER[1], 0.0]], dtype=torch.float64)
    # the look-ahead point lies exactly on the keep-out circle of radius r + l: h = 0
    assert abs(float(ex.disc_h(s)[0])) < 1e-12
    nxt = ex.step(s, torch.tensor([[1.0, 0.5]], dtype=torch.float64))
    torch.testing.assert_close(nxt[0], s[0] + torch.tensor([ex.DT, 0.0, 0.5 * ex.DT], dtype=torch.float64))
