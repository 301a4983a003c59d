"""Table I v2: ``tal`` (MPPI on the learned model), ``tcbf`` over ``tal``, ``tcbf_analytic``, old records."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from safefilter.errors import ConfigError
from safefilter.eval import planners as pl

REPO = Path(__file__).resolve().parents[2]


def _need(name: str) -> None:
    why = pl.planner_available(name)
    if why is not None:
        pytest.skip(f"{name} cannot be built here: {why}")


def test_table_order_and_registry():
    assert pl.PLANNER_ORDER == ("wmvct", "tal", "tcbf", "tcbf_planner", "mppi", "rollpitch")
    assert set(pl.PLANNER_ORDER) <= set(pl.PLANNERS)
    assert "tcbf_analytic" in pl.PLANNERS and "tcbf_analytic" not in pl.PLANNER_ORDER
    assert {"tcbf", "tcbf_analytic"} <= pl.TCBF_PLANNERS and "tal" not in pl.TCBF_PLANNERS
    assert pl.planner_version("tcbf") == 2 and pl.planner_version("mppi") == 1


def test_tcbf_is_the_filter_over_tal_with_the_learned_model_in_its_barrier():
    from safefilter.dynamics import LearnedKinodynamicModel
    from safefilter.filter import SafetyFilter
    from safefilter.nominal import GoalStabilityMPC

    _need("tcbf")
    ctrl, filt = pl.build_planner("tcbf", pl.PlannerContext(seed=2))
    assert isinstance(ctrl, GoalStabilityMPC) and ctrl.barrier is None
    assert isinstance(ctrl.model, LearnedKinodynamicModel)
    assert (ctrl.samples, ctrl.horizon) == (pl.TAL_SAMPLES, pl.TAL_HORIZON)
    assert isinstance(filt, SafetyFilter) and filt.on_infeasible == pl.FILTER_POLICY
    (barrier,) = filt.barriers
    assert type(barrier).__name__ == "TCBFBarrier"
    assert barrier.dynamics is ctrl.model  # the planner's learned model predicts the barrier's next pose
    tal, none = pl.build_planner("tal", pl.PlannerContext(seed=2))
    assert none is None and (tal.samples, tal.horizon) == (ctrl.samples, ctrl.horizon)


def test_tcbf_analytic_is_the_old_configuration():
    from safefilter.dynamics import KinodynamicModel
    from safefilter.nominal import GoalStabilityMPC

    _need("tcbf_analytic")
    ctrl, filt = pl.build_planner("tcbf_analytic", pl.PlannerContext(seed=2))
    assert isinstance(ctrl, GoalStabilityMPC) and type(ctrl.model) is KinodynamicModel
    assert (ctrl.samples, ctrl.horizon, ctrl.barrier) == (800, 10, None)
    (barrier,) = filt.barriers
    assert type(barrier).__name__ == "TCBFBarrier" and type(barrier.dynamics) is KinodynamicModel
    # the ablation keeps mppi + the learned model in the barrier only
    if pl.planner_available("tcbf_learned_dynamics") is None:
        from safefilter.dynamics import LearnedKinodynamicModel

        c, f = pl.build_planner("tcbf_learned_dynamics", pl.PlannerContext(seed=2))
        assert type(c.model) is KinodynamicModel and isinstance(f.barriers[0].dynamics, LearnedKinodynamicModel)


def test_old_records_map_to_the_planner_that_builds_them_today():
    old = {"planner": "tcbf", "testbed": "low-3"}  # every committed record: no planner_version
    assert pl.record_planner_version(old) == 1
    assert pl.current_planner(old) == "tcbf_analytic"
    assert pl.current_planner({**old, "planner_version": 2}) == "tcbf"
    assert pl.current_planner({"planner": "mppi"}) == "mppi"
    assert pl.current_planner({"planner": "tcbf_analytic"}) == "tcbf_analytic"
    with pytest.raises(ConfigError, match="planner_version"):
        pl.record_planner_version({**old, "planner_version": "2"})
    committed = REPO / "benchmarks" / "results" / "table1" / "episodes.jsonl"
    if committed.is_file():
        with committed.open() as fh:
            recs = [json.loads(line) for line, _ in zip(fh, range(200))]
        tcbf = [r for r in recs if r["planner"] == "tcbf"]
        assert tcbf and all(pl.current_planner(r) == "tcbf_analytic" for r in tcbf)


def test_planner_as_recorded_builds_the_old_configuration_under_the_old_name():
    from safefilter.dynamics import KinodynamicModel
    from safefilter.eval.runner import EpisodeSpec, episode_seed
    from safefilter.eval.testbeds import TestbedSpec

    _need("tcbf_analytic")
    tb = TestbedSpec("low-3", "low", 3, {"kind": "generated", "difficulty": "low", "seed": 3})
    key_before = EpisodeSpec("tcbf", tb).key
    original = pl.PLANNERS["tcbf"]
    with pl.planner_as_recorded({"planner": "tcbf"}) as now:
        assert now == "tcbf_analytic"
        ctrl, filt = pl.build_planner("tcbf", pl.PlannerContext(seed=2))
        assert type(ctrl.model) is KinodynamicModel and type(filt.barriers[0].dynamics) is KinodynamicModel
        assert pl.planner_version("tcbf") == 1
        spec = EpisodeSpec("tcbf", tb)
        # the record's seed; its key is the version-1 key (no planner_version in the hash), not today's
        assert spec.seed == episode_seed(3, "tcbf") and spec.key != key_before
    assert pl.PLANNERS["tcbf"] is original and pl.planner_version("tcbf") == 2
    assert EpisodeSpec("tcbf", tb).key == key_before
    with pl.planner_as_recorded({"planner": "tcbf", "planner_version": 2}) as now:
        assert now == "tcbf" and pl.PLANNERS["tcbf"] is original
    with pytest.raises(RuntimeError), pl.planner_as_recorded({"planner": "tcbf"}):
        raise RuntimeError("restored on error too")
    assert pl.PLANNERS["tcbf"] is original and pl.planner_version("tcbf") == 2


def test_reproduce_records_reruns_an_old_tcbf_record_as_tcbf_analytic(tmp_path, capsys, benchmark_script):
    pytest.importorskip("mujoco")
    pytest.importorskip("gymnasium")
    from safefilter.eval.benchmark import deterministic_view
    from safefilter.eval.runner import EpisodeSpec, run_episode_spec
    from safefilter.eval.testbeds import TestbedSpec

    _need("tcbf_analytic")
    _need("tcbf")
    tb = TestbedSpec("low-3", "low", 3, {"kind": "generated", "difficulty": "low", "seed": 3})  # training split
    spec = EpisodeSpec("tcbf", tb, timeout_s=0.2)
    with pl.planner_as_recorded({"planner": "tcbf"}):  # what `tcbf` recorded before Table I v2
        old = run_episode_spec(spec)
    assert "planner_version" not in old or old["planner_version"] == 1
    path = tmp_path / "episodes.jsonl"
    path.write_text(json.dumps(old) + "\n")
    mod = benchmark_script("reproduce_records")
    assert mod.current_planner(old) == "tcbf_analytic"
    assert mod.main([str(path), "--planners", "tcbf_analytic"]) == 0
    out = capsys.readouterr().out
    assert "tcbf (as tcbf_analytic)" in out and "same" in out
    # without the mapping the record would not reproduce: today's `tcbf` plans on the learned model
    new = run_episode_spec(spec)
    assert new["step_ms"]["filter"] and deterministic_view(new) != deterministic_view(old)


def test_tcbf_planner_is_the_condition_inside_tal_and_its_old_form_is_an_ablation():
    from safefilter.dynamics import KinodynamicModel, LearnedKinodynamicModel
    from safefilter.nominal import GoalStabilityMPC

    _need("tcbf_planner")
    ctrl, filt = pl.build_planner("tcbf_planner", pl.PlannerContext(seed=2))
    assert filt is None and isinstance(ctrl, GoalStabilityMPC)
    assert isinstance(ctrl.model, LearnedKinodynamicModel) and (ctrl.samples, ctrl.horizon) == (
        pl.TAL_SAMPLES,
        pl.TAL_HORIZON,
    )
    assert type(ctrl.barrier).__name__ == "TCBFBarrier" and ctrl.barrier.dynamics is ctrl.model
    assert ctrl.barrier_mode == "reject" and ctrl.barrier_samples is None  # every sample checked
    assert pl.planner_version("tcbf_planner") == 2
    # the configuration recorded before Table I v2
    old_ctrl, old_filt = pl.build_planner("tcbf_planner_analytic", pl.PlannerContext(seed=2))
    assert old_filt is None and type(old_ctrl.model) is KinodynamicModel and old_ctrl.samples == 800
    assert type(old_ctrl.barrier.dynamics) is KinodynamicModel
    assert old_ctrl.barrier_samples == pl.TCBF_PLANNER_SAMPLES and old_ctrl.barrier_mode == "reject"
    old = {"planner": "tcbf_planner", "testbed": "low-3"}  # a committed record: no planner_version
    assert pl.current_planner(old) == "tcbf_planner_analytic"
    assert pl.current_planner({**old, "planner_version": 2}) == "tcbf_planner"
    assert "tcbf_planner_analytic" in pl.TCBF_PLANNERS and "tcbf_planner_analytic" not in pl.PLANNER_ORDER
