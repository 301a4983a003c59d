"""The errors a bag import or replay raises: one base class, one subclass per cause.

Every one is a :class:`~safefilter.errors.FileFormatError` (so a caller's
``except SafeFilterError`` catches it), names the topic and message type it is
about, and — where the bag was read part of the way — carries what was
imported before the problem in :attr:`BagError.partial` ("nothing already
imported is lost": the importer stops at the first broken message or clock
jump and hands back everything before it).
"""

from __future__ import annotations

from typing import Any

from safefilter.errors import FileFormatError

__all__ = ["BagError", "MissingTopicError", "BrokenMessageError", "ClockError"]


class BagError(FileFormatError):
    """A bag lacks what was asked for, or holds something that cannot be read.

    Attributes
    ----------
    topic : str or None
        The topic the error is about.
    msgtype : str or None
        Its message type (e.g. ``"grid_map_msgs/msg/GridMap"``).
    partial : object or None
        What was imported before the error (an :class:`~safefilter.bags.importer.ImportResult`,
        or a :class:`~safefilter.bags.replay.ReplayResult` in a replay); None when the error
        came before anything was read.
    """

    def __init__(self, message: str, *, topic: str | None = None, msgtype: str | None = None) -> None:
        super().__init__(message)
        self.topic = topic
        self.msgtype = msgtype
        self.partial: Any = None


class MissingTopicError(BagError):
    """A topic (or a message type, or a map layer) asked for is not in the bag."""


class BrokenMessageError(BagError):
    """A message does not deserialize (truncated or corrupted bytes) or holds impossible values."""


class ClockError(BagError):
    """A topic's stamps jump backwards by more than the allowed reordering (a clock reset)."""
