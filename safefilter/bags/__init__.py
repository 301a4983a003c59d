"""The robot's own logs: import ROS bags into T-CBF datasets, and replay the filter over a recorded run.

Read with the pure-Python :mod:`rosbags` package (the ``bags`` extra; no ROS
install): ROS 1 ``.bag`` files and ROS 2 bag folders (sqlite3 or mcap).

* :func:`import_bag` / :class:`ImportConfig` / :class:`ImportResult` — a bag →
  the dataset schema the simulator writes (:mod:`safefilter.bags.importer`);
* :func:`replay_bag` / :class:`ReplayConfig` / :class:`ReplayResult` — a safety
  filter run over the recorded commands and maps (:mod:`safefilter.bags.replay`);
* :class:`ReadConfig` — topics, clocks and tolerances (:mod:`safefilter.bags.config`);
* :class:`ImportReport` — what was kept, dropped and why (:mod:`safefilter.bags.report`);
* :class:`BagError` and its subclasses — the errors, naming topic and type (:mod:`safefilter.bags.errors`);
* :func:`write_bag` / :class:`RunLog` / :class:`BagTopics` — write a log as a bag
  (:mod:`safefilter.bags.write`); :mod:`safefilter.bags.sim` logs simulator drives and episodes.

One job per module: :mod:`~safefilter.bags.msgtypes` (message types, the shipped
``.msg`` files), :mod:`~safefilter.bags.streams` (stream kinds and decoders),
:mod:`~safefilter.bags.gridmap` (grid_map layout ↔ HeightMap),
:mod:`~safefilter.bags.read` (first pass), :mod:`~safefilter.bags.sync` (the
control grid), :mod:`~safefilter.bags.samples` (labels and patches),
:mod:`~safefilter.bags.mosaic` and :mod:`~safefilter.bags.plot` (the replay figure).
Importing this package does not import :mod:`rosbags`; nothing global changes.
"""

from safefilter.bags.config import ReadConfig
from safefilter.bags.errors import BagError, BrokenMessageError, ClockError, MissingTopicError
from safefilter.bags.importer import ImportConfig, ImportResult, import_bag
from safefilter.bags.replay import ReplayConfig, ReplayResult, replay_bag
from safefilter.bags.report import Gap, ImportReport, Segment, TopicReport
from safefilter.bags.write import BagTopics, RunLog, write_bag

__all__ = [
    "ReadConfig",
    "ImportConfig",
    "ImportResult",
    "import_bag",
    "ReplayConfig",
    "ReplayResult",
    "replay_bag",
    "ImportReport",
    "TopicReport",
    "Gap",
    "Segment",
    "BagError",
    "MissingTopicError",
    "BrokenMessageError",
    "ClockError",
    "BagTopics",
    "RunLog",
    "write_bag",
]
