"""Labels (exact, on synthetic state sequences) and drive collection (deterministic, worker-independent)."""

from __future__ import annotations

import numpy as np
import pytest

from safefilter.criteria import DEFAULT_CRITERIA
from safefilter.data.collect import CollectConfig, collect, plan_drives
from safefilter.data.dataset import FIELDS, REASON_FLAGS, TransitionDataset
from safefilter.data.labels import LABEL_CRITERIA, LabelConfig, criteria_reasons, label_drive
from safefilter.errors import ConfigError, InputError
from safefilter.sim.events import first_event

DT = 0.1
ROLL, PITCH, TILT, STUCK = (REASON_FLAGS[k] for k in ("roll", "pitch", "tilt", "immobilized"))


def straight(T: int, speed: float, *, v_cmd: float | None = None):
    """A drive along +x at ``speed`` [m/s] with command v = ``v_cmd`` (default the speed)."""
    t = np.arange(T) * DT
    s = np.zeros((T, 6))
    s[:, 0] = speed * t
    u = np.zeros((T, 2))
    u[:, 0] = speed if v_cmd is None else v_cmd
    return t, s, u


# ------------------------------------------------------------------ labels
def test_label_thresholds_are_below_the_physical_ones():
    for name in ("roll_thresh", "pitch_thresh", "tilt_thresh"):
        assert getattr(LABEL_CRITERIA, name) < getattr(DEFAULT_CRITERIA, name)
    assert LABEL_CRITERIA.stuck_window <= DEFAULT_CRITERIA.stuck_window
    assert LabelConfig.from_dict(LabelConfig().to_dict()) == LabelConfig()


def test_flat_drive_is_safe_and_only_its_tail_is_censored():
    t, s, u = straight(30, 0.5)  # 0.05 m per step: 8 steps = 0.4 m = 0.8 s, both bounds at once
    lab = label_drive(t, s, u, LabelConfig(lookahead_s=0.8, lookahead_m=0.4))
    assert not lab.unsafe.any() and not lab.reason.any() and lab.first_event is None
    # instant k is certain once its window [k, k + 8] lies inside the record and does not reach
    # the last instant, where a stall could have begun unseen (k + 8 ≤ 28)
    np.testing.assert_array_equal(lab.certain, np.arange(30) <= 20)


def test_roll_event_marks_the_time_lookahead_before_it():
    t, s, u = straight(40, 0.2)  # slow: the 0.8 s bound (8 steps, 0.16 m) binds, not the 0.4 m one
    s[25:27, 3] = -0.55  # |roll| ≥ 0.52 at instants 25 and 26
    lab = label_drive(t, s, u, LabelConfig(lookahead_s=0.8, lookahead_m=0.4))
    expected = (np.arange(40) >= 17) & (np.arange(40) <= 26)
    np.testing.assert_array_equal(lab.unsafe, expected)
    assert set(lab.reason[lab.unsafe].tolist()) == {ROLL}
    assert lab.first_event == 25 and lab.met[25] == ROLL and lab.met[27] == 0
    assert lab.certain[expected].all()


def test_distance_bound_shortens_the_lookahead_at_speed():
    t, s, u = straight(40, 2.0)  # 0.2 m per step: 0.4 m is 2 steps
    s[25, 4] = 0.65  # pitch ≥ 0.60 (nose down)
    lab = label_drive(t, s, u, LabelConfig(lookahead_s=0.8, lookahead_m=0.4))
    np.testing.assert_array_equal(np.flatnonzero(lab.unsafe), [23, 24, 25])
    assert (lab.reason[23:26] == PITCH).all()
    no_bound = label_drive(t, s, u, LabelConfig(lookahead_s=0.8, lookahead_m=None))
    np.testing.assert_array_equal(np.flatnonzero(no_bound.unsafe), np.arange(17, 26))


def test_tilt_catches_combined_roll_and_pitch_only():
    t, s, u = straight(20, 0.2)
    s[10, 3:5] = (0.48, -0.48)  # each below its own threshold; tilt = acos(cos² 0.48) = 0.665 ≥ 0.65
    s[14, 3:5] = (0.45, 0.45)  # tilt 0.626 < 0.65: nothing
    met, _ = criteria_reasons(t, s, u)
    assert met[10] == TILT and met[14] == 0 and np.count_nonzero(met) == 1


def test_immobilized_marks_the_whole_stuck_window_and_matches_the_event_detector():
    t, s, u = straight(60, 0.3)  # 0.03 m per step
    s[20:, 0] = s[20, 0]  # stops at instant 20 while still commanding 0.3 m/s
    met, open_stuck = criteria_reasons(t, s, u)
    # instant 19 is 0.03 m (< 0.05 m) from where it stopped: the detector finds the robot stuck
    # at 19 + 15 (the 1.5 s window), and it counts as stuck from 19 on
    np.testing.assert_array_equal(met != 0, np.arange(60) >= 19)
    assert set(met[19:].tolist()) == {STUCK} and open_stuck[-1]  # (the last runs are open but already stuck)
    ev = first_event(t, s, u, LABEL_CRITERIA)
    assert ev is not None and ev.event == "immobilized" and ev.index == 34
    lab = label_drive(t, s, u, LabelConfig(lookahead_s=0.8, lookahead_m=0.4))
    np.testing.assert_array_equal(lab.unsafe, np.arange(60) >= 11)
    assert lab.certain.all()


def test_waiting_with_zero_command_is_not_immobilized():
    t, s, u = straight(60, 0.3)
    s[20:, 0] = s[20, 0]
    u[20:, 0] = 0.0  # the operator stopped: not stuck
    lab = label_drive(t, s, u)
    assert not lab.unsafe.any()


def test_stall_cut_off_by_the_end_of_the_record_is_uncertain():
    t, s, u = straight(30, 0.3)
    s[20:, 0] = s[20, 0]  # stalled for 0.9 s when the record ends: a stuck window might have followed
    lab = label_drive(t, s, u, LabelConfig(lookahead_s=0.8, lookahead_m=0.4))
    assert not lab.unsafe.any()
    # the open run starts at 19 (0.03 m from 20); windows [k, k + 8] that reach it are uncertain
    np.testing.assert_array_equal(lab.certain, np.arange(30) <= 10)


def test_label_input_errors():
    t, s, u = straight(10, 0.3)
    with pytest.raises(InputError, match="states"):
        label_drive(t, s[:, :4], u)
    with pytest.raises(InputError, match="increase"):
        label_drive(t[::-1], s, u)
    with pytest.raises(ConfigError, match="lookahead_s"):
        LabelConfig(lookahead_s=-1.0)


# ------------------------------------------------------------------ collection
TINY = CollectConfig(max_steps=20, testbeds_per_difficulty=2, difficulties=("high",), hazard_share=1.0)


def _equal(a: TransitionDataset, b: TransitionDataset) -> bool:
    return all(
        np.array_equal(getattr(a, n), getattr(b, n), equal_nan=getattr(a, n).dtype.kind == "f") for n in FIELDS
    )


def test_collection_is_deterministic_and_independent_of_the_worker_count():
    one = collect(2, seed=3, config=TINY, workers=1, progress=False)
    again = collect(2, seed=3, config=TINY, workers=1, progress=False)
    two = collect(2, seed=3, config=TINY, workers=2, progress=False)
    other = collect(2, seed=4, config=TINY, workers=1, progress=False)
    assert len(one.dataset) > 10
    assert _equal(one.dataset, again.dataset) and _equal(one.dataset, two.dataset)
    assert not (len(other.dataset) == len(one.dataset) and _equal(one.dataset, other.dataset))
    assert [d.index for d in two.drives] == [0, 1]


def test_collected_samples_follow_the_schema(tmp_path):
    res = collect(2, seed=3, config=TINY, workers=1, progress=False)
    ds = TransitionDataset.load(res.dataset.save(tmp_path / "tiny.npz"))
    assert ds.metadata.criteria == TINY.labels.to_dict() and ds.metadata.control_dt == pytest.approx(0.1)
    assert ds.metadata.seeds["seed"] == 3
    for d in np.unique(ds.drive_id):
        idx = np.flatnonzero(ds.drive_id == d)
        steps = ds.step[idx]
        assert steps[0] == 0 and np.all(np.diff(steps) >= 1)
        np.testing.assert_array_equal(ds.u_t[idx[0]], [0.0, 0.0])  # the robot starts at rest
        consecutive = np.flatnonzero(np.diff(steps) == 1)
        a, b = idx[consecutive], idx[consecutive + 1]
        np.testing.assert_array_equal(ds.state_next[a], ds.state_t[b])  # t+1 of one sample is t of the next
        np.testing.assert_array_equal(ds.u_next[a], ds.u_t[b])
        np.testing.assert_array_equal(ds.next_unsafe[a], ds.label_unsafe[b])
    # heights relative to the robot: the ground under its centre sits about a wheel radius below z
    centre = ds.patch_t[:, 14:17, 18:22].reshape(len(ds), -1)
    known = ~np.isnan(centre).all(axis=1)
    assert np.median(np.nanmedian(centre[known], axis=1)) == pytest.approx(-0.06, abs=0.03)
    assert np.isnan(ds.patch_t).any()  # unseen cells stay NaN
    assert set(np.unique(ds.testbed_id).tolist()) <= {s.testbed_id for s in plan_drives(2, seed=3, config=TINY)}


def test_hazard_drives_produce_unsafe_events():
    res = collect(4, seed=0, config=CollectConfig(max_steps=40, difficulties=("high",), hazard_share=1.0),
                  progress=False)
    assert res.dataset.n_unsafe > 0
    assert any(d.event_reason for d in res.drives)
    assert (res.dataset.unsafe_reason[res.dataset.label_unsafe] != 0).all()


def test_collect_config_errors():
    with pytest.raises(ConfigError, match="difficulty"):
        CollectConfig(difficulties=("extreme",))
    with pytest.raises(ConfigError, match="safe_keep"):
        CollectConfig(safe_keep=1.5)
    with pytest.raises(ConfigError, match="workers"):
        collect(1, seed=0, config=TINY, workers=0, progress=False)
