"""``import_bag``: a ROS bag of the robot's own drive → a T-CBF dataset in the simulator's schema.

>>> from safefilter.bags import ImportConfig, import_bag        # doctest: +SKIP
>>> result = import_bag("run.bag", ImportConfig())             # doctest: +SKIP
>>> result.dataset.save("run.npz"); print(result.report.summary())   # doctest: +SKIP

Steps: read the topics (:mod:`safefilter.bags.read`), put them on the control
grid (:mod:`safefilter.bags.sync`), label and cut patches as the simulator's
collection does (:mod:`safefilter.bags.samples`). The :class:`~safefilter.bags.report.ImportReport`
says what was kept and dropped.

Nothing already imported is lost
--------------------------------
A broken message (with ``on_broken="raise"``, the default) or a clock reset stops
the reading at that message; everything before it is still synchronized,
labelled and turned into samples, and the raised
:class:`~safefilter.bags.errors.BagError` carries that result in ``partial``
(``safefilter import-bag`` writes it to ``<out>.partial.npz``). The samples
of the last segment before the error are labelled as if the record ended
there (the censoring of :mod:`safefilter.data.labels` drops what that makes
uncertain).
"""

from __future__ import annotations

import time
import zlib
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from safefilter._version import __version__
from safefilter.bags.config import ReadConfig
from safefilter.bags.report import ImportReport
from safefilter.bags.samples import LOGGED_DRIVE_LABELS, build_samples
from safefilter.bags.sync import SyncedRun, read_run
from safefilter.data.dataset import DIFFICULTY_NAMES, DatasetMetadata, TransitionDataset
from safefilter.data.labels import LabelConfig
from safefilter.errors import ConfigError
from safefilter.terrain.patches import PatchSpec

__all__ = ["ROBOT_LOG_SOURCE", "ROBOT_DIFFICULTY", "ImportConfig", "ImportResult", "import_bag", "default_testbed_id"]

ROBOT_LOG_SOURCE = "robot log"
"""``metadata.creation["source"]`` of an imported dataset (``safefilter train`` groups by it)."""

ROBOT_DIFFICULTY = "robot"
"""Default difficulty name of an imported run (appended to the simulator's difficulty names)."""

_TESTBED_BASE = 1_000_000_000  # imported testbed ids live above every simulator id


def default_testbed_id(path: str | Path) -> int:
    """A stable testbed id for a bag: 10⁹ + crc32(file or folder name) mod 10⁹ (above every simulator id)."""
    return _TESTBED_BASE + zlib.crc32(Path(path).name.encode("utf-8")) % _TESTBED_BASE


@dataclass(frozen=True)
class ImportConfig:
    """What :func:`import_bag` reads and how it labels.

    Attributes
    ----------
    read : ReadConfig
        Topics, clocks, tolerances (:class:`~safefilter.bags.config.ReadConfig`).
    patch : PatchSpec
        Patch geometry (the simulator's default: 100 × 40 at 0.008 m).
    labels : LabelConfig
        Criteria and look-ahead (the simulator collection's default).
    testbed_id : int or None
        Terrain id of every sample (None: :func:`default_testbed_id`). Give bags that drove the
        same terrain the same id, so a split by testbed keeps them together.
    difficulty : str
        Difficulty name of the samples: one of the simulator's
        (:data:`~safefilter.data.dataset.DIFFICULTY_NAMES`), or a new one (default ``"robot"``,
        appended to the names).
    drive_id_offset : int
        Added to the segment index to make the drive ids.
    """

    read: ReadConfig = field(default_factory=ReadConfig)
    patch: PatchSpec = field(default_factory=PatchSpec)
    labels: LabelConfig = field(default_factory=LabelConfig)
    testbed_id: int | None = None
    difficulty: str = ROBOT_DIFFICULTY
    drive_id_offset: int = 0

    def __post_init__(self) -> None:
        for name, cls in (("read", ReadConfig), ("patch", PatchSpec), ("labels", LabelConfig)):
            if not isinstance(getattr(self, name), cls):
                raise ConfigError(f"ImportConfig.{name} must be a {cls.__name__}")
        for name in ("testbed_id", "drive_id_offset"):
            v = getattr(self, name)
            if v is None and name == "testbed_id":
                continue
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ConfigError(f"ImportConfig.{name} must be an integer ≥ 0, got {v!r}")
        if not isinstance(self.difficulty, str) or not self.difficulty:
            raise ConfigError(f"ImportConfig.difficulty must be a name, got {self.difficulty!r}")

    @property
    def difficulty_names(self) -> tuple[str, ...]:
        """The dataset's difficulty names: the simulator's, plus :attr:`difficulty` when it is new."""
        return DIFFICULTY_NAMES if self.difficulty in DIFFICULTY_NAMES else (*DIFFICULTY_NAMES, self.difficulty)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (stored in the dataset's metadata)."""
        return {
            "read": self.read.to_dict(),
            "patch": asdict(self.patch),
            "labels": self.labels.to_dict(),
            "testbed_id": self.testbed_id,
            "difficulty": self.difficulty,
            "drive_id_offset": self.drive_id_offset,
        }


@dataclass
class ImportResult:
    """What :func:`import_bag` returns.

    Attributes
    ----------
    dataset : TransitionDataset
    report : ImportReport
    run : SyncedRun
        The bag on the control grid (poses, commands, maps per instant).
    """

    dataset: TransitionDataset
    report: ImportReport
    run: SyncedRun


def import_bag(
    path: str | Path,
    config: ImportConfig | None = None,
    *,
    progress: bool = False,
    creation: dict[str, Any] | None = None,
) -> ImportResult:
    """Import one ROS 1 or ROS 2 bag (module docstring).

    Parameters
    ----------
    path : str or Path
        A ``.bag`` file (ROS 1) or a bag folder (ROS 2).
    config : ImportConfig, optional
    progress : bool
        A progress bar over the maps.
    creation : dict, optional
        Extra creation info for the metadata (e.g. the command line).

    Returns
    -------
    ImportResult

    Raises
    ------
    BagError
        :class:`~safefilter.bags.errors.MissingTopicError` when the bag lacks a topic, type or
        layer asked for (nothing imported); :class:`~safefilter.bags.errors.BrokenMessageError`
        or :class:`~safefilter.bags.errors.ClockError` at a broken message or a clock reset, with
        everything before it in ``error.partial`` (an :class:`ImportResult`).
    """
    config = ImportConfig() if config is None else config
    if not isinstance(config, ImportConfig):
        raise ConfigError(f"config must be an ImportConfig, got {type(config).__name__}")
    t0 = time.perf_counter()
    path = Path(path)
    contents, run = read_run(path, config.read)
    report = contents.report
    testbed_id = default_testbed_id(path) if config.testbed_id is None else config.testbed_id
    names = config.difficulty_names
    arrays, segments = build_samples(
        contents,
        run,
        patch=config.patch,
        labels=config.labels,
        testbed_id=testbed_id,
        difficulty=names.index(config.difficulty),
        drive_id_offset=config.drive_id_offset,
        progress=progress,
    )
    report.segments = segments
    report.seconds = time.perf_counter() - t0
    stream_info = {name: {"topic": st.topic, "type": st.msgtype} for name, st in contents.streams.items()}
    metadata = DatasetMetadata(
        patch_shape=config.patch.shape,
        patch_resolution=config.patch.resolution,
        control_dt=run.dt,
        difficulty_names=names,
        criteria=config.labels.to_dict(),
        patch_extra={
            "forward_offset": config.patch.forward_offset,
            "z_ref": "robot z (state[2]) of the patch's instant",
            "unknown": "NaN (cells the robot's elevation map marks unknown)",
            "map": f"grid_map {contents.streams['map'].topic}, layer {config.read.layer!r}",
            "patch_next_map": "the map of instant t (the latest at or before t: what the filter sees at t)",
        },
        seeds={"testbed_id": int(testbed_id)},
        creation={
            "library": f"safefilter {__version__}",
            "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "source": ROBOT_LOG_SOURCE,
            "labels": LOGGED_DRIVE_LABELS,
            "bag": {"path": str(path), "name": path.name, "ros": contents.ros, "streams": stream_info},
            "import_config": config.to_dict(),
            "report": {k: v for k, v in report.to_dict().items() if k != "topics"},
            **(creation or {}),
        },
    )
    dataset = TransitionDataset(**arrays, metadata=metadata)
    result = ImportResult(dataset=dataset, report=report, run=run)
    if contents.error is not None:
        contents.error.partial = result
        raise contents.error
    return result
