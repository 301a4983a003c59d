"""Drive data: scripted drives in the MuJoCo world, their labels, and the transition dataset file.

* :mod:`~safefilter.data.dataset` — the schema (:class:`TransitionDataset`), its ``.npz`` file,
  :func:`split_by_testbed`, :func:`balance`, :func:`concat`;
* :mod:`~safefilter.data.labels` — safe / unsafe labels by the paper's criteria with a look-ahead;
* :mod:`~safefilter.data.drivers` — the scripted tele-operators (random and hazard-aimed);
* :mod:`~safefilter.data.collect` — drives → dataset, seeded and parallel (needs the ``sim`` extra to run).
"""

from safefilter.data.collect import CollectConfig, CollectResult, DriveSpec, DriveStats, collect, plan_drives
from safefilter.data.dataset import (
    DIFFICULTY_NAMES,
    FIELDS,
    FORMAT,
    REASON_FLAGS,
    SCHEMA_VERSION,
    DatasetMetadata,
    FieldSpec,
    TransitionDataset,
    balance,
    concat,
    split_by_testbed,
)
from safefilter.data.drivers import DRIVERS, DriverConfig
from safefilter.data.labels import LABEL_CRITERIA, DriveLabels, LabelConfig, label_drive

__all__ = [
    "SCHEMA_VERSION",
    "FORMAT",
    "FIELDS",
    "REASON_FLAGS",
    "DIFFICULTY_NAMES",
    "FieldSpec",
    "DatasetMetadata",
    "TransitionDataset",
    "split_by_testbed",
    "balance",
    "concat",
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
