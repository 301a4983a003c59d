"""Every example in examples/ runs to the end (with small settings) and does what it says.

(``unicycle_obstacle.py`` has its own test file, tests/test_examples_unicycle.py.)
"""

from __future__ import annotations

import importlib.util
import inspect
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("gymnasium")

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
TOL = 1e-6  # the filter's default margin tolerance


def load(name: str):
    path = EXAMPLES / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"example_{name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_example_has_main_and_a_main_guard():
    scripts = sorted(p for p in EXAMPLES.glob("*.py"))
    names = {p.stem for p in scripts}
    assert {"filter_handwritten_controller", "gymnasium_wrapper", "compare_qp_backends"} <= names
    for p in scripts:
        text = p.read_text()
        assert "def main(" in text and 'if __name__ == "__main__":' in text, p.name


def test_filter_handwritten_controller(capsys):
    ex = load("filter_handwritten_controller")
    runs = ex.main([], steps=40)
    free, safe = runs["unfiltered"], runs["filtered"]
    assert 1 <= free.n_steps <= 40 and 1 <= safe.n_steps <= 40
    assert free.n_interventions == 0 and not free.filtered and safe.filtered
    # the filter's verified statuses keep the barrier condition at the command it returned
    ok = np.isin(safe.status, ["passed", "projected"])
    assert (safe.margin["tcbf"][ok] >= -TOL).all()
    # a passed command is the nominal (inside the shared box); the interventions changed commands
    passed = np.array(safe.status) == "passed"
    np.testing.assert_array_equal(safe.command[passed], safe.nominal[passed])
    assert safe.n_interventions >= 1
    assert set(np.array(safe.status)[safe.intervened]) <= {"projected", "relaxed", "fallback_brake"}
    assert np.abs(safe.command[safe.intervened] - safe.nominal[safe.intervened]).max() > 0.05
    assert "GoToGoalController" in capsys.readouterr().out


def test_gymnasium_wrapper(capsys):
    ex = load("gymnasium_wrapper")
    out = ex.main([], steps=25)
    assert 1 <= out["steps"] <= 25 and len(out["summaries"]) == out["steps"]
    assert out["changed"] == sum(s["intervened"] for s in out["summaries"])
    lo, hi = np.array(ex.U_MIN), np.array(ex.U_MAX)
    for s in out["summaries"]:
        assert (s["command"] >= lo - 1e-12).all() and (s["command"] <= hi + 1e-12).all()
        if s["status"] in ("passed", "projected"):
            assert s["min_margin"] >= -TOL
        if s["status"] == "passed":
            np.testing.assert_array_equal(s["command"], np.clip(s["nominal"], lo, hi))
    assert "the filter changed" in capsys.readouterr().out


def test_vector_env_filter(capsys):
    ex = load("vector_env_filter")
    out = ex.main([], steps=6, envs=2)
    applied, status, command, nominal = out["applied"], out["status"], out["command"], out["nominal"]
    assert applied.shape == status.shape == (6, 2) and command.shape == nominal.shape == (6, 2, 2)
    if out["episodes"] == 0:
        assert applied.all()  # no episode ended, so no action was ignored
    lo, hi = np.array(ex.U_MIN), np.array(ex.U_MAX)
    on = applied
    assert (command[on] >= lo - 1e-12).all() and (command[on] <= hi + 1e-12).all()
    assert set(status[on]) <= {"passed", "projected", "relaxed", "fallback_brake"}
    passed = on & (status == "passed")
    np.testing.assert_array_equal(command[passed], np.clip(nominal[passed], lo, hi))
    assert (on & (status != "passed")).any()  # the T-CBF changes some actions
    assert "robot 1: the filter changed" in capsys.readouterr().out


def test_compare_qp_backends(capsys):
    from safefilter.qp import available_solvers

    ex = load("compare_qp_backends")
    rows = ex.main([], steps=30)
    assert set(rows) == set(available_solvers()) | {"closed_form"}
    assert "osqp" in rows  # a required dependency (pyproject.toml), so always compared
    assert rows["closed_form"]["max_abs_diff"] == 0.0
    for name, row in rows.items():
        # every backend solves the same problems: the same commands up to solver accuracy (OSQP
        # included: the near-degenerate cut that once stopped it at its iteration limit, an
        # xfail of 2026-12-17, no longer occurs in this episode)
        assert row["max_abs_diff"] < 1e-3, (name, row)
        assert row["qp_steps"] == rows["closed_form"]["qp_steps"], name
    assert "max |du| vs closed_form" in capsys.readouterr().out


def _run_main(module, argv: list[str], monkeypatch):
    """``module.main(argv)`` when main takes an argument list, else ``main()`` with sys.argv set."""
    params = list(inspect.signature(module.main).parameters.values())
    if params and params[0].name in ("argv", "args"):
        return module.main(argv)
    monkeypatch.setattr(sys, "argv", [module.__name__, *argv])
    return module.main()


def test_train_tcbf_example_runs(tmp_path, monkeypatch, capsys):
    from safefilter.barriers.tcbf import load_model

    ex = load("train_tcbf")
    _run_main(ex, ["--out", str(tmp_path)], monkeypatch)
    models = sorted(tmp_path.glob("*.json"))
    models = [p for p in models if not p.name.endswith(".metrics.json")]
    assert len(models) == 1, sorted(tmp_path.iterdir())
    load_model(models[0])  # verifies the sha256, config and tensors
    assert "held out" in capsys.readouterr().out


def test_bag_to_model(tmp_path, capsys):
    pytest.importorskip("rosbags")
    from safefilter.barriers.tcbf import load_model
    from safefilter.data.dataset import TransitionDataset

    ex = load("bag_to_model")
    out = ex.main(["--out", str(tmp_path), "--steps", "20", "--epochs", "1"])
    assert [p.name for p in out["bags"]] == ["run_a.bag", "run_b"] and out["bags"][1].is_dir()  # ROS 1 and ROS 2
    for path, report in zip(out["datasets"], out["reports"]):
        ds = TransitionDataset.load(path)
        assert len(ds) == report.samples > 0 and ds.metadata.creation["source"] == "robot log"
    load_model(out["model"])
    assert set(out["metrics"]["sources"]) == {"sim", "robot_log"}
    r = out["replay"]
    assert r.n_steps == out["reports"][0].instants and out["plot"].stat().st_size > 10_000
    assert "the filter would have changed" in capsys.readouterr().out
