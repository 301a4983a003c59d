"""Simulator drives written as ROS 1 and ROS 2 bags import to the dataset the simulator's collection writes."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rosbags")

from bag_logs import synthetic_log

from safefilter.bags import BagTopics, ImportConfig, MissingTopicError, ReadConfig, import_bag, write_bag
from safefilter.bags.streams import POSE_STAMPED, TWIST_STAMPED
from safefilter.data.dataset import REASON_FLAGS, TransitionDataset

EXACT = ("label_unsafe", "next_unsafe", "unsafe_reason", "step", "testbed_id", "difficulty")
CLOSE = ("u_t", "u_next", "state_t", "state_next")

VARIANTS = {
    # ROS 1: Odometry + Twist, maps written unwrapped
    "ros1": dict(ros="ros1", topics=BagTopics(), map_start=(0, 0), embed_definitions=True),
    # ROS 2: PoseStamped + TwistStamped, a wrapped circular buffer, and no grid_map definition in the bag
    # (as recorded before Iron: the shipped .msg files must serve)
    "ros2": dict(
        ros="ros2",
        topics=BagTopics(pose_type=POSE_STAMPED, cmd_type=TWIST_STAMPED),
        map_start=(57, 13),
        embed_definitions=False,
    ),
}


def _same(arrays: dict, ds: TransitionDataset) -> None:
    for name in EXACT:
        np.testing.assert_array_equal(getattr(ds, name), arrays[name], err_msg=name)
    for name in CLOSE:
        np.testing.assert_allclose(getattr(ds, name), arrays[name], rtol=0, atol=1e-9, err_msg=name)
    for name in ("patch_t", "patch_next"):
        a, b = arrays[name], getattr(ds, name)
        np.testing.assert_array_equal(np.isnan(b), np.isnan(a), err_msg=name)
        # the local map's 0.008 m cells hold the same float32 heights: patches agree far within a cell's height
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-6, err_msg=name)


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_imported_drive_equals_the_simulators_dataset(sim_drives, tmp_path, variant):
    kw = VARIANTS[variant]
    n_unsafe = 0
    for spec, arrays, stats, log in sim_drives:
        bag = tmp_path / (f"drive{spec.index}.bag" if kw["ros"] == "ros1" else f"drive{spec.index}")
        write_bag(bag, log, **kw)
        config = ImportConfig(testbed_id=spec.testbed_id, difficulty=spec.difficulty)
        res = import_bag(bag, config)
        ds = res.dataset
        assert len(ds) == stats.samples > 0
        _same(arrays, ds)
        n_unsafe += ds.n_unsafe
        r = res.report
        assert r.ros == kw["ros"] and r.attitude == "imu" and not r.gaps and r.error is None
        assert [t.kept for t in r.topics] == [t.messages for t in r.topics]
        assert r.instants == stats.steps + 1 and len(r.segments) == 1 and r.samples == len(ds)
        assert ds.metadata.creation["source"] == "robot log"
        assert ds.metadata.criteria == config.labels.to_dict()
        assert ds.metadata.control_dt == pytest.approx(0.1)
    assert n_unsafe > 0  # the second drive rolls: the unsafe labels agree too, not only the safe ones


def test_attitude_from_the_pose_gives_the_same_labels_without_an_imu(sim_drives, tmp_path):
    spec, arrays, _, log = sim_drives[1]
    log.imu = None
    write_bag(tmp_path / "no_imu.bag", log)
    res = import_bag(tmp_path / "no_imu.bag", ImportConfig(testbed_id=spec.testbed_id, difficulty=spec.difficulty))
    assert res.report.attitude == "pose" and any("roll and pitch come from the pose" in n for n in res.report.notes)
    _same(arrays, res.dataset)
    with pytest.raises(MissingTopicError, match="sensor_msgs/msg/Imu"):
        import_bag(tmp_path / "no_imu.bag", ImportConfig(read=ReadConfig(attitude="imu")))


def test_the_sample_of_a_synthetic_roll_matches_the_labelling_criteria(tmp_path):
    roll = {k: 0.6 for k in range(25, 29)}  # |roll| ≥ 0.52 rad at instants 25 … 28
    write_bag(tmp_path / "roll.bag", synthetic_log(40, roll=roll))
    ds = import_bag(tmp_path / "roll.bag").dataset
    assert ds.metadata.difficulty_names[-1] == "robot" and set(ds.difficulty.tolist()) == {
        len(ds.metadata.difficulty_names) - 1
    }
    unsafe_steps = ds.step[ds.label_unsafe]
    # 0.03 m per step: the 0.8 s look-ahead (8 steps) binds, so instants 17 … 28 are unsafe
    assert unsafe_steps.min() == 17 and unsafe_steps.max() == 28
    assert set(ds.unsafe_reason[ds.label_unsafe].tolist()) == {REASON_FLAGS["roll"]}
    assert not ds.label_unsafe[ds.step < 17].any()


def test_a_pose_gap_splits_the_run_into_two_drives_and_is_reported(tmp_path):
    log = synthetic_log(60)
    keep = np.r_[0:20, 26:60]  # poses 20 … 25 lost: 0.7 s without a pose
    log.pose_times, log.poses = log.pose_times[keep], log.poses[keep]
    write_bag(tmp_path / "gap.bag", log)
    res = import_bag(tmp_path / "gap.bag")
    r = res.report
    assert [(g.reason, g.instants) for g in r.gaps] == [("pose", 6)]
    assert r.gaps[0].start_s == pytest.approx(2.0) and r.gaps[0].end_s == pytest.approx(2.5)
    assert [s.instants for s in r.segments] == [20, 34]
    assert set(np.unique(res.dataset.drive_id).tolist()) <= {0, 1}
    # no sample spans the gap: t and t+1 are 0.1 s apart in every sample
    dt = np.hypot(*(res.dataset.state_next[:, :2] - res.dataset.state_t[:, :2]).T)
    np.testing.assert_allclose(dt, 0.03, atol=1e-9)


def test_interpolated_poses_at_a_faster_odometry(tmp_path):
    """Odometry at 50 Hz, offset from the control grid: the instants get interpolated poses."""
    log = synthetic_log(40)
    t = np.arange(0.0, 3.9, 0.02) + 0.007
    s = np.zeros((t.size, 6))
    s[:, 0] = 0.2 + 0.3 * t * np.cos(0.4)
    s[:, 1] = -0.1 + 0.3 * t * np.sin(0.4)
    s[:, 5] = 0.4
    log.pose_times, log.poses, log.imu = t, s, None
    write_bag(tmp_path / "fast.bag", log)
    run = import_bag(tmp_path / "fast.bag").run
    ok = run.valid
    assert ok.sum() >= 35
    np.testing.assert_allclose(run.states[ok, 0], 0.2 + 0.3 * (run.times_ns[ok] / 1e9) * np.cos(0.4), atol=1e-9)


def test_a_time_window_and_a_z_offset(tmp_path):
    log = synthetic_log(40)
    write_bag(tmp_path / "w.bag", log)
    full = import_bag(tmp_path / "w.bag").run
    res = import_bag(tmp_path / "w.bag", ImportConfig(read=ReadConfig(start_s=1.0, end_s=2.55, z_offset=0.06)))
    run = res.run
    np.testing.assert_allclose(run.time_s, np.arange(10, 26) / 10.0, atol=1e-9)  # 1.0 … 2.5 s
    np.testing.assert_allclose(run.states[:, 2], full.states[10:26, 2] + 0.06, atol=1e-12)
    # patches are relative to the shifted z: the same terrain 6 cm lower
    base = import_bag(tmp_path / "w.bag", ImportConfig(read=ReadConfig(start_s=1.0, end_s=2.55))).dataset
    np.testing.assert_allclose(res.dataset.patch_t, base.patch_t - 0.06, atol=1e-6)


def test_maps_read_again_when_they_do_not_fit_in_memory_give_the_same_dataset(tmp_path):
    write_bag(tmp_path / "m.bag", synthetic_log(30, roll={20: 0.6}))
    kept = import_bag(tmp_path / "m.bag").dataset
    reread = import_bag(tmp_path / "m.bag", ImportConfig(read=ReadConfig(map_cache_mb=0.01))).dataset  # < one map
    for name, a in kept.arrays().items():
        np.testing.assert_array_equal(getattr(reread, name), a, err_msg=name)
