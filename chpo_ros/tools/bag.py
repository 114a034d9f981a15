"""Crash-safe rosbag2 MCAP bags of chpo_msgs, written with ``rosbags`` (no ROS install needed).

Layout: a bag folder with ``<name>.mcap`` and, after a clean :meth:`BagWriter.close`,
``metadata.yaml`` (rosbag2 version 8, storage ``mcap``), so ``ros2 bag info/play``, Foxglove
and the ``mcap`` tools open it. Message definitions and RIHS01 type hashes come from the
installed ``chpo_msgs`` ``.msg`` files.

**Crash guarantee.** ``rosbags`` buffers a whole chunk (1 MiB) in memory; here every
``flush_every`` messages the chunk is closed and handed to the OS (``flush``), and with
``fsync=True`` forced to disk. So if the writing process dies (even SIGKILL), the ``.mcap``
file holds every message written up to the last flush, i.e. with ``flush_every=1`` every
message :meth:`BagWriter.write` returned from; at most the chunk being written when the
process died is torn. Such a file has no summary/footer and no ``metadata.yaml``:
:func:`iter_messages` (``mcap``'s non-seeking reader) reads it up to the torn tail, and
``mcap recover`` or ``ros2 bag reindex`` rebuild the index. With ``fsync=False`` an OS crash
or power loss can still lose what the page cache had not written.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from functools import cache
from pathlib import Path
from typing import Any, Final, NamedTuple

MSG_PACKAGE = "chpo_msgs"
ROSBAG2_VERSION: Final = 8


def _msg_dir() -> Path:
    """``share/chpo_msgs/msg`` of the installed interfaces (ament index, then the prefix)."""
    candidates = []
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory(MSG_PACKAGE)) / "msg")
    except Exception:
        pass
    candidates += [Path(p) / "share" / MSG_PACKAGE / "msg" for p in (sys.prefix, sys.base_prefix)]
    for path in candidates:
        if (path / "Transition.msg").is_file():
            return path
    raise FileNotFoundError(f"cannot find {MSG_PACKAGE}/msg/*.msg (looked in "
                            f"{[str(p) for p in candidates]})")


@cache
def typestore() -> Any:
    """A ``rosbags`` Jazzy typestore with the ``chpo_msgs`` types registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    for path in sorted(_msg_dir().glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"{MSG_PACKAGE}/msg/{path.stem}"))
    store.register(types)
    return store


def type_name(msg_or_cls: Any) -> str:
    """``chpo_msgs/msg/Transition`` for a message instance or class."""
    cls = msg_or_cls if isinstance(msg_or_cls, type) else type(msg_or_cls)
    package = cls.__module__.split(".")[0]
    return f"{package}/msg/{cls.__name__}"


class BagWriter:
    """Append CDR messages to a new bag folder, flushing every ``flush_every`` messages."""

    def __init__(self, path: str | Path, *, flush_every: int = 1, fsync: bool = False):
        from rosbags.rosbag2 import StoragePlugin, Writer

        if flush_every < 1:
            raise ValueError(f"flush_every must be >= 1, got {flush_every}")
        self.path = Path(path)
        self.flush_every = flush_every
        self.fsync = fsync
        self._writer = Writer(self.path, version=ROSBAG2_VERSION,
                              storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._connections: dict[str, Any] = {}
        self._unflushed = 0
        self.count = 0

    @property
    def mcap_path(self) -> Path:
        return self.path / f"{self.path.name}.mcap"

    def add_topic(self, topic: str, msgtype: str) -> None:
        """Register ``topic`` (idempotent); ``msgtype`` like ``chpo_msgs/msg/Transition``."""
        if topic not in self._connections:
            self._connections[topic] = self._writer.add_connection(
                topic, msgtype, typestore=typestore())

    def write(self, topic: str, msg: Any, timestamp_ns: int) -> None:
        """Serialise ``msg`` (an rclpy message) and append it; flushes per ``flush_every``."""
        from rclpy.serialization import serialize_message

        self.add_topic(topic, type_name(msg))
        self._writer.write(self._connections[topic], int(timestamp_ns), serialize_message(msg))
        self.count += 1
        self._unflushed += 1
        if self._unflushed >= self.flush_every:
            self.flush()

    def write_serialized(self, topic: str, data: bytes, msg_type: str, timestamp_ns: int
                         ) -> None:
        """Append an already serialised message of type ``msg_type`` (``type_name``)."""
        self.add_topic(topic, msg_type)
        self._writer.write(self._connections[topic], int(timestamp_ns), data)
        self.count += 1
        self._unflushed += 1
        if self._unflushed >= self.flush_every:
            self.flush()

    def flush(self) -> None:
        """Close the pending chunk and hand it to the OS (and the disk, with ``fsync``)."""
        # rosbags' MCAP storage writer; chunk, close_chunk and bio are its internals
        storage: Any = self._writer.storage
        if storage is None:
            return
        if storage.chunk.msgs:
            storage.close_chunk()
        storage.bio.flush()
        if self.fsync:
            os.fsync(storage.bio.fileno())
        self._unflushed = 0

    def close(self) -> None:
        """Write the summary, footer and ``metadata.yaml`` (a complete, indexed bag)."""
        if self._writer.storage is not None:
            self._writer.close()


class BagMessage(NamedTuple):
    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes


def _mcap_file(path: str | Path) -> Path:
    path = Path(path)
    if path.is_dir():
        files = sorted(path.glob("*.mcap"))
        if not files:
            raise FileNotFoundError(f"no .mcap file in {path}")
        return files[0]
    return path


def iter_messages(path: str | Path, topic: str | None = None) -> Iterator[BagMessage]:
    """Every message of a bag folder or ``.mcap`` file, in file order.

    Reads with ``mcap``'s non-seeking reader, so it also reads a file whose writer crashed
    (no summary, possibly a torn last record): it stops at the end of the last complete
    record.
    """
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader

    with _mcap_file(path).open("rb") as f:
        reader = NonSeekingReader(f)
        try:
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                if topic is None or channel.topic == topic:
                    yield BagMessage(channel.topic, schema.name if schema else "",
                                     message.log_time, bytes(message.data))
        except McapError:  # EndOfFile and friends: the torn tail of a crashed writer
            return


def read_messages(path: str | Path, msg_cls: type, topic: str | None = None) -> list[Any]:
    """Deserialised messages of type ``msg_cls`` (optionally of one topic) from a bag."""
    from rclpy.serialization import deserialize_message

    name = type_name(msg_cls)
    return [deserialize_message(m.data, msg_cls) for m in iter_messages(path, topic)
            if m.msgtype == name]


def is_complete(path: str | Path) -> bool:
    """True if the bag was closed cleanly (``metadata.yaml`` and an MCAP footer exist)."""
    from mcap.reader import make_reader

    folder = Path(path) if Path(path).is_dir() else Path(path).parent
    if not (folder / "metadata.yaml").is_file():
        return False
    try:
        with _mcap_file(path).open("rb") as f:
            return make_reader(f).get_summary() is not None
    except Exception:
        return False
