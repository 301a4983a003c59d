"""Drive data: scripted drives in the MuJoCo world, their labels, and the transition dataset file.

* :mod:`~safefilter.data.dataset` — the schema (:class:`TransitionDataset`), its ``.npz`` file,
  :func:`split_by_testbed`, :func:`balance`, :func:`concat`;
* :mod:`~safefilter.data.labels` — safe / unsafe labels by the paper's criteria with a look-ahead;
* :mod:`~safefilter.data.drivers` — the scripted tele-operators (random and hazard-aimed);
* :mod:`~safefilter.data.collect` — drives → dataset, seeded and parallel (needs the ``sim`` extra to run).
"""

from safefilter.data import dataset
from safefilter.data.collect import CollectConfig, CollectResult, DriveSpec, DriveStats, collect, plan_drives
from safefilter.data.dataset import *  # noqa: F403
from safefilter.data.drivers import DRIVERS, DriverConfig
from safefilter.data.labels import LABEL_CRITERIA, DriveLabels, LabelConfig, label_drive

__all__ = [
    *dataset.__all__,
    "LABEL_CRITERIA",
    "LabelConfig",
    "DriveLabels",
    "label_drive",
    "DRIVERS",
    "DriverConfig",
    "CollectConfig",
    "CollectResult",
    "DriveSpec",
    "DriveStats",
    "collect",
    "plan_drives",
]
