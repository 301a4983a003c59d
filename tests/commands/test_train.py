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


def test_split_seed_fixes_the_split_while_the_training_seed_changes(data, tmp_path):
    def run(name, *extra):
        assert main(["train", "--data", str(data), "--out", str(tmp_path), "--epochs", "1", "--batch-size", "32",
                     "--val-fraction", "0.25", "--model-config", TINY, "--name", name, "--no-progress", *extra]) == 0
        m = json.loads((tmp_path / f"{name}.metrics.json").read_text())["metrics"]["split"]
        w = load_model(tmp_path / f"{name}.json").features.weight.detach().clone()
        return (m["held_out_testbeds"], m["selection_testbeds"], m["seed"]), w

    (split0, w0) = run("s0", "--seed", "0")
    (split1, w1) = run("s1", "--seed", "1")
    (split1f, w1f) = run("s1f", "--seed", "1", "--split-seed", "0")
    assert split1[:2] != split0[:2]  # --seed alone moves the split
    assert split1f == split0  # --split-seed keeps seed 0's split (and records it)
    assert not w1f.equal(w0)  # on seed 0's split, training seed 1 gives other weights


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


def test_collect_branches_then_train_on_the_folder_then_model_card(tmp_path, capsys):
    """The v2 pipeline end to end at toy size: branched drives → branch-log folder → training → model card."""
    logs = tmp_path / "logs"
    assert main(["collect", "--branches", "--out", str(logs), "--drives", "4", "--seed", "3", "--max-steps", "12",
                 "--difficulties", "medium,high", "--testbeds", "2", "--branch-every", "4", "--chunk-size", "2",
                 "--no-progress"]) == 0
    assert sorted(p.name for p in logs.iterdir()) == ["chunk_000000.npz", "chunk_000001.npz"]
    out = tmp_path / "model"
    assert main(["train", "--data", str(logs), "--out", str(out), "--epochs", "1", "--batch-size", "16",
                 "--holdout", "0.5", "--balance", "none", "--rank-weight", "1", "--next-weight", "0.5",
                 "--model-config", TINY, "--name", "v2", "--no-progress"]) == 0
    capsys.readouterr()
    # any saved model can be the baseline: train again against the first one
    assert main(["train", "--data", str(logs), "--out", str(out), "--epochs", "1", "--batch-size", "16",
                 "--holdout", "0.5", "--balance", "none", "--rank-weight", "1", "--model-config", TINY,
                 "--name", "v2b", "--no-progress", "--baseline-model", str(out / "v2.json")]) == 0
    printed = capsys.readouterr().out
    assert "command ranking" in printed and "baseline" in printed
    metrics = json.loads((out / "v2b.metrics.json").read_text())["metrics"]
    assert metrics["baseline"]["model"].endswith("v2.json")
    for key in ("balanced_accuracy", "roc_auc", "command_ranking", "n_rank_pairs"):
        assert key in metrics["held_out_unbalanced"]
    info = json.loads((out / "v2b.json").read_text())
    assert info["provenance"]["data_creation"][0]["source"] == "branch log"
    card = tmp_path / "card.md"
    assert main(["model-card", str(out / "v2b.json"), "--out", str(card)]) == 0
    assert (out / "v2b.tradeoff.png").exists() == (metrics["tradeoff_held_out"] is not None)
    text = card.read_text()
    assert "### Probes" in text and "ledge_15cm" in text and "baseline `v2.json`" in text


def test_ensemble_of_two_seeds_on_one_split_is_scored_there_and_loads(data, tmp_path, capsys):
    for seed in (0, 1):
        assert main(["train", "--data", str(data), "--out", str(tmp_path), "--epochs", "1", "--batch-size", "32",
                     "--val-fraction", "0.25", "--model-config", TINY, "--name", f"m{seed}", "--no-progress",
                     "--seed", str(seed), "--split-seed", "0"]) == 0
    capsys.readouterr()
    out = tmp_path / "ens.json"
    assert main(["ensemble", str(tmp_path / "m0.json"), str(tmp_path / "m1.json"), "--data", str(data),
                 "--out", str(out), "--calibrate-false-safe", "0.0", "--no-progress"]) == 0
    ens = load_model(out)
    assert len(ens.members) == 2
    metrics = json.loads((tmp_path / "ens.metrics.json").read_text())["metrics"]
    m0 = json.loads((tmp_path / "m0.metrics.json").read_text())["metrics"]
    assert metrics["split"]["held_out_testbeds"] == m0["split"]["held_out_testbeds"]
    assert metrics["selection"]["false_safe_rate"] == 0.0  # calibrated there to the 0 % asked for
    assert metrics["held_out_unbalanced"]["n"] == m0["held_out_unbalanced"]["n"]  # the members' held-out samples
    assert [r["model"] for r in metrics["members_held_out_unbalanced"]] == [str(tmp_path / "m0.json"), str(tmp_path / "m1.json")]
    assert main(["model-card", str(out), "--out", str(tmp_path / "ens.card.md")]) == 0
    assert "ens" in (tmp_path / "ens.card.md").read_text()
    # a member from another split is refused
    assert main(["train", "--data", str(data), "--out", str(tmp_path), "--epochs", "1", "--batch-size", "32",
                 "--val-fraction", "0.25", "--model-config", TINY, "--name", "other", "--no-progress", "--seed", "5"]) == 0
    assert main(["ensemble", str(tmp_path / "m0.json"), str(tmp_path / "other.json"), "--data", str(data),
                 "--out", str(tmp_path / "bad.json"), "--no-progress"]) == 2
    assert "another split" in capsys.readouterr().err
