"""Episode keys hash every model file an episode loads, the learned forward model included."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

import safefilter.dynamics.learned as learned_pkg
import safefilter.dynamics.learned.io as learned_io
from safefilter.eval import runner
from safefilter.eval.planners import LEARNED_DYNAMICS_PLANNERS, PLANNERS, PlannerContext, build_planner
from safefilter.eval.runner import LEGACY_DYNAMICS_SHA256, EpisodeSpec, find_record
from safefilter.eval.testbeds import TestbedSpec

RECORDS = Path(__file__).parents[2] / "benchmarks/results/tcbf_v2/closed_loop/s6_tal_rocks/episodes.jsonl"


def _testbed(seed: int = 100, difficulty: str = "low") -> TestbedSpec:
    terrain = {"kind": "generated", "difficulty": difficulty, "seed": seed}
    return TestbedSpec(f"{difficulty}-{seed}", difficulty, seed, terrain)


@pytest.fixture
def other_dynamics(tmp_path, monkeypatch):
    """The shipped learned model's files copied, one byte of the weights changed, and made the default."""
    src = learned_io.default_dynamics_path()
    dst = tmp_path / src.name
    shutil.copy(src, dst)
    weights = bytearray(src.with_suffix(".safetensors").read_bytes())
    weights[-1] ^= 1
    dst.with_suffix(".safetensors").write_bytes(bytes(weights))
    monkeypatch.setattr(learned_io, "default_dynamics_path", lambda: dst)
    return dst


def test_the_set_of_learned_dynamics_planners_is_the_set_that_loads_the_learned_model(monkeypatch):
    loads: list[int] = []
    real = learned_io.load_default_dynamics

    def counted():
        loads.append(1)
        return real()

    monkeypatch.setattr(learned_io, "load_default_dynamics", counted)
    monkeypatch.setattr(learned_pkg, "load_default_dynamics", counted)
    using = set()
    for name in PLANNERS:
        loads.clear()
        build_planner(name, PlannerContext(seed=0, bounds=(0.0, 6.0, 0.0, 6.0)))
        if loads:
            using.add(name)
    assert using == set(LEARNED_DYNAMICS_PLANNERS)


def test_replacing_the_learned_model_changes_the_keys_of_exactly_the_planners_that_load_it(other_dynamics):
    names = ("tal", "tcbf", "mppi", "tcbf_analytic", "wmvct")
    tb = _testbed()
    specs = {p: EpisodeSpec(p, tb) for p in names}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(learned_io, "default_dynamics_path", lambda: Path("/nonexistent/dynamics_default.json"))
        missing = {p: s.key for p, s in specs.items()}
    shipped_path = Path(learned_io.__file__).parents[2] / "models" / "dynamics_default.json"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(learned_io, "default_dynamics_path", lambda: shipped_path)
        shipped = {p: s.key for p, s in specs.items()}
    changed = {p: s.key for p, s in specs.items()}  # the fixture's model with one bit flipped
    for p in names:
        if p in LEARNED_DYNAMICS_PLANNERS:
            assert len({missing[p], shipped[p], changed[p]}) == 3, p
        else:
            assert missing[p] == shipped[p] == changed[p], p


def test_a_record_made_before_the_dynamics_entered_the_keys_is_found_only_with_the_model_it_was_made_with(
    other_dynamics,
):
    spec = EpisodeSpec("tal", _testbed())
    assert spec.legacy_key is None  # another learned model: no old record stands for this spec
    shipped_path = Path(learned_io.__file__).parents[2] / "models" / "dynamics_default.json"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(learned_io, "default_dynamics_path", lambda: shipped_path)
        if runner._dynamics_weights_sha256() != LEGACY_DYNAMICS_SHA256:
            pytest.skip("the shipped learned model is no longer the one of the old records")
        legacy = spec.legacy_key
        assert legacy is not None and legacy != spec.key
        old = {"key": legacy, "event": "goal"}
        assert find_record({legacy: old}, spec) is old
        # a record that names its dynamics is matched by its key only
        assert find_record({legacy: dict(old, dynamics_weights_sha256=LEGACY_DYNAMICS_SHA256)}, spec) is None
        new = {"key": spec.key, "event": "goal", "dynamics_weights_sha256": LEGACY_DYNAMICS_SHA256}
        assert find_record({legacy: old, spec.key: new}, spec) is new
    assert find_record({legacy: old}, spec) is None  # with the changed model
    # planners without the learned model: the key never changed
    assert EpisodeSpec("mppi", _testbed()).legacy_key is None


def test_committed_records_of_tal_keep_their_keys_as_legacy_keys():
    if runner._dynamics_weights_sha256() != LEGACY_DYNAMICS_SHA256:
        pytest.skip("the shipped learned model is no longer the one of the old records")
    records = [json.loads(line) for line in RECORDS.read_text().splitlines() if line.strip()]
    tal = [r for r in records if r["planner"] == "tal"]
    assert len(tal) >= 4
    for rec in tal:
        difficulty, _, seed = rec["testbed"].rpartition("-")
        spec = EpisodeSpec("tal", _testbed(int(seed), difficulty), float(rec["timeout_s"]), rec["map"])
        assert "dynamics_weights_sha256" not in rec
        assert spec.legacy_key == rec["key"]
        assert spec.key != rec["key"]
        assert spec.dynamics_weights_sha256 == LEGACY_DYNAMICS_SHA256


def test_resume_reuses_an_old_record_and_writes_the_field_in_new_ones(tmp_path):
    if runner._dynamics_weights_sha256() != LEGACY_DYNAMICS_SHA256:
        pytest.skip("the shipped learned model is no longer the one of the old records")
    spec = EpisodeSpec("tal", _testbed())
    old = runner.error_record(spec, RuntimeError("x"))
    old.pop("dynamics_weights_sha256")
    old.update(key=spec.legacy_key, event="goal", success=True)
    path = tmp_path / "episodes.jsonl"
    path.write_text(json.dumps(old) + "\n")
    ran: list[str] = []

    def fake_run(d):
        s = EpisodeSpec.from_dict(d) if isinstance(d, dict) else d
        ran.append(s.planner)
        return dict(runner.error_record(s, RuntimeError("ran")), event="timeout")

    mppi = EpisodeSpec("mppi", _testbed())
    out = runner.run_benchmark([spec, mppi], path, workers=1, progress=False, runner=fake_run)
    assert ran == ["mppi"]  # the old tal record stands for its spec
    assert [r["planner"] for r in out.records] == ["tal", "mppi"]
    assert out.records[0]["key"] == spec.legacy_key
    written = [json.loads(line) for line in path.read_text().splitlines()]
    assert written[-1]["planner"] == "mppi" and written[-1]["dynamics_weights_sha256"] is None
    assert runner.error_record(spec, RuntimeError("y"))["dynamics_weights_sha256"] == LEGACY_DYNAMICS_SHA256
