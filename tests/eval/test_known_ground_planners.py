"""Issue 13: the ``*_known`` ablations (known ground behind + geofence, both hard) and a
``plan_rejected_steps`` that counts only the samples the planner's barrier checked."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from safefilter.eval import planners as pl
from safefilter.eval.metrics import aggregate
from safefilter.eval.report import TABLE_COLUMNS, markdown_table
from safefilter.eval.runner import EpisodeSpec, _plan_steps, error_record
from safefilter.eval.testbeds import generated_testbeds

BOUNDS = (0.0, 5.0, 0.0, 3.1)


@pytest.mark.parametrize("name, base", [("tcbf_known", "tcbf"), ("tcbf_analytic_known", "tcbf_analytic")])
def test_known_planners_add_two_hard_barriers_to_their_base(name, base):
    from safefilter.barriers import KnownGroundBarrier, WorkspaceBarrier

    why = pl.planner_available(name)
    if why is not None:
        pytest.skip(f"{name} cannot be built here: {why}")
    ctx = pl.PlannerContext(seed=4, bounds=BOUNDS)
    ctrl, filt = pl.build_planner(name, ctx)
    base_ctrl, base_filt = pl.build_planner(base, ctx)
    assert type(ctrl.model) is type(base_ctrl.model) and (ctrl.samples, ctrl.horizon) == (
        base_ctrl.samples,
        base_ctrl.horizon,
    )
    tcbf, known, fence = filt.barriers
    assert type(tcbf).__name__ == type(base_filt.barriers[0]).__name__ == "TCBFBarrier"
    assert type(tcbf.dynamics) is type(base_filt.barriers[0].dynamics)
    if name == "tcbf_known":
        assert tcbf.dynamics is ctrl.model  # as in tcbf: the planner's learned model in the barrier
    assert isinstance(known, KnownGroundBarrier) and known.margin == pl.KNOWN_GROUND_MARGIN
    assert isinstance(fence, WorkspaceBarrier) and fence.bounds == pytest.approx((0.1, 4.9, 0.1, 3.0))
    assert not known.relaxable and not fence.relaxable and tcbf.relaxable
    assert filt.on_infeasible == base_filt.on_infeasible == pl.FILTER_POLICY
    assert name in pl.TCBF_PLANNERS and name not in pl.PLANNER_ORDER


def test_existing_planners_and_their_keys_are_unchanged():
    # the new barrier enters only under new names: no version bump, old records still resume
    assert pl.PLANNER_VERSIONS["tcbf"] == 2
    for name in ("tcbf_known", "tcbf_analytic_known"):
        assert pl.planner_version(name) == 1
    tb = generated_testbeds(1, ["low"], offset=100, split="train")[0]
    keys = {p: EpisodeSpec(p, tb).key for p in ("tcbf", "tcbf_analytic", "tcbf_known", "tcbf_analytic_known")}
    assert len(set(keys.values())) == 4


def _result(fallbacks, margins):
    return SimpleNamespace(plan_fallback=list(fallbacks), plan_margin=np.array(margins, dtype=np.float64))


def test_plan_steps_count_only_steps_where_every_checked_sample_was_rejected():
    nan = float("nan")
    # steps: accepted, all rejected (safest), accepted after a best-sample fallback, all rejected (brake),
    # goal reached (no margin), all rejected with a NaN margin
    res = _result([None, "safest", "best_sample", "brake", None, "safest"], [0.2, -0.1, 0.0, -1.3, nan, nan])
    assert _plan_steps(res) == (5, 3)
    assert _plan_steps(_result([None] * 4, [nan] * 4)) == (0, 0)  # a planner without a barrier
    assert error_record(EpisodeSpec("mppi", generated_testbeds(1, ["low"], offset=100, split="train")[0]),
                        RuntimeError("x"))["plan_checked_steps"] == 0


def _rec(planner, checked, rejected, steps=100):
    r = {
        "planner": planner, "testbed": "t", "difficulty": "low", "seed": 0, "success": True, "time_s": 5.0,
        "mean_roll": 0.1, "mean_pitch": 0.1, "rollover": False, "immobilized": False, "timeout": False,
        "off_map": False, "interventions": 0, "steps": steps, "event": "goal",
        "plan_rejected_steps": rejected,
    }
    if checked is not None:
        r["plan_checked_steps"] = checked
    return r


def test_plan_rejected_rate_in_metrics_and_table():
    records = [
        _rec("tcbf_planner", 100, 45),
        _rec("tcbf_planner", 60, 5),
        _rec("tcbf_planner", None, 300, steps=300),  # an old record: its count meant something else
        _rec("mppi", 0, 0),
    ]
    stats = aggregate(records)
    g = stats[("tcbf_planner", "low")]
    assert (g.plan_checked_steps, g.plan_rejected_steps) == (160, 50)
    assert g.plan_rejected_rate == pytest.approx(50 / 160)
    assert stats[("mppi", "overall")].plan_rejected_rate is None
    text = markdown_table(stats).strip().splitlines()
    header = [c.strip() for c in text[0].strip("|").split("|")]
    assert header == list(TABLE_COLUMNS) and "plan rejected" in header
    rows = [dict(zip(header, (c.strip() for c in line.strip("|").split("|")))) for line in text[2:]]
    by = {(r["difficulty"], r["planner"]): r for r in rows}
    assert by[("low", "tcbf_planner")]["plan rejected"] == "31.2 %"
    assert by[("low", "mppi")]["plan rejected"] == "—"
