"""Message types: the standard ROS stores plus the ``.msg`` definitions shipped in this package.

grid_map is not a standard ROS type, so :mod:`rosbags` does not know it. This
package ships its ``.msg`` text, for ROS 1 and ROS 2, under
``safefilter/bags/msg/<ros1|ros2>/<package>/msg/<Name>.msg`` (the layouts
differ: ROS 2's ``GridMap`` has the ``header`` at the top level and its
``GridMapInfo`` has none; ROS 1 keeps the header inside ``GridMapInfo``).

:func:`typestore_for` builds a **new, local** :class:`rosbags.typesys.store.Typestore`
for one bag — nothing global is changed, and nothing happens at import time:

1. the definitions the bag carries itself (every ROS 1 bag does; ROS 2 bags
   from Iron on do) — they describe the bytes exactly as they were written;
2. for any type still missing: the shipped definitions of the bag's ROS version;
3. then the standard store (ROS 1 Noetic or ROS 2 Humble; the message types
   used here are the same in every distribution).

``rosbags`` is the optional ``bags`` extra; :func:`require_rosbags` says how to install it.
"""

from __future__ import annotations

from collections.abc import Iterable
from functools import lru_cache
from pathlib import Path
from typing import Any

from safefilter.errors import ConfigError

__all__ = ["MSG_DIR", "ROS_VERSIONS", "require_rosbags", "shipped_definitions", "base_typestore", "typestore_for"]

MSG_DIR = Path(__file__).resolve().parent / "msg"
"""Folder of the shipped ``.msg`` files (``<ros1|ros2>/<package>/msg/<Name>.msg``)."""

ROS_VERSIONS: dict[str, str] = {"ros1": "ROS1_NOETIC", "ros2": "ROS2_HUMBLE"}
"""ROS version → the :class:`rosbags.typesys.Stores` member its standard types come from."""


def require_rosbags() -> Any:
    """The :mod:`rosbags` package, or a :class:`~safefilter.errors.ConfigError` saying how to install it."""
    try:
        import rosbags
    except ImportError as exc:  # pragma: no cover - the bags extra is part of the test extra
        raise ConfigError(
            "reading and writing ROS bags needs the pure-Python 'rosbags' package: pip install 'safefilter[bags]'"
        ) from exc
    return rosbags


def _check_ros(ros: str) -> str:
    if ros not in ROS_VERSIONS:
        raise ConfigError(f"unknown ROS version {ros!r}; choose one of {sorted(ROS_VERSIONS)}")
    return ros


@lru_cache(maxsize=4)
def shipped_definitions(ros: str) -> dict[str, str]:
    """``{type name: .msg text}`` of the definitions shipped for ``ros`` ("ros1" or "ros2").

    Type names are rosbags' (``"grid_map_msgs/msg/GridMap"`` for ROS 1 and 2 alike).
    """
    root = MSG_DIR / _check_ros(ros)
    out = {}
    for path in sorted(root.glob("*/msg/*.msg")):
        package = path.parent.parent.name
        out[f"{package}/msg/{path.stem}"] = path.read_text(encoding="utf-8")
    return out


def _parse(text: str, name: str, fmt: str = "msg") -> dict[str, Any]:
    from rosbags.typesys import get_types_from_idl, get_types_from_msg

    if fmt == "idl":
        sep = "=" * 80 + "\n"
        if text.startswith(f"{sep}IDL: "):
            out: dict[str, Any] = {}
            for part in text.split(sep)[1:]:
                out.update(get_types_from_idl(part.split("\n", 1)[1]))
            return out
        return dict(get_types_from_idl(text))
    return dict(get_types_from_msg(text, name))


def base_typestore(ros: str) -> Any:
    """A new typestore: the standard types of ``ros`` plus every shipped definition."""
    require_rosbags()
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(getattr(Stores, ROS_VERSIONS[_check_ros(ros)]))
    types: dict[str, Any] = {}
    for name, text in shipped_definitions(ros).items():
        types.update(_parse(text, name))
    store.register(types)
    return store


def typestore_for(ros: str, connections: Iterable[Any]) -> Any:
    """A new typestore for one bag: its own definitions first, then the shipped ones, then the standard ones.

    Parameters
    ----------
    ros : {"ros1", "ros2"}
    connections : iterable of rosbags ``Connection``
        The bag's connections (their ``msgdef`` is used where it holds a definition).

    Raises
    ------
    BrokenMessageError
        A definition the bag carries does not parse.
    """
    require_rosbags()
    from rosbags.interfaces import MessageDefinitionFormat
    from rosbags.typesys import Stores, TypesysError, get_typestore

    from safefilter.bags.errors import BrokenMessageError

    embedded: dict[str, Any] = {}
    for c in connections:
        fmt, data = c.msgdef.format, c.msgdef.data
        if fmt == MessageDefinitionFormat.NONE or not str(data).strip():
            continue
        try:
            embedded.update(_parse(data, c.msgtype, "idl" if fmt == MessageDefinitionFormat.IDL else "msg"))
        except (TypesysError, ValueError, IndexError) as exc:
            raise BrokenMessageError(
                f"topic {c.topic!r} ({c.msgtype}): the bag's message definition does not parse: {exc}",
                topic=c.topic,
                msgtype=c.msgtype,
            ) from exc
    fallback = base_typestore(ros)
    store = get_typestore(Stores.EMPTY)
    try:
        if embedded:
            store.register(embedded)
        store.register({k: v for k, v in fallback.fielddefs.items() if k not in store.fielddefs})
    except TypesysError as exc:
        raise BrokenMessageError(f"the bag's message definitions conflict with each other: {exc}") from exc
    return store
