"""benchmarks/replay_filter_step.py: a recorded episode replays step for step, and the step report is right."""

from __future__ import annotations

import json

import pytest


def test_a_recorded_tcbf_episode_replays_exactly_and_reports_its_steps(tmp_path, capsys, benchmark_script):
    pytest.importorskip("mujoco")
    pytest.importorskip("gymnasium")
    from safefilter.barriers.tcbf.io import default_model_path
    from safefilter.eval.runner import EpisodeSpec, run_episode_spec
    from safefilter.eval.testbeds import TestbedSpec

    if not default_model_path().is_file():
        pytest.skip("no shipped T-CBF model")
    tb = TestbedSpec("medium-5", "medium", 5, {"kind": "generated", "difficulty": "medium", "seed": 5})  # train split
    record = run_episode_spec(EpisodeSpec("tcbf", tb, timeout_s=0.6))
    path = tmp_path / "episodes.jsonl"
    path.write_text(json.dumps(record) + "\n")
    mod = benchmark_script("replay_filter_step")

    out, captured, safety_filter = mod.replay(record, [1, 3])
    n = len(record["trace"]["command"])
    assert n >= 4 and out["trace"]["command"][:n] == record["trace"]["command"]  # deterministic, step for step
    assert sorted(captured) == [1, 3]
    for k, (u_nom, _obs, res) in captured.items():
        assert list(res.u.round(3)) == pytest.approx(record["trace"]["command"][k], abs=1e-3)
        assert list(u_nom.round(3)) == pytest.approx(record["trace"]["nominal"][k], abs=1e-3)

    mod.main(["--records", str(path), "--planner", "tcbf", "--testbed", "medium-5", "--steps", "1,3"])
    text = capsys.readouterr().out
    assert "commands equal to the record's: True" in text
    assert text.count("largest fraction a of u_nom meeting the true condition") == 2
    with pytest.raises(SystemExit, match="no tcbf record on low-9"):
        mod.main(["--records", str(path), "--testbed", "low-9"])
    with pytest.raises(SystemExit, match="before steps"):
        mod.main(["--records", str(path), "--testbed", "medium-5", "--steps", "500"])
