"""`safefilter train` end to end on a small synthetic dataset: selection, calibration, files."""

from __future__ import annotations

import json

import pytest

from safefilter.barriers.tcbf import load_model
from safefilter.cli import main
from synthetic_data import synthetic

TINY = '{"conv_channels": [4, 8], "conv_kernels": [2, 3], "conv_strides": [2, 4], "feature_dim": 16, "head_hidden": [16]}'


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    path = tmp_path_factory.mktemp("train_cmd") / "drives.npz"
    synthetic(n_testbeds=12, per_testbed=16, seed=4).save(path)
    return path


def test_train_with_selection_and_calibration_writes_a_calibrated_model(data, tmp_path):
    code = main(["train", "--data", str(data), "--out", str(tmp_path), "--epochs", "3", "--lr", "3e-3",
                 "--batch-size", "32", "--val-fraction", "0.25", "--calibrate-false-safe", "0.0",
                 "--model-config", TINY, "--name", "m", "--no-progress"])
    assert code == 0
    metrics = json.loads((tmp_path / "m.metrics.json").read_text())["metrics"]
    split = metrics["split"]
    assert split["select"] == "val_score" and 1 <= split["best_epoch"] <= 3
    assert not set(split["selection_testbeds"]) & set(split["held_out_testbeds"])
    assert metrics["selection"]["false_safe_rate"] == 0.0  # calibrated there to the 0 % asked for
    model = load_model(tmp_path / "m.json")
    assert model.config.output_offset == pytest.approx(split["output_offset"]) and split["output_offset"] >= 0.0


@pytest.mark.parametrize(
    "extra",
    [
        ["--select", "val_loss"],  # selection without a selection set
        ["--calibrate-false-safe", "0.05"],  # calibration without one
        ["--val-fraction", "1.5"],
        ["--val-fraction", "0.2", "--select", "best"],
        ["--val-fraction", "0.2", "--calibrate-false-safe", "1.0"],
    ],
)
def test_train_rejects_inconsistent_selection_options(data, tmp_path, extra):
    assert main(["train", "--data", str(data), "--out", str(tmp_path), "--epochs", "1", "--no-progress", *extra]) == 2
