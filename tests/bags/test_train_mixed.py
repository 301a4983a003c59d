"""``safefilter train`` on imported robot logs, alone or mixed with simulated data: scores per source."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("rosbags")

from bag_logs import synthetic_log
from synthetic_data import synthetic

from safefilter.bags import write_bag
from safefilter.cli import main
from safefilter.data.dataset import TransitionDataset
from safefilter.data.labels import LabelConfig
from safefilter.data.sources import join_sources, source_of

TINY = (
    '{"conv_channels": [4, 8], "conv_kernels": [2, 3], "conv_strides": [2, 4], "feature_dim": 16, "head_hidden": [16]}'
)
TRAIN = ["--epochs", "2", "--batch-size", "32", "--model-config", TINY, "--no-progress", "--holdout", "0.3"]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Two imported runs on two terrains (each with a roll event) and a simulated set with the same timing."""
    d = tmp_path_factory.mktemp("mixed")
    runs = []
    for k, (start, tb) in enumerate([(15, 11), (30, 12)]):
        bag = d / f"run{k}.bag"
        write_bag(bag, synthetic_log(50, roll={i: 0.6 for i in range(start, start + 3)}))
        out = d / f"run{k}.npz"
        assert main(["import-bag", str(bag), "--out", str(out), "--testbed-id", str(tb), "--no-progress"]) == 0
        runs.append(out)
    sim = synthetic(n_testbeds=6, per_testbed=16, seed=2)
    meta = replace(sim.metadata, control_dt=0.1, criteria=LabelConfig().to_dict())
    sim_path = d / "sim.npz"
    TransitionDataset(**sim.arrays(), metadata=meta).save(sim_path)
    return runs, sim_path


def test_join_remaps_difficulties_and_keeps_each_samples_source(files):
    runs, sim_path = files
    parts = [TransitionDataset.load(p) for p in (sim_path, *runs)]
    assert [source_of(p) for p in parts] == ["sim", "robot_log", "robot_log"]
    full, src = join_sources(parts)
    assert len(full) == sum(map(len, parts)) and list(np.unique(src)) == ["robot_log", "sim"]
    names = full.metadata.difficulty_names
    assert names[-1] == "robot" and {names[c] for c in full.difficulty[src == "robot_log"]} == {"robot"}
    np.testing.assert_array_equal(full.difficulty[src == "sim"], parts[0].difficulty)  # sim codes kept
    assert len(np.unique(full.drive_id)) == sum(len(np.unique(p.drive_id)) for p in parts)


def test_train_mixed_reports_scores_per_source(files, tmp_path, capsys):
    runs, sim_path = files
    assert main(["train", "--data", str(sim_path), *map(str, runs), "--out", str(tmp_path), *TRAIN]) == 0
    metrics = json.loads((tmp_path / "tcbf.metrics.json").read_text())["metrics"]
    src = metrics["sources"]
    assert set(src) == {"sim", "robot_log"}
    assert src["robot_log"]["testbeds"] == 2 and src["robot_log"]["held_out_testbeds"] == 1
    assert src["robot_log"]["samples"] == sum(len(TransitionDataset.load(p)) for p in runs)
    assert set(metrics["held_out_by_source"]) == {"sim", "robot_log"} == set(metrics["train_by_source"])
    held = metrics["held_out_by_source"]["robot_log"]["n"] + metrics["held_out_by_source"]["sim"]["n"]
    assert held == metrics["held_out_unbalanced"]["n"]
    assert "robot" in metrics["held_out_by_difficulty"]
    out = capsys.readouterr().out
    assert "source robot_log:" in out and "1 held out" in out


def test_train_on_imported_runs_alone_and_sim_only_stays_as_it_was(files, tmp_path):
    runs, sim_path = files
    assert main(["train", "--data", *map(str, runs), "--out", str(tmp_path / "robot"), *TRAIN]) == 0
    m = json.loads((tmp_path / "robot" / "tcbf.metrics.json").read_text())["metrics"]
    assert set(m["sources"]) == {"robot_log"} and m["split"]["held_out_testbeds"] in ([11], [12])
    assert main(["train", "--data", str(sim_path), "--out", str(tmp_path / "sim"), *TRAIN]) == 0
    m = json.loads((tmp_path / "sim" / "tcbf.metrics.json").read_text())["metrics"]
    assert "sources" not in m and "held_out_by_source" not in m  # one simulated source: the metrics as before
