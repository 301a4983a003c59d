"""``safefilter demo``: the T-CBF drive with and without the filter (shortened), and ``--analytic``."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("mujoco")
pytest.importorskip("gymnasium")

from safefilter.cli import main


def _table(out: str) -> dict[str, list[str]]:
    """Rows of the side-by-side table: first column → the two cells."""
    rows = {}
    for line in out.splitlines():
        for name in ("reached the goal", "end event", "unsafe event", "filter interventions", "max |roll| [rad]"):
            if line.startswith(name):
                rows[name] = line[len(name):].split()
    return rows


def test_demo_runs_both_drives_and_writes_the_png(tmp_path, capsys):
    code = main(["demo", "--out", str(tmp_path), "--steps", "12", "--samples", "64", "--no-progress"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "without filter" in out and "with T-CBF filter" in out
    rows = _table(out)
    assert rows["reached the goal"] == ["no", "no"]  # 12 steps (1.2 s) cannot cross 4 m
    assert rows["end event"] == ["max_steps", "max_steps"]
    assert rows["filter interventions"][0] == "-"  # unfiltered
    k, slash, n = rows["filter interventions"][1:]
    # the start faces the testbed's hazard: the filter changes commands within the first 1.2 s
    assert slash == "/" and n == "12" and 1 <= int(k) <= 12
    png = tmp_path / "demo.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    record = json.loads((tmp_path / "demo.json").read_text())
    assert set(record) == {"without filter", "with T-CBF filter"}
    assert record["without filter"]["summary"]["n_steps"] == 12
    assert record["with T-CBF filter"]["summary"]["filtered"] is True
    assert record["with T-CBF filter"]["summary"]["n_interventions"] == int(k)
    assert record["without filter"]["meta"]["testbed_seed"] == record["with T-CBF filter"]["meta"]["testbed_seed"]


@pytest.mark.slow
def test_full_demo_shows_the_filter_keeping_the_robot_safe(tmp_path, capsys):
    """The whole demo as shipped (K = 800, until each drive ends; ≈ 10 s): the testbed was chosen
    because it shows the difference, so check that it does. Without the filter the planner drives
    into the hazard and the episode ends with an unsafe event; with the T-CBF filter the robot
    reaches the goal with no unsafe event, tilting less, and the filter did intervene."""
    assert main(["demo", "--out", str(tmp_path), "--no-progress"]) == 0
    record = json.loads((tmp_path / "demo.json").read_text())
    raw, safe = record["without filter"]["summary"], record["with T-CBF filter"]["summary"]
    assert raw["unsafe"] and raw["event"] in ("rollover", "immobilized") and not raw["success"], raw
    assert safe["success"] and safe["event"] == "goal" and not safe["unsafe"], safe
    assert safe["max_abs_roll"] < raw["max_abs_roll"] and safe["max_abs_pitch"] < raw["max_abs_pitch"]
    assert 1 <= safe["n_interventions"] <= safe["n_steps"] and safe["filtered"] and not raw["filtered"]
    rows = _table(capsys.readouterr().out)
    assert rows["reached the goal"] == ["no", "yes"] and rows["unsafe event"][1] == "none"


def test_demo_rejects_bad_options(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--samples", "2"]) == 2
    assert main(["demo", "--out", str(tmp_path), "--steps", "0"]) == 2
    assert "--samples" in capsys.readouterr().err


def test_analytic_demo(tmp_path, capsys):
    assert main(["demo", "--analytic", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    rows = [line.split() for line in out.splitlines() if line.startswith(("with", "without"))]
    lines = {" ".join(r[:2]): r for r in rows}
    assert lines["without filter"][4] == "yes"  # collision column
    assert lines["with filter"][4] == "no"
    assert (tmp_path / "demo_unicycle.png").stat().st_size > 1000
