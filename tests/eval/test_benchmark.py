"""The benchmark harness: planners, metrics, report, resuming, determinism, DEM pairs, the CLI."""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import numpy as np
import pytest

from safefilter.errors import ConfigError, FileFormatError, InputError
from safefilter.eval import benchmark as bm
from safefilter.eval.custom_terrain import choose_pairs, dem_testbeds, load_terrain
from safefilter.eval.diagnose import CAUSES, diagnose_record
from safefilter.eval.metrics import aggregate, mean_std
from safefilter.eval.report import TABLE_COLUMNS, markdown_table
from safefilter.terrain import HeightMap, analyze

pytest.importorskip("mujoco")
pytest.importorskip("gymnasium")


# ---------------------------------------------------------------------- fixtures
def _write_tiny_dem(path, *, seed: int = 0) -> None:
    """2.0 m × 1.2 m of gentle bumps at 0.02 m (npz: heights [m], resolution [m/cell])."""
    rng = np.random.default_rng(seed)
    x = np.arange(101) * 0.02
    y = np.arange(61) * 0.02
    h = 0.01 * np.sin(3.0 * x)[:, None] * np.cos(2.0 * y)[None, :] + 0.002 * rng.standard_normal((101, 61))
    np.savez(path, heights=h, resolution=np.float64(0.02))


@pytest.fixture(scope="module")
def tiny_testbeds(tmp_path_factory):
    path = tmp_path_factory.mktemp("dem") / "tiny.npz"
    _write_tiny_dem(path)
    a = dem_testbeds(path, start=(0.5, 0.6, 0.0), goal=(1.5, 0.6))[0]
    b = bm.TestbedSpec("tiny-1", "custom", 1, a.terrain, (0.5, 0.5, 0.2), (1.5, 0.7))
    return [a, b]


def _record(planner, difficulty, success, time_s, roll, pitch, steps, interventions=0, *, event=None,
            filtered=False, planner_ms=(), filter_ms=(), testbed="t"):
    event = event or ("goal" if success else "timeout")
    return {
        "planner": planner, "testbed": testbed, "difficulty": difficulty, "seed": 0, "success": success,
        "time_s": time_s, "mean_roll": roll, "mean_pitch": pitch, "rollover": event == "rollover",
        "immobilized": event == "immobilized", "timeout": event == "timeout", "off_map": event == "off_map",
        "interventions": interventions, "steps": steps, "filtered": filtered, "event": event,
        "step_ms": {"planner": list(planner_ms), "filter": list(filter_ms)},
    }


HAND_MADE = [
    _record("A", "low", True, 10.0, 0.1, 0.05, 100, 10, filtered=True, planner_ms=(1, 2, 3), filter_ms=(0.5, 0.7)),
    _record("A", "low", True, 14.0, 0.3, 0.15, 140, 4, filtered=True, planner_ms=(4,), filter_ms=(0.9,)),
    _record("A", "low", False, 3.0, 0.5, 0.10, 30, 16, event="rollover", filtered=True, planner_ms=(5,)),
    _record("A", "medium", False, 60.0, 0.2, 0.2, 600, 0, event="timeout", filtered=True, planner_ms=(6,)),
    _record("B", "low", False, 20.0, 0.4, 0.3, 200, event="immobilized", planner_ms=(7, 9)),
    _record("B", "medium", True, 30.0, 0.0, 0.1, 300, planner_ms=(8,)),
]


# ---------------------------------------------------------------------- metrics and table
def test_metrics_on_hand_made_records_are_exact():
    stats = aggregate(HAND_MADE, planners=["A", "B"])
    assert list(stats) == [("A", "low"), ("A", "medium"), ("A", "overall"),
                           ("B", "low"), ("B", "medium"), ("B", "overall")]
    g = stats[("A", "low")]
    assert (g.n, g.successes, g.rollovers, g.immobilized, g.timeouts, g.off_map) == (3, 2, 1, 0, 0, 0)
    assert g.success_rate == pytest.approx(2 / 3)
    assert (g.time_mean, g.time_std) == pytest.approx((12.0, 2.0))  # successes only: 10 and 14
    assert g.roll_mean == pytest.approx(0.3) and g.roll_std == pytest.approx(math.sqrt(0.08 / 3))
    assert g.pitch_mean == pytest.approx(0.1) and g.pitch_std == pytest.approx(math.sqrt(0.005 / 3))
    assert (g.interventions, g.filtered_steps) == (30, 270)
    assert g.intervention_rate == pytest.approx(1 / 9)
    assert g.filter_ms == pytest.approx(0.7)  # median of 0.5, 0.7, 0.9
    assert g.planner_ms == pytest.approx(3.0)  # median of 1, 2, 3, 4, 5

    o = stats[("A", "overall")]
    assert (o.n, o.successes, o.timeouts, o.rollovers) == (4, 2, 1, 1)
    assert o.success_rate == 0.5
    assert o.roll_mean == pytest.approx(0.275)
    assert o.intervention_rate == pytest.approx(30 / 870)
    assert o.planner_ms == pytest.approx(3.5)

    b = stats[("B", "low")]
    assert (b.successes, b.immobilized, b.time_mean, b.time_std) == (0, 1, None, None)
    assert b.intervention_rate is None and b.filter_ms is None  # no filter ran
    assert stats[("B", "overall")].planner_ms == pytest.approx(8.0)
    assert stats[("B", "medium")].time_std == 0.0  # population std of one value


def test_metrics_reject_incomplete_records_and_nan():
    bad = dict(HAND_MADE[0])
    del bad["mean_pitch"]
    with pytest.raises(InputError, match="mean_pitch"):
        aggregate([bad])
    with pytest.raises(InputError):
        mean_std([1.0, float("nan")])
    assert mean_std([]) == (None, None)


def test_markdown_table_rows_and_columns():
    text = markdown_table(aggregate(HAND_MADE, planners=["A", "B"]))
    lines = text.strip().splitlines()
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    assert header == list(TABLE_COLUMNS)
    assert "success" in header and "time [s]" in header and "interventions" in header
    assert set(lines[1].replace("|", "")) == {"-"}
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in lines[2:]]
    assert [(r[0], r[1]) for r in rows] == [("low", "A"), ("low", "B"), ("medium", "A"), ("medium", "B"),
                                           ("overall", "A"), ("overall", "B")]
    assert all(len(r) == len(header) for r in rows)
    low_a = dict(zip(header, rows[0]))
    assert low_a["success"] == "66.7 % (2/3)"
    assert low_a["time [s]"] == "12.00 ± 2.00"
    assert low_a["roll [rad]"] == f"0.300 ± {math.sqrt(0.08 / 3):.3f}"
    assert low_a["rollover"] == "1" and low_a["interventions"] == "11.1 %"
    low_b = dict(zip(header, rows[1]))
    assert low_b["time [s]"] == "—" and low_b["interventions"] == "—" and low_b["immobilized"] == "1"


# ---------------------------------------------------------------------- planners and seeds
def test_planner_registry_builds_each_planner():
    from safefilter.barriers.terrain import RollPitchBarrier
    from safefilter.data.labels import LABEL_CRITERIA
    from safefilter.filter import SafetyFilter
    from safefilter.nominal import GoalStabilityMPC, WMVCTPlanner

    assert set(bm.PLANNER_ORDER) <= set(bm.PLANNERS)
    ctx = bm.PlannerContext(seed=3)
    c, f = bm.build_planner("wmvct", ctx)
    assert isinstance(c, WMVCTPlanner) and f is None
    assert (c.n_steering, c.depth, c.tilt_threshold) == (11, 5, pytest.approx(math.radians(10)))
    c, f = bm.build_planner("mppi", ctx)
    assert isinstance(c, GoalStabilityMPC) and c.barrier is None and f is None
    c, f = bm.build_planner("rollpitch", ctx)
    assert isinstance(c, GoalStabilityMPC) and c.barrier is None and isinstance(f, SafetyFilter)
    (barrier,) = f.barriers
    assert isinstance(barrier, RollPitchBarrier)
    assert (barrier.roll_max, barrier.pitch_max) == (LABEL_CRITERIA.roll_thresh, LABEL_CRITERIA.pitch_thresh)
    for name in ("tcbf", "tcbf_planner"):
        why = bm.planner_available(name)
        if why is None:  # the shipped model and TCBFBarrier exist
            c, f = bm.build_planner(name, ctx)
            barrier = f.barriers[0] if name == "tcbf" else c.barrier
            assert type(barrier).__name__ == "TCBFBarrier"
            assert (f is None) == (name == "tcbf_planner")
            if name == "tcbf_planner":
                assert c.barrier_mode == "reject"
        else:
            assert "T-CBF" in why or "model" in why
    if bm.planner_available("tcbf_learned_dynamics") is None:
        from safefilter.dynamics import LearnedKinodynamicModel

        c, f = bm.build_planner("tcbf_learned_dynamics", ctx)
        assert isinstance(f.barriers[0].dynamics, LearnedKinodynamicModel)
        assert f.on_infeasible == bm.FILTER_POLICY == "slack"
    if bm.planner_available("tcbf_geofence") is None:
        from safefilter.barriers import WorkspaceBarrier

        _, f = bm.build_planner("tcbf_geofence", bm.PlannerContext(seed=3, bounds=(0.0, 5.0, 0.0, 3.1)))
        fence = f.barriers[1]
        assert isinstance(fence, WorkspaceBarrier) and fence.bounds == pytest.approx((0.1, 4.9, 0.1, 3.0))
        with pytest.raises(ConfigError, match="bounds"):
            bm.build_planner("tcbf_geofence", ctx)
    if bm.planner_available("tcbf_brake") is None:
        assert bm.build_planner("tcbf_brake", ctx)[1].on_infeasible == "brake"
    assert not {"tcbf_learned_dynamics", "tcbf_brake", "tcbf_geofence"} & set(bm.PLANNER_ORDER)  # ablations, not Table I columns
    with pytest.raises(ConfigError, match="unknown planner"):
        bm.build_planner("nope", ctx)


def test_episode_seed_depends_on_testbed_and_planner():
    s = bm.episode_seed(10000, "mppi")
    assert s == bm.episode_seed(10000, "mppi")
    assert len({s, bm.episode_seed(10001, "mppi"), bm.episode_seed(10000, "tcbf")}) == 3
    assert 0 <= s < 2**32
    with pytest.raises(ConfigError):
        bm.episode_seed(-1, "mppi")


def test_generated_testbeds_come_from_the_eval_split():
    from safefilter.terrain import EVAL_SEEDS

    tbs = bm.generated_testbeds(10)
    assert len(tbs) == 30
    assert [t.difficulty for t in tbs] == ["low"] * 10 + ["medium"] * 10 + ["high"] * 10
    assert all(t.seed in EVAL_SEEDS for t in tbs) and len({t.id for t in tbs}) == 30
    specs = bm.episode_specs(tbs[:2], ["mppi", "wmvct"], timeout_s=60.0)
    assert len({s.key for s in specs}) == 4
    assert bm.EpisodeSpec.from_dict(specs[0].to_dict()) == specs[0]
    fresh = bm.generated_testbeds(10, offset=10)  # `--testbed-offset 10`: a second, disjoint set
    assert all(t.seed in EVAL_SEEDS for t in fresh) and not {t.id for t in fresh} & {t.id for t in tbs}


# ---------------------------------------------------------------------- episodes: resume, determinism
def test_resume_runs_nothing_twice(tiny_testbeds, tmp_path):
    specs = bm.episode_specs(tiny_testbeds, ["mppi"], timeout_s=0.5)
    calls = []

    def runner(d):
        calls.append((d["planner"], d["testbed"]["id"]))
        return bm.run_episode_spec(d)

    path = tmp_path / "episodes.jsonl"
    first = bm.run_benchmark(specs, path, runner=runner, progress=False)
    assert (first.ran, first.skipped, len(calls)) == (2, 0, 2)
    assert len(path.read_text().splitlines()) == 2
    second = bm.run_benchmark(specs, path, runner=runner, progress=False)
    assert (second.ran, second.skipped, len(calls)) == (0, 2, 2)
    assert second.records == first.records
    # one more planner: only its episodes run
    more = bm.episode_specs(tiny_testbeds, ["mppi", "wmvct"], timeout_s=0.5)
    third = bm.run_benchmark(more, path, runner=lambda d: {**bm.deterministic_view(first.records[0]),
                                                           "key": bm.EpisodeSpec.from_dict(d).key,
                                                           "planner": d["planner"]}, progress=False)
    assert (third.ran, third.skipped) == (2, 2)
    assert len(bm.load_records(path)) == 4


def test_record_fields_and_determinism(tiny_testbeds):
    spec = bm.EpisodeSpec("mppi", tiny_testbeds[0], timeout_s=0.5)
    a = bm.run_episode_spec(spec)
    b = bm.run_episode_spec(spec.to_dict())
    for key in ("planner", "testbed", "difficulty", "seed", "success", "time_s", "mean_roll", "mean_pitch",
                "rollover", "immobilized", "timeout", "interventions"):
        assert key in a
    assert a["planner"] == "mppi" and a["testbed"] == "tiny-0" and a["difficulty"] == "custom"
    assert a["event"] == "timeout" and a["timeout"] and not a["success"] and a["steps"] == 5
    assert a["time_s"] == pytest.approx(0.5)
    assert len(a["trajectory"]) == 6 and len(a["step_ms"]["planner"]) == 5
    assert a["trajectory"][-1][0] > a["trajectory"][0][0]  # it drove towards the goal
    assert bm.deterministic_view(a) == bm.deterministic_view(b)
    json.dumps(a, allow_nan=False)


def test_process_pool_matches_in_process(tiny_testbeds, tmp_path):
    specs = bm.episode_specs(tiny_testbeds, ["rollpitch"], timeout_s=0.3)
    serial = bm.run_benchmark(specs, tmp_path / "a.jsonl", workers=1, progress=False)
    pooled = bm.run_benchmark(specs, tmp_path / "b.jsonl", workers=2, progress=False)
    assert pooled.ran == 2 and not pooled.errors
    assert [bm.deterministic_view(r) for r in pooled.records] == [bm.deterministic_view(r) for r in serial.records]
    assert all(r["filtered"] for r in pooled.records)


@pytest.fixture(scope="module")
def untrained_tcbf(tmp_path_factory):
    """A saved T-CBF network with random weights: exercises the wiring, says nothing about safety."""
    import torch

    from safefilter.barriers.tcbf import TCBF, save_model

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        net = TCBF()
    prefix = tmp_path_factory.mktemp("model") / "tcbf_random"
    save_model(net, prefix, provenance={"train_config": {"loss": {"gamma": 0.25}}})
    return str(prefix) + ".json"


def test_tcbf_planners_run_end_to_end_with_a_given_model(tiny_testbeds, untrained_tcbf):
    from safefilter.filter import SafetyFilter

    ctx = bm.PlannerContext(seed=1, tcbf_model=untrained_tcbf)
    c, f = bm.build_planner("tcbf", ctx)
    assert isinstance(f, SafetyFilter) and type(f.barriers[0]).__name__ == "TCBFBarrier"
    assert f.barriers[0].gamma == 0.25  # γ from the model's training config
    c, f = bm.build_planner("tcbf_planner", ctx)
    assert f is None and c.barrier_mode == "reject" and c.barrier.gamma == 0.25

    specs = bm.episode_specs(tiny_testbeds[:1], ["tcbf", "tcbf_planner", "mppi"], timeout_s=0.2,
                             tcbf_model=untrained_tcbf)
    assert [s.tcbf_model is not None for s in specs] == [True, True, False]
    for spec in specs[:2]:
        rec = bm.run_episode_spec(spec)
        assert rec["steps"] == 2 and rec["tcbf_model"] == spec.tcbf_model
        assert rec["filtered"] == (spec.planner == "tcbf")
        assert len(rec["step_ms"]["filter"]) == (2 if spec.planner == "tcbf" else 0)
        tr = rec["trace"]  # what `safefilter diagnose` reads
        assert len(tr["t"]) == len(tr["roll"]) == 3 and len(tr["status"]) == len(tr["command"]) == 2
        assert (list(tr["h_now"]) == ["tcbf"]) == (spec.planner == "tcbf")
        assert (tr["plan_margin"][0] is not None) == (spec.planner == "tcbf_planner")
        assert len(tr["plan_fallback"]) == 2
        # the planner's own barrier checked samples on both steps (tcbf_planner), none otherwise
        assert rec["plan_checked_steps"] == (2 if spec.planner == "tcbf_planner" else 0)
        assert rec["plan_rejected_steps"] == sum(f in ("safest", "brake") for f in tr["plan_fallback"])
        assert diagnose_record(rec).cause in CAUSES
        json.dumps(rec, allow_nan=False)  # the trace keeps the record valid JSON (NaN → null)
    other = bm.episode_specs(tiny_testbeds[:1], ["tcbf"], timeout_s=0.2)[0]
    assert other.key != specs[0].key  # another model is another episode
    # replacing the weights a path names changes the key: no stale records on resume
    key = specs[0].key
    weights = Path(untrained_tcbf).with_suffix(".safetensors")
    original = weights.read_bytes()
    try:
        weights.write_bytes(original + b" ")
        assert bm.EpisodeSpec.from_dict(specs[0].to_dict()).key != key
    finally:
        weights.write_bytes(original)
    assert bm.EpisodeSpec.from_dict(specs[0].to_dict()).key == key


def test_results_file_truncated_last_line_is_skipped(tmp_path, caplog):
    path = tmp_path / "episodes.jsonl"
    bm.append_record(path, {"key": "a", "x": 1})
    with path.open("a") as f:
        f.write('{"key": "b", "x"')  # killed mid-write
    with caplog.at_level(logging.WARNING):
        assert [r["key"] for r in bm.load_records(path)] == ["a"]
    assert "malformed last line" in caplog.text
    bm.append_record(path, {"key": "c"})  # starts on a new line
    path.write_text(path.read_text() + '{"key": "d"}\n')
    with pytest.raises(FileFormatError, match="line 2"):
        bm.load_records(path)


# ---------------------------------------------------------------------- episodes that raise
def _failed(planner="A", difficulty="low"):
    """The error record of an episode that raised, as the runner writes it."""
    tb = bm.TestbedSpec("t", "custom", 0, {"kind": "dem", "path": "nowhere.npz"})
    rec = bm.error_record(bm.EpisodeSpec("mppi", tb), InputError("the planner broke"), wall_s=0.1)
    return {**rec, "planner": planner, "difficulty": difficulty}


def test_an_episode_that_raised_counts_in_n_as_a_failure():
    rec = _failed()
    assert rec["event"] == bm.ERROR_EVENT == "error" and rec["error"] == "InputError: the planner broke"
    assert not rec["success"] and rec["steps"] == 0 and rec["trajectory"] == [] and "trace" not in rec
    json.dumps(rec, allow_nan=False)
    stats = aggregate([*HAND_MADE, rec], planners=["A", "B"])
    g, before = stats[("A", "low")], aggregate(HAND_MADE)[("A", "low")]
    assert (g.n, g.successes, g.errors, before.errors) == (4, 2, 1, 0)
    assert g.success_rate == 0.5  # 2 of 4: the episode that raised is a failure
    # it measured nothing: the roll, pitch and time means are those of the other episodes
    assert (g.roll_mean, g.pitch_mean, g.time_mean) == (before.roll_mean, before.pitch_mean, before.time_mean)
    assert (g.interventions, g.filtered_steps) == (before.interventions, before.filtered_steps)
    assert stats[("A", "overall")].errors == 1 and stats[("B", "overall")].errors == 0
    lines = markdown_table(stats).strip().splitlines()
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    assert "error" in header
    low_a = dict(zip(header, (c.strip() for c in lines[2].strip("|").split("|"))))
    assert (low_a["episodes"], low_a["success"], low_a["error"]) == ("4", "50.0 % (2/4)", "1")


@pytest.fixture
def raising_planner():
    """A planner ``test_raising``: mppi filtered by a barrier that raises from its third step on,
    until ``state["broken"]`` is set False (the cause fixed)."""
    from safefilter.barriers import FunctionBarrier
    from safefilter.filter import SafetyFilter
    from safefilter.nominal.registry import COMMAND_BOX, PLANNERS, mppi_controller, register_planner

    state = {"broken": True, "calls": 0}

    def h_now(obs):
        state["calls"] += 1
        if state["broken"] and state["calls"] > 2:
            raise RuntimeError("the barrier's map lookup failed")
        return 1.0

    def factory(ctx):
        state["calls"] = 0
        barrier = FunctionBarrier(h_now, lambda obs, u: 1.0 + 0.0 * u[..., 0], gamma=0.5, name="fragile")
        return mppi_controller(ctx), SafetyFilter([barrier], *COMMAND_BOX)

    register_planner("test_raising", factory, "raises on its third step")
    try:
        yield state
    finally:
        PLANNERS.pop("test_raising", None)


def test_an_episode_that_raises_is_recorded_shown_and_rerun_on_resume(tiny_testbeds, tmp_path, raising_planner,
                                                                      caplog):
    from safefilter.eval.report import write_report

    specs = bm.episode_specs(tiny_testbeds[:1], ["mppi", "test_raising"], timeout_s=0.5)
    calls = []

    def runner(d):
        calls.append(d["planner"])
        return bm.run_episode_spec(d)

    path = tmp_path / "episodes.jsonl"
    with caplog.at_level(logging.ERROR):
        first = bm.run_benchmark(specs, path, runner=runner, progress=False)
    assert (first.ran, first.skipped, calls) == (2, 0, ["mppi", "test_raising"])
    assert list(first.errors) == ["test_raising on tiny-0"]
    assert "map lookup failed" in first.errors["test_raising on tiny-0"]
    assert "test_raising on tiny-0 raised" in caplog.text
    ok, failed = first.records
    assert ok["event"] == "timeout" and failed["event"] == "error" and failed["key"] == specs[1].key
    assert failed["error"].startswith("BarrierError") and "map lookup failed" in failed["error"]
    assert not failed["success"] and failed["wall_s"] > 0
    assert [r["event"] for r in bm.load_records(path)] == ["timeout", "error"]  # on disk, not only in memory

    # the tables: n counts it, as a failure, in the error column; the trajectory plot leaves it out
    stats = aggregate(first.records)
    g = stats[("test_raising", "custom")]
    assert (g.n, g.successes, g.errors, g.roll_mean) == (1, 0, 1, None)
    assert stats[("mppi", "custom")].errors == 0
    drawn = []

    def load_map(tb_id):
        drawn.append(tb_id)
        hm, _, _, hazards = bm.load_testbed(tiny_testbeds[0])
        return hm, hazards

    paths = write_report(first.records, tmp_path / "report", load_map=load_map)
    table = paths["markdown"].read_text()
    header = [c.strip() for c in table.splitlines()[0].strip("|").split("|")]
    row = next(line for line in table.splitlines() if line.startswith("| custom | test_raising |"))
    cells = dict(zip(header, (c.strip() for c in row.strip("|").split("|"))))
    assert (cells["episodes"], cells["success"], cells["error"]) == ("1", "0.0 % (0/1)", "1")
    summary = json.loads(paths["summary"].read_text())
    assert {(d["planner"], d["difficulty"]): d["errors"] for d in summary}[("test_raising", "overall")] == 1
    assert drawn == ["tiny-0"] and (paths["trajectories"] / "tiny-0.png").stat().st_size > 0

    # resuming re-runs the episode that raised (and only it); still broken: a second error record
    second = bm.run_benchmark(specs, path, runner=runner, progress=False)
    assert (second.ran, second.skipped, calls[2:]) == (1, 1, ["test_raising"])
    assert second.errors and second.records[1]["event"] == "error"
    assert len(bm.load_records(path)) == 3
    # the cause fixed: the rerun's record replaces the error (the last record of a key counts)
    raising_planner["broken"] = False
    third = bm.run_benchmark(specs, path, runner=runner, progress=False)
    assert (third.ran, third.skipped, third.errors, calls[3:]) == (1, 1, {}, ["test_raising"])
    assert third.records[1]["event"] == "timeout" and isinstance(third.records[1]["trace"], dict)
    assert third.records[0] == first.records[0]
    assert aggregate(third.records)[("test_raising", "custom")].errors == 0
    fourth = bm.run_benchmark(specs, path, runner=runner, progress=False)
    assert (fourth.ran, fourth.skipped, len(calls)) == (0, 2, 4)
    assert [r["event"] for r in bm.load_records(path)] == ["timeout", "error", "error", "timeout"]


def test_an_episode_that_raises_in_a_worker_process_is_recorded(tiny_testbeds, tmp_path):
    """The process pool's path: a T-CBF planner whose model file does not exist raises in the worker."""
    missing = tmp_path / "no_such_model.json"
    specs = bm.episode_specs(tiny_testbeds[:1], ["mppi", "tcbf"], timeout_s=0.3, tcbf_model=missing)
    run = bm.run_benchmark(specs, tmp_path / "episodes.jsonl", workers=2, progress=False)
    assert (run.ran, run.skipped, list(run.errors)) == (2, 0, ["tcbf on tiny-0"])
    ok, failed = run.records
    assert ok["event"] == "timeout" and failed["event"] == "error" and failed["key"] == specs[1].key
    assert "FileFormatError" in failed["error"] and failed["tcbf_model"] == str(missing.resolve())
    assert failed["wall_s"] is None  # not measured in the pool
    assert aggregate(run.records)[("tcbf", "overall")].errors == 1


# ---------------------------------------------------------------------- custom terrain
def test_choose_pairs_lands_on_connected_free_ground():
    # 4 m × 2 m: flat except a wall of 0.3 m rocks across x ∈ [1.8, 2.2] with a gap at y ∈ [1.4, 1.9]
    h = np.zeros((201, 101))
    x = np.arange(201)[:, None] * 0.02
    y = np.arange(101)[None, :] * 0.02
    h[((x >= 1.8) & (x <= 2.2) & ~((y >= 1.4) & (y <= 1.9))).nonzero()] = 0.3
    hm = HeightMap(h, 0.02)
    pairs = choose_pairs(hm, 4, seed=1, min_distance=2.0)
    assert pairs == choose_pairs(hm, 4, seed=1, min_distance=2.0)
    an = analyze(hm)
    for (sx, sy, yaw), (gx, gy) in pairs:
        assert an.free[an.cell_of(sx, sy)] and an.free[an.cell_of(gx, gy)]
        assert an.connected((sx, sy), (gx, gy))
        assert math.hypot(gx - sx, gy - sy) >= 2.0
        assert yaw == pytest.approx(math.atan2(gy - sy, gx - sx))
        for px, py in ((sx, sy), (gx, gy)):
            assert 0.4 <= px <= 3.6 and 0.4 <= py <= 1.6
    from safefilter.errors import TerrainError

    with pytest.raises(TerrainError):
        choose_pairs(hm, 1, min_distance=10.0)


def test_load_terrain_scales_and_fills(tmp_path):
    h = np.zeros((50, 30))
    h[10, 10] = np.nan
    h[20:, :] = 2.0  # a 2 m step at 0.1 m cells …
    np.savez(tmp_path / "dem.npz", heights=h, resolution=np.float64(0.1))
    hm = load_terrain(tmp_path / "dem.npz", scale=0.1, resolution=0.02)  # … becomes 0.2 m at 0.01 m cells
    assert hm.resolution == 0.02 and hm.known.all()
    assert float(np.nanmax(hm.heights)) == pytest.approx(0.2) and float(np.nanmin(hm.heights)) == 0.0
    assert hm.size == pytest.approx((0.49, 0.29), abs=0.02)


# ---------------------------------------------------------------------- the CLI
def test_the_report_covers_every_record_of_the_folder(tmp_path):
    from safefilter.cli import main

    dem = tmp_path / "tiny.npz"
    _write_tiny_dem(dem)
    out = tmp_path / "out"
    generated = ["evaluate", "--planners", "rollpitch", "--testbeds", "1", "--difficulties", "low",
                 "--timeout", "0.3", "--out", str(out), "--no-progress"]
    assert main(generated) == 0
    first_tb = json.loads((out / "episodes.jsonl").read_text().splitlines()[0])["testbed"]
    custom = ["evaluate", "--terrain", str(dem), "--start", "0.5", "0.6", "0", "--goal", "1.5", "0.6",
              "--planners", "mppi", "--timeout", "0.5", "--out", str(out), "--no-progress"]
    assert main(custom) == 0
    table = (out / "results.md").read_text()
    # both invocations' planners and testbeds are in the table, the summary and the plots
    assert "| custom | mppi | 1 |" in table and "| low | rollpitch | 1 |" in table
    assert "2 episodes: every record in episodes.jsonl, from 2 invocation(s)" in table
    assert "1 record(s) from earlier invocations" in table
    assert {g["planner"] for g in json.loads((out / "summary.json").read_text())} == {"mppi", "rollpitch"}
    assert (out / "trajectories" / "tiny-0.png").exists() and (out / f"trajectories/{first_tb}.png").exists()
    info = json.loads((out / "run.json").read_text())
    assert info["planners"] == ["mppi"] and [r["planners"] for r in info["invocations"]] == [["rollpitch"], ["mppi"]]
    # a rerun of the first command resumes its episode and still reports both
    assert main(generated) == 0
    table = (out / "results.md").read_text()
    assert "| custom | mppi | 1 |" in table and "(0 run now, 1 resumed)" in table
    assert len(json.loads((out / "run.json").read_text())["invocations"]) == 3


def test_cli_tiny_run_writes_table_json_and_plots(tmp_path):
    from safefilter.cli import main

    dem = tmp_path / "tiny.npz"
    _write_tiny_dem(dem)
    out = tmp_path / "out"
    argv = ["evaluate", "--terrain", str(dem), "--start", "0.5", "0.6", "0", "--goal", "1.5", "0.6",
            "--planners", "mppi", "--timeout", "0.5", "--out", str(out), "--no-progress"]
    assert main(argv) == 0
    records = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert len(records) == 1 and records[0]["planner"] == "mppi" and records[0]["testbed"] == "tiny-0"
    table = (out / "results.md").read_text()
    assert "| custom | mppi | 1 |" in table and "| overall | mppi | 1 |" in table
    assert (out / "success_by_difficulty.png").stat().st_size > 0
    assert (out / "trajectories" / "tiny-0.png").stat().st_size > 0
    assert json.loads((out / "summary.json").read_text())[0]["planner"] == "mppi"
    # resumed: nothing runs again
    assert main(argv) == 0
    assert len((out / "episodes.jsonl").read_text().splitlines()) == 1
    assert "0 run now, 1 resumed" in (out / "results.md").read_text()
    # bad input: unknown planner, --start without --terrain
    assert main(["evaluate", "--planners", "nope", "--out", str(out)]) == 2
    assert main(["evaluate", "--testbed-offset", "-1", "--out", str(out)]) == 2
    assert main(["evaluate", "--start", "0", "0", "0", "--goal", "1", "1", "--out", str(out)]) == 2
