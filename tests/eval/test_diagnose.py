"""Failure diagnosis of benchmark records: each cause on hand-made traces, the step verdicts, the command."""

from __future__ import annotations

import json

import numpy as np
import pytest

from safefilter.cli import main
from safefilter.errors import InputError
from safefilter.eval.diagnose import cause_table, closed_loop_table, diagnose_record, plot_trace


def _record(event, h=None, status=None, plan=None, n=30, roll_end=0.8, planner="tcbf"):
    """A straight drive at 0.5 m/s whose roll ramps to ``roll_end`` over the last 8 steps."""
    t = np.arange(n + 1) * 0.1
    roll = np.zeros(n + 1)
    roll[-8:] = np.linspace(0.1, roll_end, 8)
    traj = np.stack([0.05 * np.arange(n + 1), np.zeros(n + 1)], axis=1)
    cmd = np.tile([0.5, 0.0], (n, 1))
    trace = {
        "t": t.tolist(), "roll": roll.tolist(), "pitch": [0.0] * (n + 1),
        "nominal": cmd.tolist(), "command": cmd.tolist(),
        "status": status if status is not None else ["passed"] * n,
        "h_now": {} if h is None else {"tcbf": list(h)},
        "margin": {} if h is None else {"tcbf": [0.0] * n},
        "plan_margin": [None] * n if plan is None else list(plan),
        "plan_rejected": [0] * n,
    }
    return {"key": f"{planner}-{event}", "planner": planner, "testbed": "high-1", "difficulty": "high", "event": event,
            "trajectory": traj.tolist(), "trace": trace}


N = 30
SAFE_H = [0.2] * N
WARN_H = [0.2] * (N - 5) + [-0.1] * 5


@pytest.mark.parametrize(
    "record,cause",
    [
        (_record("goal", SAFE_H, roll_end=0.1), "success"),
        (_record("rollover", planner="mppi"), "unfiltered"),
        (_record("rollover", SAFE_H), "barrier_missed"),
        (_record("rollover", WARN_H, ["passed"] * (N - 2) + ["relaxed"] * 2), "infeasible"),
        (_record("rollover", WARN_H, ["passed"] * (N - 5) + ["projected"] * 5), "condition_held"),
        (_record("rollover", plan=[0.1] * (N - 3) + [-0.05] * 3, planner="tcbf_planner"), "infeasible"),
        (_record("rollover", [0.2] * N, ["relaxed"] + ["passed"] * (N - 1)), "barrier_missed"),  # outside window
    ],
)
def test_each_cause(record, cause):
    assert diagnose_record(record).cause == cause


def test_step_verdicts_against_the_episode_labels():
    d = diagnose_record(_record("rollover", WARN_H, ["passed"] * N))
    # roll reaches the 0.52 rad label threshold at instant 28 (0.6 rad); 0.8 s = 8 steps (0.4 m) of
    # look-ahead → instants 20…29 of the 30 steps are unsafe; the barrier warns on 25…29
    assert d.unsafe_steps == 10 and d.warned_steps == 5
    assert d.true_warnings == 5 and d.missed == 5 and d.false_alarms == 0
    assert d.first_warning_s == pytest.approx(0.5)
    unfiltered = [diagnose_record(_record(e, planner="mppi", roll_end=0.1)) for e in ("rollover", "goal")]
    assert [u.has_barrier for u in unfiltered] == [False, False] and unfiltered[1].cause == "success"
    table = closed_loop_table([d, *unfiltered])
    assert "| tcbf | 30 | 10 | 5 | 50.0% (5) | 0.0% (0) |" in table and "mppi" not in table
    assert "| tcbf | 0 | 0 | 0 | 0 | 1 |" in cause_table([d])


def test_bad_records_raise_input_error():
    with pytest.raises(InputError, match="no 'trace'"):
        diagnose_record({"planner": "mppi", "testbed": "x"})
    rec = _record("rollover", SAFE_H)
    rec["trace"]["status"] = rec["trace"]["status"][:-1]
    with pytest.raises(InputError, match="lengths"):
        diagnose_record(rec)
    with pytest.raises(InputError):
        diagnose_record(_record("rollover", SAFE_H), window_s=0.0)


def test_diagnose_command_writes_table_json_and_plots(tmp_path):
    recs = [_record("rollover", WARN_H, ["passed"] * (N - 2) + ["relaxed"] * 2), _record("goal", SAFE_H, roll_end=0.1),
            {"key": "old", "planner": "mppi", "testbed": "old", "event": "goal"}]  # an old record without a trace
    (tmp_path / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    assert main(["diagnose", str(tmp_path)]) == 0
    text = (tmp_path / "diagnosis.md").read_text()
    assert "1 without a trace skipped" in text and "| tcbf | 1 | 0 | 0 | 1 | 0 |" in text
    assert [d["cause"] for d in json.loads((tmp_path / "diagnosis.json").read_text())] == ["infeasible", "success"]
    assert (tmp_path / "diagnosis" / "tcbf-high-1.png").stat().st_size > 1000
    assert main(["diagnose", str(tmp_path / "nowhere")]) == 2
    fig = plot_trace(recs[0])
    assert len(fig.axes) == 3
