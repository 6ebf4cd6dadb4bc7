"""Robot logs as ROS bags, without ROS: a ROS 2 (MCAP) writer and a reader of any bag.

:class:`BagWriter` records the topics of :class:`wvn.config.TopicsConfig` as a ROS 2 bag with MCAP
storage (rosbag2 version 9, ROS 2 Jazzy message definitions embedded). :func:`read_log` turns a
ROS 1 ``.bag``, a ROS 2 bag directory (MCAP or sqlite3), or a bare ``.mcap`` / ``.db3`` file into
a time-ordered stream of wvn events. The format is described in ``docs/LOG_FORMAT.md``.

Example:
    >>> import numpy as np, tempfile
    >>> from wvn.config import TopicsConfig
    >>> path = tempfile.mkdtemp() + "/log"
    >>> with BagWriter(path, TopicsConfig()) as bag:
    ...     bag.write_odometry(0.1, np.eye(4), np.zeros(6))
    >>> [type(e).__name__ for e in read_log(path, TopicsConfig(), required=("odometry",))]
    ['OdometryEvent']
"""

from __future__ import annotations

import heapq
import logging
import math
from collections.abc import Collection, Iterator
from pathlib import Path
from types import TracebackType
from typing import Any, Literal, get_args

from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import (
    Connection,
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.typesys import Stores, get_typestore

from wvn.config import LimitsConfig, TopicsConfig
from wvn.errors import ConfigError, InputError
from wvn.io.errors import LogError, LogNotFoundError, MessageDecodeError, MissingTopicError
from wvn.io.messages import (
    ACCEPTED,
    MSGTYPES,
    Event,
    Role,
    camera_info_msg,
    compressed_image_msg,
    events_from_msg,
    image_msg,
    mask_msg,
    normalize_msgtype,
    ns_to_seconds,
    odometry_msg,
    seconds_to_ns,
    stamp_ns,
    tf_message,
    twist_stamped_msg,
)

__all__ = [
    "DEFAULT_REQUIRED",
    "BagWriter",
    "LogReader",
    "log_summary",
    "read_log",
]

logger = logging.getLogger(__name__)

ROLES: tuple[Role, ...] = get_args(Role)
DEFAULT_REQUIRED: tuple[Role, ...] = ("image", "camera_info", "odometry", "command")
"""Topics :func:`read_log` requires by default; ``ground_truth`` and ``tf_static`` are optional."""

_LATCHED = Qos(
    QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL,
    QosTime(0, 0), QosTime(0, 0), QosLiveliness.AUTOMATIC, QosTime(0, 0), False,
)  # fmt: skip
"""QoS of ``/tf_static`` publishers, so that ``ros2 bag play`` latches the static transforms."""

_STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
MAX_KEPT_ERRORS = 100
"""Decode errors a :class:`LogReader` keeps (the first ones); all are counted."""


def _role_topics(topics: TopicsConfig) -> dict[str, Role]:
    """Topic name -> role, for every role with a non-empty topic name."""
    out: dict[str, Role] = {}
    for role in ROLES:
        name = getattr(topics, role)
        if not name:
            continue
        if name in out:
            raise ConfigError(f"topics.{role} and topics.{out[name]} name the same topic {name!r}")
        out[name] = role
    return out


# ---------------------------------------------------------------------------------------- writer
class BagWriter:
    """Write a wvn log as a ROS 2 bag (MCAP storage by default). Use as a context manager.

    Each message is stamped (header and log time) with the given ``t`` in seconds. Topics appear
    in the bag when first written; one topic keeps one message type, so raw and compressed images
    cannot be mixed in one log. On leaving the ``with`` block, also through an exception, the bag
    is closed and holds everything written so far.

    Args:
        path: the bag directory to create; must not exist.
        topics: topic and frame names.
        storage: ``mcap`` (default) or ``sqlite3``.
        jpeg_quality: quality of ``write_image(..., compressed=True)``.

    Raises:
        LogError: ``path`` exists or cannot be created.
    """

    def __init__(
        self,
        path: str | Path,
        topics: TopicsConfig,
        *,
        storage: Literal["mcap", "sqlite3"] = "mcap",
        jpeg_quality: int = 90,
    ) -> None:
        self.path = Path(path)
        self.topics = topics
        self.jpeg_quality = jpeg_quality
        if storage not in _STORAGES:
            raise ConfigError(f"storage must be one of {sorted(_STORAGES)}, got {storage!r}")
        if self.path.exists():
            raise LogError(f"log {self.path} exists already; BagWriter only creates new logs")
        self._ts = get_typestore(Stores.ROS2_JAZZY)
        self._writer: Writer | None = Writer(
            self.path, version=9, storage_plugin=_STORAGES[storage]
        )
        try:
            self._writer.open()
        except (WriterError, OSError) as exc:
            raise LogError(f"cannot create log {self.path}: {exc}") from exc
        self._conns: dict[str, Connection] = {}
        self.counts: dict[str, int] = {}
        """Messages written per topic."""

    def _write(self, topic: str, msgtype: str, msg: Any, t: float) -> None:
        if self._writer is None:
            raise LogError(f"log {self.path} is closed; cannot write to {topic}")
        if not topic:
            raise ConfigError(f"cannot write {msgtype}: its topic name is empty in TopicsConfig")
        conn = self._conns.get(topic)
        if conn is None:
            qos = [_LATCHED] if topic == self.topics.tf_static else []
            conn = self._writer.add_connection(
                topic, msgtype, typestore=self._ts, offered_qos_profiles=qos
            )
            self._conns[topic] = conn
        elif conn.msgtype != msgtype:
            raise InputError(
                f"topic {topic} already carries {conn.msgtype}; cannot also write {msgtype}"
            )
        self._writer.write(conn, seconds_to_ns(t), self._ts.serialize_cdr(msg, msgtype))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def write_image(
        self, t: float, image: object, compressed: bool | Literal["jpeg", "png"] = False
    ) -> None:
        """Write an ``(H, W, 3)`` RGB image: ``sensor_msgs/Image`` rgb8, or with ``compressed``
        (``True`` = ``"jpeg"``, or ``"png"``) ``sensor_msgs/CompressedImage``."""
        frame = self.topics.camera_frame
        if compressed:
            fmt: Literal["jpeg", "png"] = "jpeg" if compressed is True else compressed
            msg = compressed_image_msg(self._ts, t, image, frame, fmt, self.jpeg_quality)
            self._write(self.topics.image, MSGTYPES["compressed_image"], msg, t)
        else:
            self._write(
                self.topics.image, MSGTYPES["image"], image_msg(self._ts, t, image, frame), t
            )

    def write_camera_info(self, t: float, K: object, height: int, width: int) -> None:
        """Write ``sensor_msgs/CameraInfo``: pinhole ``K`` ``(3, 3)``, image size."""
        msg = camera_info_msg(self._ts, t, K, height, width, self.topics.camera_frame)
        self._write(self.topics.camera_info, MSGTYPES["camera_info"], msg, t)

    def write_odometry(self, t: float, T_world_base: object, twist: object) -> None:
        """Write ``nav_msgs/Odometry``: ``T_world_base`` ``(4, 4)``, base-frame twist ``(6,)``."""
        tp = self.topics
        msg = odometry_msg(self._ts, t, T_world_base, twist, tp.world_frame, tp.base_frame)
        self._write(tp.odometry, MSGTYPES["odometry"], msg, t)

    def write_command(self, t: float, twist: object) -> None:
        """Write the commanded twist ``(6,)`` (base frame) as ``geometry_msgs/TwistStamped``."""
        msg = twist_stamped_msg(self._ts, t, twist, self.topics.base_frame)
        self._write(self.topics.command, MSGTYPES["command"], msg, t)

    def write_ground_truth(self, t: float, mask: object) -> None:
        """Write an ``(H, W)`` uint8 traversability mask (255 / 0 / 128 unknown) as mono8 Image."""
        msg = mask_msg(self._ts, t, mask, self.topics.camera_frame)
        self._write(self.topics.ground_truth, MSGTYPES["ground_truth"], msg, t)

    def write_static_transform(self, t: float, parent: str, child: str, T: object) -> None:
        """Write ``T_parent_child`` ``(4, 4)`` as ``tf2_msgs/TFMessage`` on ``topics.tf_static``."""
        msg = tf_message(self._ts, t, parent, child, T)
        self._write(self.topics.tf_static, MSGTYPES["tf_static"], msg, t)

    def close(self) -> None:
        """Finish the bag (index and ``metadata.yaml``). Idempotent."""
        writer, self._writer = self._writer, None
        if writer is not None:
            try:
                writer.close()
            except (WriterError, OSError) as exc:
                raise LogError(f"cannot finish log {self.path}: {exc}") from exc

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


# ---------------------------------------------------------------------------------------- reader
def _check_path(path: str | Path) -> Path:
    p = Path(path)
    if not p.exists():
        raise LogNotFoundError(
            f"log {p} does not exist; expected a ROS 2 bag directory, an .mcap or .db3 file, "
            "or a ROS 1 .bag file"
        )
    if p.is_dir() and not (p / "metadata.yaml").exists():
        # metadata.yaml lost or never written: read the single storage file if it is complete
        files = sorted(p.glob("*.mcap")) + sorted(p.glob("*.db3"))
        if len(files) == 1:
            return files[0]
        raise LogError(f"log directory {p} has no metadata.yaml and {len(files)} .mcap/.db3 files")
    return p


def _open(path: Path) -> AnyReader:
    store = Stores.ROS1_NOETIC if path.suffix == ".bag" else Stores.ROS2_JAZZY
    try:
        reader = AnyReader([path], default_typestore=get_typestore(store))
        reader.open()
    except (AnyReaderError, OSError) as exc:
        raise LogError(f"cannot read log {path}: {exc}") from exc
    return reader


def _listing(reader: AnyReader) -> str:
    return (
        ", ".join(
            f"{name} ({normalize_msgtype(info.msgtype or 'mixed types')}, {info.msgcount})"
            for name, info in sorted(reader.topics.items())
        )
        or "no topics"
    )


class LogReader(Iterator[Event]):
    """Iterator over the wvn events of a log; returned by :func:`read_log` (see there).

    Attributes:
        path: the log file or directory read.
        counts: messages in the log per wvn topic (0 for optional topics the log lacks).
        skipped: messages skipped so far (``on_error="skip"``).
        errors: the :class:`MessageDecodeError` of the first :data:`MAX_KEPT_ERRORS` skipped
            messages (``skipped`` counts them all; a long log stays bounded).
        oversized: messages dropped per topic for being larger than
            ``limits.max_message_bytes`` (not decoded; a warning is logged per topic).
    """

    def __init__(
        self,
        path: str | Path,
        topics: TopicsConfig,
        *,
        required: Collection[str] = DEFAULT_REQUIRED,
        on_error: Literal["raise", "skip"] = "raise",
        limits: LimitsConfig | None = None,
    ) -> None:
        if on_error not in ("raise", "skip"):
            raise ConfigError(f"on_error must be 'raise' or 'skip', got {on_error!r}")
        if unknown := sorted(set(required) - set(ROLES)):
            raise ConfigError(f"required topics must be among {list(ROLES)}, got {unknown}")
        if not (topics.reorder_window >= 0 and math.isfinite(topics.reorder_window)):
            raise ConfigError(f"topics.reorder_window must be >= 0 s, got {topics.reorder_window}")
        self.path = _check_path(path)
        self.on_error = on_error
        self._window = topics.reorder_window
        self._roles = _role_topics(topics)
        self.skipped = 0
        self.errors: list[MessageDecodeError] = []
        self._warned: set[str] = set()
        self.limits = limits or LimitsConfig()
        self.oversized: dict[str, int] = {}
        reader = _open(self.path)
        try:
            self.counts = self._check_topics(reader, topics, required)
        finally:
            reader.close()
        self._events: Iterator[Event] | None = None

    def _check_topics(
        self, reader: AnyReader, topics: TopicsConfig, required: Collection[str]
    ) -> dict[str, int]:
        have = reader.topics
        missing = [f"{role} ({getattr(topics, role) or 'no topic set'})" for role in ROLES
                   if role in required and getattr(topics, role) not in have]  # fmt: skip
        if missing:
            raise MissingTopicError(
                f"log {self.path} lacks the topic(s) {', '.join(missing)}; "
                f"it has: {_listing(reader)}"
            )
        for topic, role in self._roles.items():
            for conn in have[topic].connections if topic in have else []:
                if normalize_msgtype(conn.msgtype) not in ACCEPTED[role]:
                    raise LogError(
                        f"topic {topic} ({role}) in log {self.path} carries {conn.msgtype}; "
                        f"expected {' or '.join(ACCEPTED[role])}"
                    )
        return {topic: have[topic].msgcount if topic in have else 0 for topic in self._roles}

    def _generate(self) -> Iterator[Event]:
        reader = _open(self.path)
        try:
            conns = [c for c in reader.connections if c.topic in self._roles]
            if not conns:  # rosbags reads every topic when given no connections
                return
            heap: list[tuple[float, int, Event]] = []
            seq = 0
            for conn, log_ns, raw in reader.messages(connections=conns):
                if len(raw) > self.limits.max_message_bytes:
                    self._drop_oversized(conn, log_ns, len(raw))
                    continue
                decoded = self._decode(reader, conn, log_ns, raw)
                if isinstance(decoded, MessageDecodeError):
                    # deliver what precedes the bad message before raising
                    while heap and heap[0][0] <= decoded.t:
                        yield heapq.heappop(heap)[2]
                    raise decoded from decoded.__cause__
                for event in decoded:
                    heapq.heappush(heap, (event.t, seq, event))
                    seq += 1
                horizon = ns_to_seconds(log_ns) - self._window
                while heap and heap[0][0] <= horizon:
                    yield heapq.heappop(heap)[2]
            while heap:
                yield heapq.heappop(heap)[2]
        finally:
            reader.close()

    def _drop_oversized(self, conn: Connection, log_ns: int, size: int) -> None:
        """Count (and log, first per topic at WARNING) a message too large to decode."""
        first = conn.topic not in self.oversized
        self.oversized[conn.topic] = self.oversized.get(conn.topic, 0) + 1
        logger.log(
            logging.WARNING if first else logging.DEBUG,
            "dropping a %d-byte message on %s at log time %.9f s: larger than "
            "limits.max_message_bytes=%d (more on this topic are logged at DEBUG)",
            size,
            conn.topic,
            ns_to_seconds(log_ns),
            self.limits.max_message_bytes,
        )

    def _decode(
        self, reader: AnyReader, conn: Connection, log_ns: int, raw: bytes
    ) -> list[Event] | MessageDecodeError:
        """The message's events; its error with ``on_error="raise"``; ``[]`` when skipped."""
        role = self._roles[conn.topic]
        msg = None
        try:
            msg = reader.deserialize(raw, conn.msgtype)
            return events_from_msg(role, conn.msgtype, msg, log_ns, self.limits.max_image_pixels)
        except (InputError, AnyReaderError) as exc:
            ns = (stamp_ns(msg) if msg is not None else 0) or log_ns
            t = ns_to_seconds(ns)
            err = MessageDecodeError(
                f"{conn.topic} at t={t:.9f} s ({conn.msgtype}): {exc}", conn.topic, t
            )
            err.__cause__ = exc
            if self.on_error == "raise":
                return err
            if conn.topic not in self._warned:
                self._warned.add(conn.topic)
                logger.warning(
                    "skipping undecodable message (more on this topic are logged at DEBUG): %s", err
                )
            else:
                logger.debug("skipping undecodable message: %s", err)
            self.skipped += 1
            if len(self.errors) < MAX_KEPT_ERRORS:
                self.errors.append(err)
            return []

    def __next__(self) -> Event:
        if self._events is None:
            self._events = self._generate()
        return next(self._events)

    def close(self) -> None:
        """Stop reading and close the log file (also done when iteration ends)."""
        if self._events is not None and hasattr(self._events, "close"):
            self._events.close()

    def __enter__(self) -> LogReader:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def read_log(
    path: str | Path,
    topics: TopicsConfig,
    *,
    required: Collection[str] = DEFAULT_REQUIRED,
    on_error: Literal["raise", "skip"] = "raise",
    limits: LimitsConfig | None = None,
) -> LogReader:
    """The wvn events of a log, ordered by time.

    Reads ROS 1 ``.bag`` files, ROS 2 bag directories (MCAP or sqlite3) and bare ``.mcap`` or
    ``.db3`` files. Event times are header stamps (the log time where a message has no header or
    a zero stamp); events are held up to ``topics.reorder_window`` seconds of log time so that
    they come out sorted by stamp despite transport latency. A ``tf2_msgs/TFMessage`` yields one
    :class:`TransformEvent` per transform. The log is validated when this is called; it is read
    when iterated.

    Args:
        path: the log.
        topics: which topic carries what (a role whose topic name is empty is not read).
        required: roles whose topics must be in the log.
        on_error: ``raise`` a :class:`MessageDecodeError` at the first message that cannot be
            decoded (corrupt data, unsupported image encoding, an image beyond
            ``limits.max_image_pixels``), or ``skip`` it, counted in ``.skipped``.
        limits: size bounds (default :class:`~wvn.config.LimitsConfig`): messages larger than
            ``max_message_bytes`` are dropped with a warning and counted in ``.oversized``.

    Raises:
        LogNotFoundError: ``path`` does not exist.
        MissingTopicError: a required topic is absent; the message lists the log's topics.
        LogError: the log cannot be opened, or a topic carries a message type wvn does not read.
        MessageDecodeError: while iterating, with ``on_error="raise"``.
    """
    return LogReader(path, topics, required=required, on_error=on_error, limits=limits)


def log_summary(path: str | Path, topics: TopicsConfig | None = None) -> dict[str, int]:
    """Message count per topic: every topic of the log, or with ``topics`` only the wvn topics
    (0 for those the log lacks)."""
    p = _check_path(path)
    reader = _open(p)
    try:
        have = {name: info.msgcount for name, info in sorted(reader.topics.items())}
    finally:
        reader.close()
    if topics is None:
        return have
    return {topic: have.get(topic, 0) for topic in _role_topics(topics)}
