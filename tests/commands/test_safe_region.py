"""Figure 2 (``safefilter safe-region``): the command sweep and the PNG it writes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from safefilter.barriers.observation import TerrainObservation
from safefilter.barriers.tcbf import TCBF, TCBFBarrier, default_model_path
from safefilter.cli import main
from safefilter.commands.safe_region import _local_map, default_pose, plot_safe_region, safe_region
from safefilter.terrain import generate

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def testbed():
    return generate("medium", seed=10_000)


def test_default_pose_faces_the_first_line_hazard_from_the_map(testbed):
    x, y, yaw = default_pose(testbed)
    assert bool(testbed.heightmap.contains(x, y))
    hz = min((h for h in testbed.hazards if h.on_line), key=lambda h: math.hypot(h.x - x, h.y - y))
    assert math.hypot(hz.x - x, hz.y - y) == pytest.approx(hz.size + 0.8)
    assert abs(math.atan2(hz.y - y, hz.x - x) - yaw) < 1e-9


def test_sweep_values_are_the_barrier_values_and_the_png_is_valid(tmp_path, testbed):
    import matplotlib
    import matplotlib.image

    backend = matplotlib.get_backend()
    torch.manual_seed(0)
    barrier = TCBFBarrier(TCBF())
    pose = default_pose(testbed)
    region = safe_region(barrier, testbed, pose, n_v=5, n_omega=4)
    assert region.h.shape == (5, 4) and region.next_states.shape == (5, 4, 6)
    # the grid holds exactly h_next of each command, from the local map the robot would have
    state, local = _local_map(testbed, pose)
    obs = TerrainObservation(state=state, heightmap=local, last_command=np.zeros(2), dt=0.1)
    assert np.isnan(local.heights).any() and not np.isnan(local.heights).all()
    for i, j in ((0, 0), (2, 3), (4, 1)):
        with torch.no_grad():
            h = float(barrier.h_next(obs, torch.tensor([region.v[i], region.omega[j]], dtype=torch.float32)))
        assert region.h[i, j] == pytest.approx(h, abs=1e-5)
    assert region.h_now == pytest.approx(barrier.h_now(obs), abs=1e-6)
    path = tmp_path / "fig.png"
    plot_safe_region(region, path, dpi=60)
    assert path.read_bytes()[:8] == PNG_SIGNATURE
    img = matplotlib.image.imread(path)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 400
    assert matplotlib.get_backend() == backend  # the global backend is left alone


@pytest.mark.skipif(not default_model_path().is_file(), reason="no shipped T-CBF model")
def test_cli_writes_the_figure_with_the_shipped_model(tmp_path, capsys):
    assert main(["safe-region", "--out", str(tmp_path), "--grid", "6", "7"]) == 0
    out = tmp_path / "safe_region.png"
    assert out.read_bytes()[:8] == PNG_SIGNATURE
    assert "h_next ≥ 0 for" in capsys.readouterr().out
