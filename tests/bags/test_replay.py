"""Replaying a bag of a recorded closed-loop episode reproduces the filter's decisions, step for step."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("rosbags")
pytest.importorskip("mujoco")

from safefilter.bags import ReadConfig, ReplayConfig, replay_bag, write_bag
from safefilter.bags.streams import POSE_STAMPED, TWIST_STAMPED
from safefilter.bags.write import BagTopics
from safefilter.cli import main

U_MIN, U_MAX = (-0.8, -1.5), (1.0, 1.5)
STEPS = 25
# the bag holds the operator's command on /cmd_vel and what the robot executed (the filter's output)
READ = ReadConfig(cmd_topic="/cmd_vel", executed_topic="/cmd_vel_executed")


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """One command at a time: torch's thread pool only costs here (and the machine is shared)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _filter():
    from safefilter import SafetyFilter
    from safefilter.barriers.tcbf.barrier import TCBFBarrier

    return SafetyFilter([TCBFBarrier.from_file()], U_MIN, U_MAX, on_infeasible="slack")


@pytest.fixture(scope="module")
def episode(one_thread):
    """A short filtered episode of a go-to-goal controller on a medium testbed (the T-CBF steps in)."""
    from safefilter.bags.sim import record_episode
    from safefilter.nominal import GoToGoalController
    from safefilter.sim import TerrainEnv
    from safefilter.sim.localmap import LocalMapConfig
    from safefilter.terrain import generate

    tb = generate("medium", seed=10_000)
    env = TerrainEnv(
        heightmap=tb.heightmap,
        start=tb.start,
        goal=tb.goal,
        timeout=30.0,
        local_map=LocalMapConfig(size=2.0, resolution=0.008),
    )
    ep, log = record_episode(env, GoToGoalController(u_min=U_MIN, u_max=U_MAX), _filter(), seed=0, max_steps=STEPS)
    assert ep.n_steps == STEPS and ep.n_interventions > 0
    return ep, log


@pytest.mark.parametrize("ros", ["ros1", "ros2"])
def test_replay_reproduces_the_closed_loop_filter(episode, tmp_path, ros):
    ep, log = episode
    bag = tmp_path / ("ep.bag" if ros == "ros1" else "ep")
    topics = BagTopics() if ros == "ros1" else BagTopics(pose_type=POSE_STAMPED, cmd_type=TWIST_STAMPED)
    write_bag(bag, log, ros=ros, topics=topics, map_start=(0, 0) if ros == "ros1" else (40, 101))
    flt = _filter()
    r = replay_bag(bag, flt, ReplayConfig(read=READ))
    assert r.n_steps == ep.n_steps and r.barrier_names == ep.barrier_names == ["tcbf"]
    assert r.status == ep.status
    np.testing.assert_array_equal(r.intervened, ep.intervened)
    # the bag holds the map the filter saw (float32, as grid_map stores it) and the pose to float64:
    # the decisions come out the same to the last bit here; 1e-9 leaves room for another BLAS
    np.testing.assert_allclose(r.u_filtered, ep.command, rtol=0, atol=1e-9)
    np.testing.assert_allclose(r.u_sent, ep.nominal, rtol=0, atol=0)
    np.testing.assert_allclose(r.h_now["tcbf"], ep.h_now["tcbf"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(r.h_next_filtered["tcbf"], ep.h_next["tcbf"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(r.margin["tcbf"], ep.margin["tcbf"], rtol=0, atol=1e-9)
    # wherever the sent command broke the barrier's condition, the filter changed it
    gamma = flt.barriers[0].gamma
    broke = r.h_next_sent["tcbf"] < (1 - gamma) * r.h_now["tcbf"] - 1e-6
    assert (broke <= r.intervened).all() and broke.any()


def test_replay_command_writes_csv_json_and_plot(episode, tmp_path, capsys):
    _, log = episode
    write_bag(tmp_path / "ep.bag", log)
    out = tmp_path / "out"
    args = ["replay", str(tmp_path / "ep.bag"), "--out", str(out), "--cmd-topic", "/cmd_vel"]
    args += ["--executed-topic", "/cmd_vel_executed", "--on-infeasible", "slack", "--no-progress"]
    assert main(args) == 0
    rows = (out / "replay.csv").read_text().splitlines()
    assert len(rows) == STEPS + 1
    for col in ("h_now[tcbf]", "h_next_sent[tcbf]", "v_filtered", "w_filtered", "intervened"):
        assert col in rows[0].split(",")
    data = json.loads((out / "replay.json").read_text())
    assert data["summary"]["steps"] == STEPS and len(data["steps"]) == STEPS
    assert data["summary"]["interventions"] == sum(s["intervened"] for s in data["steps"])
    assert (out / "replay.png").stat().st_size > 10_000
    assert "the filter would have changed" in capsys.readouterr().out
