"""The unicycle example: unfiltered it drives through the obstacle, filtered it stays clear
and still reaches the goal."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "unicycle_obstacle.py"


def _load():
    spec = importlib.util.spec_from_file_location("unicycle_obstacle", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_filtered_run_avoids_the_obstacle_and_reaches_the_goal(tmp_path, capsys):
    ex = _load()
    runs = ex.main(["--out", str(tmp_path)])
    free, safe = runs["unfiltered"], runs["filtered"]
    centre = np.array(ex.OBSTACLE)

    def distances(run):
        return np.hypot(run.states[:, 0] - centre[0], run.states[:, 1] - centre[1])

    # unfiltered: the straight line goes through the obstacle
    assert distances(free).min() < ex.RADIUS
    # filtered: every visited state keeps the radius, and the goal is reached
    assert distances(safe).min() >= ex.RADIUS
    assert safe.min_distance == distances(safe).min()
    assert safe.goal_distance <= 0.1
    assert len(safe.commands) < 600  # stopped at the goal, not at the step limit
    # the filter actually intervened, and every step was verified (no fallback)
    assert "projected" in safe.statuses
    assert set(safe.statuses) <= {"passed", "projected"}
    # commands stay in the box
    assert (safe.commands >= np.array(ex.U_MIN)).all() and (safe.commands <= np.array(ex.U_MAX)).all()
    assert (tmp_path / "unicycle_obstacle.png").stat().st_size > 1000
    assert "stays clear" in capsys.readouterr().out


def test_cli_demo_prints_the_table_and_writes_the_png(tmp_path, capsys):
    from safefilter.cli import SUBCOMMANDS, build_parser, main

    build_parser()  # imports the subcommand modules
    assert "demo" in SUBCOMMANDS
    assert main(["demo", "--analytic", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    lines = {line.split()[0] + " " + line.split()[1]: line for line in out.splitlines() if line.startswith(("with", "without"))}
    assert lines["without filter"].split()[4] == "yes"  # collision column
    assert lines["with filter"].split()[4] == "no"
    assert (tmp_path / "demo_unicycle.png").stat().st_size > 1000


def test_cli_without_command_shows_help(capsys):
    from safefilter.cli import main

    assert main([]) == 2
    assert "demo" in capsys.readouterr().out
