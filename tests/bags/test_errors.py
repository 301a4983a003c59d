"""A bag that lacks a topic, holds a broken message or resets its clock: the library's error, and nothing lost.

"Nothing already imported is lost" means: the error carries in ``partial`` the import of
everything before the bad message — the same samples, bit for bit, that the import of the
whole bag has at those instants — and ``safefilter import-bag`` writes it to ``<out>.partial.npz``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("rosbags")

from bag_logs import synthetic_log

from safefilter.bags import (
    BagError,
    BrokenMessageError,
    ClockError,
    ImportConfig,
    MissingTopicError,
    ReadConfig,
    import_bag,
    write_bag,
)
from safefilter.cli import main
from safefilter.data.dataset import FIELDS, TransitionDataset
from safefilter.errors import FileFormatError, SafeFilterError

BREAK_AT = 30  # the message that breaks (at t = 3.0 s)
TESTBED = 7  # every import here: the same terrain id (the default derives it from the bag's name)
CONFIG = ImportConfig(testbed_id=TESTBED)


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """A 60-instant synthetic drive (a roll event in the middle) and its full import."""
    log = synthetic_log(60, roll={k: 0.6 for k in range(20, 23)})
    path = tmp_path_factory.mktemp("good") / "good.bag"
    write_bag(path, log)
    return log, import_bag(path, CONFIG)


def _prefix_matches(partial: TransitionDataset, full: TransitionDataset) -> None:
    """Every sample of the partial import is the full import's sample of the same instant."""
    assert len(partial) > 0
    at = {int(s): i for i, s in enumerate(full.step.tolist())}
    idx = np.array([at[int(s)] for s in partial.step.tolist()])
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(partial, name), getattr(full, name)[idx], err_msg=name)


def test_missing_topic_type_and_layer_name_what_is_missing(good, tmp_path):
    log, _ = good
    write_bag(tmp_path / "b.bag", log)
    with pytest.raises(MissingTopicError, match=r"no topic '/elevation'.*grid_map_msgs/msg/GridMap.*its topics") as e:
        import_bag(tmp_path / "b.bag", ImportConfig(read=ReadConfig(map_topic="/elevation")))
    assert e.value.topic == "/elevation" and e.value.msgtype == "grid_map_msgs/msg/GridMap" and e.value.partial is None
    with pytest.raises(MissingTopicError, match=r"topic '/odom' is nav_msgs/msg/Odometry; the velocity command"):
        import_bag(tmp_path / "b.bag", ImportConfig(read=ReadConfig(cmd_topic="/odom")))
    with pytest.raises(MissingTopicError, match=r"no layer 'traversability'"):
        import_bag(tmp_path / "b.bag", ImportConfig(read=ReadConfig(layer="traversability")))
    write_bag(tmp_path / "nomap.bag", replace(log, maps=[], map_times=[]))  # a bag without any map topic
    with pytest.raises(MissingTopicError, match=r"no grid_map_msgs/msg/GridMap topic for the elevation map"):
        import_bag(tmp_path / "nomap.bag")
    assert issubclass(MissingTopicError, FileFormatError) and issubclass(BagError, SafeFilterError)


@pytest.mark.parametrize("ros", ["ros1", "ros2"])
def test_a_truncated_message_stops_the_import_there_and_keeps_what_came_before(good, tmp_path, ros):
    log, full = good
    path = tmp_path / ("broken.bag" if ros == "ros1" else "broken")

    def tamper(stream, i, raw):
        return raw[: len(raw) // 2] if (stream, i) == ("pose", BREAK_AT) else raw

    write_bag(path, log, ros=ros, tamper=tamper)
    with pytest.raises(BrokenMessageError, match=rf"topic '/odom' \(nav_msgs/msg/Odometry\) message {BREAK_AT}") as e:
        import_bag(path, CONFIG)
    assert e.value.topic == "/odom" and e.value.msgtype == "nav_msgs/msg/Odometry"
    part = e.value.partial
    assert part.report.error is not None and part.run.time_s[-1] == pytest.approx(2.9)
    _prefix_matches(part.dataset, full.dataset)
    # every sample the 30 instants before the break decide: t ≤ 21 (instants 22 … 29 wait on a look-ahead of 8)
    assert part.dataset.step.max() == 21 and len(part.dataset) == 22
    assert part.dataset.n_unsafe > 0  # the roll at 2.0 s is in the part
    # skipping instead: one message dropped, the import goes on past it (interpolated over the hole)
    res = import_bag(path, ImportConfig(read=ReadConfig(on_broken="skip"), testbed_id=TESTBED))
    pose = next(t for t in res.report.topics if t.stream == "pose")
    assert (pose.broken, pose.kept, pose.messages) == (1, 59, 60)
    assert len(res.dataset) == len(full.dataset)


def test_a_clock_reset_is_an_error_and_a_small_reordering_is_dropped(good, tmp_path):
    log, full = good

    def reset(stream, i, t):
        return (
            t - 2.0 if stream == "pose" and i >= BREAK_AT else t
        )  # the header clock goes back 2 s at 3.0 s: 1.9 s before the last stamp

    write_bag(tmp_path / "reset.bag", log, restamp=reset)
    with pytest.raises(ClockError, match=r"topic '/odom'.*jumps back 1\.900 s") as e:
        import_bag(tmp_path / "reset.bag", CONFIG)
    _prefix_matches(e.value.partial.dataset, full.dataset)

    def swap(stream, i, t):
        return t - 0.15 if (stream, i) == ("pose", 40) else t  # stamped before its predecessor

    write_bag(tmp_path / "swap.bag", log, restamp=swap)
    res = import_bag(tmp_path / "swap.bag", CONFIG)
    pose = next(t for t in res.report.topics if t.stream == "pose")
    assert pose.out_of_order == 1 and pose.kept == 59 and "1 out of order" in res.report.summary()
    assert res.report.error is None and not res.report.gaps  # 39 → 41 is 0.2 s: interpolated over


def test_import_bag_command_writes_the_part_before_an_error(good, tmp_path, capsys):
    log, full = good
    write_bag(tmp_path / "bad.bag", log, tamper=lambda s, i, raw: raw[:7] if (s, i) == ("map", BREAK_AT) else raw)
    out = tmp_path / "out" / "run.npz"
    cli = ["--testbed-id", str(TESTBED), "--no-progress"]
    assert main(["import-bag", str(tmp_path / "bad.bag"), "--out", str(out), *cli]) == 1
    assert not out.exists()
    part = TransitionDataset.load(tmp_path / "out" / "run.partial.npz")
    _prefix_matches(part, full.dataset)
    assert (tmp_path / "out" / "run.partial.report.json").is_file()
    err = capsys.readouterr().err
    assert "grid_map_msgs/msg/GridMap" in err and "run.partial.npz" in err
    write_bag(tmp_path / "ok.bag", log)
    assert main(["import-bag", str(tmp_path / "ok.bag"), "--out", str(out), *cli]) == 0
    ds = TransitionDataset.load(out)
    assert len(ds) == len(full.dataset) and ds.metadata.creation["report"]["samples"] == len(ds)
    assert main(["import-bag", str(tmp_path / "ok.bag"), "--out", str(out), "--pose-topic", "/pose"]) == 1
    assert "no topic '/pose'" in capsys.readouterr().err
