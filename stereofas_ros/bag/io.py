"""Bag I/O: a crash-safe rosbag2 (version 9, MCAP) writer for raw CDR messages, drop counting
from publication sequence numbers, bag summaries and ``bag info``, and what a replay needs: a
streaming raw-message reader with clear errors, a replay clock and topic selection/remapping.

Messages are written as received from a raw rclpy subscription (serialized CDR bytes), never
deserialized. Type definitions and RIHS01 hashes come from the rosbags ROS 2 kilted typestore,
so the bag reads in ``ros2 bag``, Foxglove, rosbags and the ``mcap`` library. The bag folder is
0700 and its files 0600 (biometric data).
"""

from __future__ import annotations

import fnmatch
import os
import threading
import time
from collections.abc import Callable, Collection, Hashable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import yaml
from rosbags.interfaces import (
    Connection,
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import Reader, StoragePlugin, Writer, WriterError
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from stereofas_ros.bag import mcapchunks
from stereofas_ros.bag.repair import (
    METADATA_YAML,
    FileStats,
    check_bag,
    lock_for_writing,
    mcap_topic_times,
    metadata_yaml_text,
    rosbag2_metadata,
    sqlite_topic_times,
    topic_entry,
)
from stereofas_ros.contract import DIR_MODE, FILE_MODE, SESSION_KEY
from stereofas_ros.errors import BagError, ConfigError

BAG_VERSION = 9
# A crash loses at most about FLUSH_INTERVAL_S + HOUSEKEEPING_PERIOD_S of data.
FLUSH_INTERVAL_S = 0.6
HOUSEKEEPING_PERIOD_S = 0.1
METADATA_INTERVAL_S = 2.0
FSYNC_INTERVAL_S = 5.0
# rmw reports this publication sequence number when the middleware does not support them.
SEQUENCE_NUMBER_UNSUPPORTED = 2**64 - 1
_MAX_STAMP = 2**63 - 1
_IDL_PREFIX = '=' * 80 + '\nIDL: '

_TYPESTORE: Typestore | None = None


def default_typestore() -> Typestore:
    """The rosbags ROS 2 kilted typestore (built once)."""
    global _TYPESTORE
    if _TYPESTORE is None:
        _TYPESTORE = get_typestore(Stores.ROS2_KILTED)
    return _TYPESTORE


def make_qos(reliability: str = 'reliable', durability: str = 'volatile',
             history: str = 'keep_last', depth: int = 10) -> Qos:
    """A rosbags QoS profile (for ``offered_qos_profiles``) from plain names, e.g.
    ``make_qos('best_effort')`` or ``make_qos(durability='transient_local', depth=1)``."""
    try:
        return Qos(
            history=QosHistory[history.upper()],
            depth=int(depth),
            reliability=QosReliability[reliability.upper()],
            durability=QosDurability[durability.upper()],
            deadline=QosTime(0, 0),
            lifespan=QosTime(0, 0),
            liveliness=QosLiveliness.AUTOMATIC,
            liveliness_lease_duration=QosTime(0, 0),
            avoid_ros_namespace_conventions=False,
        )
    except (KeyError, AttributeError, TypeError, ValueError):
        raise BagError(
            f'expected QoS names (reliable|best_effort, volatile|transient_local, '
            f'keep_last|keep_all, integer depth), got {reliability!r}, {durability!r}, '
            f'{history!r}, {depth!r}'
        ) from None


def _hash_from_msgdef(msgtype: str, msgdef: str) -> str:
    """RIHS01 hash of ``msgtype`` from its (concatenated) .msg or IDL definition text."""
    try:
        if msgdef.startswith(_IDL_PREFIX):
            typs: dict[str, Any] = {}
            for part in msgdef.split('=' * 80 + '\n')[1:]:
                _, idl = part.split('\n', 1)
                typs.update(get_types_from_idl(idl))
        else:
            typs = dict(get_types_from_msg(msgdef, msgtype))
        store = get_typestore(Stores.EMPTY)
        store.register(typs)
        return store.hash_rihs01(msgtype)
    except Exception as exc:  # rosbags raises several parser and typesys errors
        raise BagError(
            f'expected a parseable message definition for {msgtype}, got: {exc}'
        ) from None


@dataclass(frozen=True)
class TopicStats:
    """Per-topic counts; ``first_ns``/``last_ns`` are None until a message is written."""

    msgtype: str
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None


def _make_private(folder: Path) -> None:
    """chmod the bag folder to 0700 and every file in it to 0600."""
    if not folder.is_dir():
        return
    for entry in folder.iterdir():
        if entry.is_file() and not entry.is_symlink():
            os.chmod(entry, FILE_MODE)
    os.chmod(folder, DIR_MODE)


class BagWriter:
    """Write raw CDR messages into a new rosbag2 (version 9, MCAP) folder, crash-safely.

    ``path`` must not exist; it is created on construction. Use as a context manager or call
    :meth:`close`. A process killed while recording (kill -9, power cut after the last
    fsync) loses at most about ``flush_interval_s`` of data:

    - the open MCAP chunk is closed and the file flushed to the OS whenever
      ``flush_interval_s`` has passed since the last time, on a write or, for slow topics, by
      a background thread (rosbags also closes a chunk every 1 MiB);
    - ``metadata.yaml`` is written at once and refreshed (atomically) as topics, custom data
      and, every ``metadata_interval_s``, counts change, so a reader knows the storage, the
      files, the topics and the session metadata;
    - the data file is fsync'ed every ``fsync_interval_s`` (0: never) off the write path.

    What the crash leaves is made readable again by :func:`~.bagrepair.repair_bag`
    (``stereofas bag repair``). ``background=False`` leaves all of it to :meth:`write` and
    :meth:`checkpoint` calls.
    """

    def __init__(self, path: str | os.PathLike[str], *, typestore: Typestore | None = None,
                 flush_interval_s: float = FLUSH_INTERVAL_S,
                 clock: Callable[[], float] = time.monotonic,
                 fsync_interval_s: float = FSYNC_INTERVAL_S,
                 metadata_interval_s: float = METADATA_INTERVAL_S,
                 background: bool = True) -> None:
        self._path = Path(path)
        self._typestore = typestore
        self._flush_interval = float(flush_interval_s)
        self._fsync_interval = float(fsync_interval_s)
        self._metadata_interval = float(metadata_interval_s)
        self._clock = clock
        self._topics: dict[str, Connection] = {}
        self._stats: dict[str, TopicStats] = {}
        self._closed = False
        self._lock = threading.RLock()  # the rosbags writer and the counters
        self._meta_lock = threading.Lock()  # metadata.yaml writes (taken before _lock)
        self._meta_text = ''
        self._error: BagError | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if self._path.exists():
            raise BagError(f'expected a new bag path, got existing {self._path}')
        try:
            self._writer = Writer(self._path, version=BAG_VERSION,
                                  storage_plugin=StoragePlugin.MCAP)
            self._writer.open()
        except (WriterError, OSError) as exc:
            raise BagError(f'expected to create a bag at {self._path}, got: {exc}') from None
        mcapchunks.install(self._writer.storage)
        _make_private(self._path)
        lock_for_writing(self._fileno())
        self.flush()  # the MCAP magic and header: never an empty file on disk
        now = self._clock()
        self._last_flush = self._last_close = self._last_meta = self._last_fsync = now
        self._refresh_metadata()
        if background:
            self._thread = threading.Thread(target=self._housekeeping, daemon=True,
                                            name=f'BagWriter({self._path.name})')
            self._thread.start()

    # ---------------------------------------------------------------------- properties

    @property
    def path(self) -> Path:
        """The bag folder."""
        return self._path

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def topics(self) -> dict[str, str]:
        """topic -> message type."""
        return {t: c.msgtype for t, c in self._topics.items()}

    @property
    def counts(self) -> dict[str, int]:
        """topic -> messages written."""
        return {t: s.count for t, s in self._stats.items()}

    @property
    def stats(self) -> dict[str, TopicStats]:
        return dict(self._stats)

    @property
    def message_count(self) -> int:
        return sum(s.count for s in self._stats.values())

    @property
    def start_ns(self) -> int | None:
        """The earliest message timestamp, None while empty."""
        firsts = [s.first_ns for s in self._stats.values() if s.first_ns is not None]
        return min(firsts) if firsts else None

    @property
    def end_ns(self) -> int | None:
        """The latest message timestamp, None while empty."""
        lasts = [s.last_ns for s in self._stats.values() if s.last_ns is not None]
        return max(lasts) if lasts else None

    # ------------------------------------------------------------------------- writing

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f'expected an open bag, got {self._path} closed')
        if self._error is not None:
            raise self._error

    def add_topic(self, topic: str, msgtype: str, qos_profiles: Sequence[Qos] = (), *,
                  msgdef: str | None = None, rihs01: str | None = None) -> Connection:
        """Register ``topic`` of ``msgtype`` (e.g. ``sensor_msgs/msg/Image``).

        The definition and hash come from the typestore unless ``msgdef`` (the concatenated
        .msg text, as ``ros2 bag record`` stores it) is given; a missing ``rihs01`` is then
        computed from it. ``qos_profiles``: the publishers' offered QoS (see :func:`make_qos`).
        """
        self._check_open()
        if not isinstance(topic, str) or not topic or any(c.isspace() for c in topic):
            raise BagError(f'expected a topic name, got {topic!r}')
        if topic in self._topics:
            raise BagError(f'expected each topic once, got {topic} again')
        if not isinstance(msgtype, str) or msgtype.count('/') != 2:
            raise BagError(f'expected a message type like pkg/msg/Name, got {msgtype!r}')
        if msgdef is None:
            store = self._typestore or default_typestore()
            if msgtype not in store.fielddefs:
                raise BagError(
                    f'expected a message type known to the typestore (or an explicit msgdef),'
                    f' got unknown {msgtype}'
                )
            msgdef, _ = store.generate_msgdef(msgtype, ros_version=2)
            rihs01 = rihs01 or store.hash_rihs01(msgtype)
        elif rihs01 is None:
            rihs01 = _hash_from_msgdef(msgtype, msgdef)
        with self._lock:
            self._check_open()
            try:
                conn = self._writer.add_connection(topic, msgtype, msgdef=msgdef,
                                                   rihs01=rihs01,
                                                   offered_qos_profiles=list(qos_profiles))
            except (WriterError, TypeError, ValueError, AttributeError) as exc:
                raise BagError(f'expected to add {topic} ({msgtype}), got: {exc}') from None
            self._topics[topic] = conn
            self._stats[topic] = TopicStats(msgtype)
        self._refresh_metadata()
        return conn

    def write(self, topic: str, timestamp_ns: int,
              data: bytes | bytearray | memoryview) -> None:
        """Write one serialized (CDR) message received at ``timestamp_ns`` (ns since epoch)."""
        self._check_open()
        conn = self._topics.get(topic)
        if conn is None:
            raise BagError(f'expected a topic added with add_topic, got {topic!r}')
        if isinstance(timestamp_ns, bool) or not isinstance(timestamp_ns, int) \
                or not 0 <= timestamp_ns <= _MAX_STAMP:
            raise BagError(f'expected an integer timestamp in ns >= 0, got {timestamp_ns!r}')
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise BagError(f'expected serialized bytes, got {type(data).__name__}')
        with self._lock:
            self._check_open()
            try:
                self._writer.write(conn, timestamp_ns, data)
            except BaseException as exc:  # incl. KeyboardInterrupt: keep the counts true
                if self._file_took(conn, timestamp_ns):
                    self._count(topic, timestamp_ns)
                if isinstance(exc, (WriterError, OSError)):
                    raise BagError(f'expected to write to {self._path}, got: {exc}') from None
                raise
            self._count(topic, timestamp_ns)
            self._maintain(self._clock())

    def _file_took(self, conn: Connection, timestamp_ns: int) -> bool:
        """After a failed write: did the MCAP storage keep the message (it stores it, then
        may close a full chunk, and only then does rosbags count it)? If so, count it in the
        rosbags writer too, so metadata.yaml agrees with the file (lock held)."""
        w = self._writer
        stored = getattr(w.storage, 'channel_stats', {}).get(conn.id)
        if stored is None or stored <= w.counts[conn.id]:
            return False
        w.counts[conn.id] = stored
        w.min_timestamp = min(timestamp_ns, w.min_timestamp)
        w.max_timestamp = max(timestamp_ns, w.max_timestamp)
        return True

    def _count(self, topic: str, timestamp_ns: int) -> None:
        s = self._stats[topic]
        self._stats[topic] = TopicStats(
            s.msgtype, s.count + 1,
            timestamp_ns if s.first_ns is None else min(s.first_ns, timestamp_ns),
            timestamp_ns if s.last_ns is None else max(s.last_ns, timestamp_ns),
        )

    def _maintain(self, now: float) -> None:
        """Close the open chunk and flush once ``flush_interval_s`` has passed (lock held)."""
        if now - self._last_close > self._flush_interval:
            self._close_chunk()
            self._last_close = now
        if now - self._last_flush > self._flush_interval:
            self.flush()
            self._last_flush = now

    def _close_chunk(self) -> None:
        """Close the open MCAP chunk if it holds messages (lock held)."""
        storage = self._writer.storage
        chunk = getattr(storage, 'chunk', None)
        if chunk is None or not getattr(chunk, 'msgs', None):
            return
        try:
            storage.close_chunk()  # type: ignore[union-attr]
        except OSError as exc:
            raise BagError(f'expected to write to {self._path}, got: {exc}') from None

    def flush(self) -> None:
        """Hand the written chunks to the OS (the open chunk stays in memory)."""
        self._check_open()
        storage = self._writer.storage
        bio = getattr(storage, 'bio', None)
        if bio is not None:
            try:
                bio.flush()
            except OSError as exc:
                raise BagError(f'expected to flush {self._path}, got: {exc}') from None

    def checkpoint(self) -> None:
        """Put everything written so far on disk: close the open chunk, flush, fsync, and
        refresh metadata.yaml. After it, a crash loses nothing written before the call."""
        with self._lock:
            self._check_open()
            self._close_chunk()
            self.flush()
            now = self._clock()
            self._last_close = self._last_flush = self._last_fsync = now
            fd = self._fileno()
        if fd is not None:
            try:
                os.fsync(fd)
            except OSError as exc:
                raise BagError(f'expected to fsync {self._path}, got: {exc}') from None
        self._refresh_metadata()

    def _fileno(self) -> int | None:
        bio = getattr(self._writer.storage, 'bio', None)
        try:
            return bio.fileno() if bio is not None else None
        except (OSError, ValueError):
            return None

    def set_custom_data(self, key: str, value: str) -> None:
        """A string stored in metadata.yaml's ``custom_data`` (and the MCAP metadata)."""
        self._check_open()
        if not isinstance(key, str) or not key:
            raise BagError(f'expected a non-empty string key, got {key!r}')
        if not isinstance(value, str):
            raise BagError(f'expected a string custom_data value, got {type(value).__name__}')
        with self._lock:
            self._writer.set_custom_data(key, value)
        self._refresh_metadata()

    # ------------------------------------------------------------------- crash safety

    def _metadata_info(self) -> dict[str, Any]:
        """metadata.yaml as it stands (lock held): what a repair after a crash starts from."""
        storage = self._writer.storage
        name = storage.path.name if storage is not None else f'{self._path.name}.mcap'
        topics = [topic_entry(t, c.msgtype, self._stats[t].count,
                              serialization_format=c.ext.serialization_format,  # type: ignore
                              offered_qos_profiles=dump_qos_v9(
                                  list(c.ext.offered_qos_profiles)),  # type: ignore
                              type_description_hash=c.digest)
                  for t, c in self._topics.items()]
        files = [FileStats(name, self.message_count, self.start_ns, self.end_ns)]
        return rosbag2_metadata('mcap', files, topics,
                                custom_data=dict(self._writer.custom_data),
                                version=BAG_VERSION)

    def _refresh_metadata(self) -> None:
        """Rewrite metadata.yaml atomically if it changed (no fsync: this guards against a
        crashed process; the data fsync covers the rest)."""
        with self._meta_lock:
            with self._lock:
                if self._closed:
                    return
                text = metadata_yaml_text(self._metadata_info())
            if text == self._meta_text:
                return
            target = self._path / METADATA_YAML
            tmp = self._path / f'.{METADATA_YAML}.tmp'
            try:
                fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, FILE_MODE)
                with os.fdopen(fd, 'w', encoding='utf-8') as f:
                    f.write(text)
                os.replace(tmp, target)
            except OSError as exc:
                raise BagError(f'expected to write {target}, got: {exc}') from None
            self._meta_text = text

    def _housekeeping(self) -> None:
        """Background thread: chunk closes and flushes for slow topics, metadata refreshes,
        fsyncs. An error stops it and is raised by the next write."""
        while not self._stop.wait(HOUSEKEEPING_PERIOD_S):
            try:
                with self._lock:
                    if self._closed:
                        return
                    now = self._clock()
                    self._maintain(now)
                    meta_due = now - self._last_meta > self._metadata_interval
                    if meta_due:
                        self._last_meta = now
                    fd = None
                    if self._fsync_interval > 0 and \
                            now - self._last_fsync > self._fsync_interval:
                        self._last_fsync = now
                        fd = self._fileno()
                if fd is not None:
                    os.fsync(fd)
                if meta_due:
                    self._refresh_metadata()
            except (BagError, OSError, WriterError) as exc:
                if self._stop.is_set():
                    return
                self._error = exc if isinstance(exc, BagError) else BagError(
                    f'expected to keep writing {self._path}, got: {exc}')
                return

    def close(self) -> None:
        """Finish the MCAP (index, summary) and metadata.yaml; make files private. Idempotent."""
        if self._closed:
            return
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=10.0)
        with self._meta_lock, self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._writer.close()
            except (WriterError, OSError) as exc:
                try:
                    self._writer.abort()
                except Exception:  # noqa: BLE001 - already failing, report the first error
                    pass
                raise BagError(f'expected to close {self._path}, got: {exc}') from None
            finally:
                _make_private(self._path)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        # Close normally even on an error: the messages written so far stay readable.
        self.close()


# ------------------------------------------------------------------------ drop counting

class SequenceTracker:
    """Count received and dropped messages per topic from publication sequence numbers.

    Sequence numbers are tracked per (topic, publisher) since each publisher counts on its
    own. A jump from s to s + 1 + n counts n drops; a number that does not increase (the
    publisher restarted) starts over without counting; ``None`` (or the rmw "unsupported"
    value) only counts the message as received.
    """

    def __init__(self) -> None:
        self._last: dict[tuple[str, Hashable], int] = {}
        self._received: dict[str, int] = {}
        self._dropped: dict[str, int] = {}

    def observe(self, topic: str, publisher_key: Hashable, seq: int | None) -> int:
        """Record one received message; return the drops it revealed."""
        self._received[topic] = self._received.get(topic, 0) + 1
        self._dropped.setdefault(topic, 0)
        if seq is None or seq == SEQUENCE_NUMBER_UNSUPPORTED:
            return 0
        if isinstance(seq, bool) or not isinstance(seq, int) or seq < 0:
            raise BagError(f'expected an integer sequence number >= 0 or None, got {seq!r}')
        key = (topic, publisher_key)
        last = self._last.get(key)
        self._last[key] = seq
        if last is None or seq <= last:
            return 0
        gap = seq - last - 1
        self._dropped[topic] += gap
        return gap

    def received(self, topic: str) -> int:
        return self._received.get(topic, 0)

    def dropped(self, topic: str) -> int:
        return self._dropped.get(topic, 0)

    def summary(self) -> dict[str, dict[str, int]]:
        """topic -> {'received': n, 'dropped': n}."""
        return {t: {'received': n, 'dropped': self._dropped.get(t, 0)}
                for t, n in sorted(self._received.items())}


# -------------------------------------------------------------------------- bag summary

def read_bag_summary(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Summarise a rosbag2 folder (or a single .mcap/.db3 file).

    Returns ``{'path', 'message_count', 'start_ns', 'end_ns', 'duration_ns', 'topics':
    {topic: {'type', 'count'}}, 'custom_data': {str: str}}``; ``start_ns``/``end_ns`` are the
    first and last message timestamps (None for an empty bag).
    """
    p = check_bag(path).path
    try:
        with Reader(p) as reader:
            count = reader.message_count
            topics = {t: {'type': info.msgtype or '', 'count': info.msgcount}
                      for t, info in sorted(reader.topics.items())}
            start = reader.start_time if count else None
            end = reader.end_time - 1 if count else None
            custom = getattr(reader.storage.metadata, 'custom', None) or {}
    except Exception as exc:  # ReaderError, OSError, and parser errors of a corrupt file
        raise BagError(f'expected a readable rosbag2 at {p}, got: {exc}') from None
    return {
        'path': str(p),
        'message_count': int(count),
        'start_ns': start,
        'end_ns': end,
        'duration_ns': (end - start) if count and start is not None and end is not None else 0,
        'topics': topics,
        'custom_data': {str(k): str(v) for k, v in dict(custom).items()},
    }


# ------------------------------------------------------------------------ reading bags

@dataclass(frozen=True)
class BagTopic:
    """A topic in a bag: its type, message count, and whether it was latched (every offered
    QoS profile transient local) with the offered history ``depth`` (0: unknown)."""

    name: str
    msgtype: str
    count: int
    latched: bool = False
    depth: int = 0


def _latched(conns: Sequence[Connection]) -> tuple[bool, int]:
    profiles = [q for c in conns for q in getattr(c.ext, 'offered_qos_profiles', [])]
    latched = bool(profiles) and all(q.durability == QosDurability.TRANSIENT_LOCAL
                                     for q in profiles)
    depth = max((int(q.depth) for q in profiles), default=0)
    return latched, depth


class BagPlayback:
    """A recorded bag (rosbag2 folder, .mcap or .db3) opened to stream its raw messages.

    Opening checks the bag first and raises :class:`BagError` naming the file and the problem
    (truncated MCAP, missing metadata.yaml, not a bag ...). :meth:`messages` streams the
    serialized messages in time order without loading the bag (rosbags reads one MCAP chunk at
    a time); reader errors on a corrupt file come out as :class:`BagError` too.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.layout = check_bag(path)
        self.path = self.layout.path
        try:
            self._reader = Reader(self.path)
            self._reader.open()
        except Exception as exc:  # noqa: BLE001 - ReaderError, OSError, parser errors
            raise BagError(f'expected a readable rosbag2 at {self.path}, got: {exc}') \
                from None
        by_topic: dict[str, list[Connection]] = {}
        for c in self._reader.connections:
            by_topic.setdefault(c.topic, []).append(c)
        self._conns = by_topic
        self.topics: dict[str, BagTopic] = {}
        for name, conns in sorted(by_topic.items()):
            latched, depth = _latched(conns)
            self.topics[name] = BagTopic(name, conns[0].msgtype,
                                         sum(c.msgcount for c in conns), latched, depth)

    @property
    def message_count(self) -> int:
        return int(self._reader.message_count)

    @property
    def start_ns(self) -> int | None:
        """First message timestamp (None: empty bag)."""
        return int(self._reader.start_time) if self.message_count else None

    @property
    def end_ns(self) -> int | None:
        """Last message timestamp (None: empty bag)."""
        return int(self._reader.end_time) - 1 if self.message_count else None

    @property
    def custom_data(self) -> dict[str, str]:
        custom = getattr(self._reader.storage.metadata, 'custom', None) or {}
        return {str(k): str(v) for k, v in dict(custom).items()}

    def messages(self, topics: Collection[str] | None = None,
                 start_ns: int | None = None) -> Iterator[tuple[str, int, bytes]]:
        """(topic, timestamp ns, serialized bytes) in time order; ``topics`` None: all."""
        names = list(self.topics) if topics is None else [t for t in topics]
        unknown = sorted(set(names) - set(self.topics))
        if unknown:
            raise BagError(f'expected topics of {self.path}, got unknown {unknown}')
        conns = [c for t in names for c in self._conns[t]]
        if not conns:
            return
        try:
            for conn, ts, raw in self._reader.messages(conns, start=start_ns):
                yield conn.topic, int(ts), raw if isinstance(raw, bytes) else bytes(raw)
        except BagError:
            raise
        except Exception as exc:  # noqa: BLE001 - a corrupt file shows up while reading
            where = self.layout.files[0] if len(self.layout.files) == 1 else self.path
            raise BagError(f'{where}: expected readable messages (the file is damaged), got:'
                           f' {type(exc).__name__}: {exc}') from None

    def close(self) -> None:
        if self._reader.is_open:
            self._reader.close()

    def __enter__(self) -> BagPlayback:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _topic_times(bag: BagPlayback) -> dict[str, tuple[int, int | None, int | None]]:
    """topic -> (count, first, last): from the MCAP index / SQL, else a scan of the bag."""
    out: dict[str, tuple[int, int | None, int | None]] = {}
    try:
        for f in bag.layout.files:
            part = (mcap_topic_times(f) if bag.layout.storage == 'mcap'
                    else sqlite_topic_times(f))
            for t, (n, first, last) in part.items():
                n0, f0, l0 = out.get(t, (0, None, None))
                out[t] = (n0 + n,
                          first if f0 is None else (f0 if first is None else min(f0, first)),
                          last if l0 is None else (l0 if last is None else max(l0, last)))
        return out
    except BagError:
        out = {}
    for topic, ts, _ in bag.messages():
        n0, f0, l0 = out.get(topic, (0, None, None))
        out[topic] = (n0 + 1, ts if f0 is None else min(f0, ts),
                      ts if l0 is None else max(l0, ts))
    return out


def rate_hz(count: int, first_ns: int | None, last_ns: int | None) -> float | None:
    """Mean message rate from the first and last timestamps (None: fewer than 2 messages)."""
    if count < 2 or first_ns is None or last_ns is None or last_ns <= first_ns:
        return None
    return (count - 1) / ((last_ns - first_ns) / 1e9)


def bag_info(path: str | os.PathLike[str]) -> dict[str, Any]:
    """What ``stereofas bag info`` shows, as plain data.

    ``{'path', 'storage', 'files': [{'path', 'bytes'}], 'message_count', 'start_ns', 'end_ns',
    'duration_s', 'topics': {name: {'type', 'count', 'first_ns', 'last_ns', 'rate_hz',
    'latched', 'dropped'}}, 'custom_data', 'session', 'session_yaml', 'session_problem'}``.
    ``session`` is the session metadata (custom data ``stereofas.session``, else the
    ``session.yaml`` beside the bag folder); ``dropped`` comes from that session.yaml (None
    when unknown). Raises :class:`BagError` naming the file for a bag that does not read.
    """
    from stereofas_ros.contract import SESSION_YAML
    from stereofas_ros.errors import SessionError
    from stereofas_ros.session import read_session_yaml

    with BagPlayback(path) as bag:
        times = _topic_times(bag)
        custom = bag.custom_data
        layout = bag.layout
        topics = {}
        for name, t in bag.topics.items():
            n, first, last = times.get(name, (t.count, None, None))
            topics[name] = {'type': t.msgtype, 'count': int(n), 'first_ns': first,
                            'last_ns': last, 'rate_hz': rate_hz(n, first, last),
                            'latched': t.latched, 'dropped': None}
        info: dict[str, Any] = {
            'path': str(layout.path),
            'storage': layout.storage,
            'files': [{'path': str(f), 'bytes': f.stat().st_size} for f in layout.files],
            'message_count': bag.message_count,
            'start_ns': bag.start_ns,
            'end_ns': bag.end_ns,
            'duration_s': ((bag.end_ns - bag.start_ns) / 1e9
                           if bag.start_ns is not None and bag.end_ns is not None else 0.0),
            'topics': topics,
            'custom_data': custom,
            'session': None,
            'session_yaml': None,
            'session_problem': None,
        }
    text = custom.get(SESSION_KEY)
    if text:
        try:
            doc = yaml.safe_load(text)
            info['session'] = doc if isinstance(doc, dict) else None
        except yaml.YAMLError as exc:
            info['session_problem'] = f'custom data stereofas.session is not YAML: {exc}'
    folder = layout.folder if layout.folder is not None else layout.path.parent
    session_yaml = folder.parent / SESSION_YAML
    if session_yaml.is_file():
        info['session_yaml'] = str(session_yaml)
        try:
            meta, extra = read_session_yaml(session_yaml)
        except SessionError as exc:
            info['session_problem'] = str(exc)
        else:
            if info['session'] is None:
                info['session'] = meta.to_dict()
            for name, rec in (extra.get('topics') or {}).items():
                if name in topics and isinstance(rec, dict) and 'dropped' in rec:
                    topics[name]['dropped'] = rec['dropped']
            for key in ('started', 'stopped'):
                if key in extra:
                    info[f'session_{key}'] = str(extra[key])
    return info


# ---------------------------------------------------------------------------- replay

class ReplayClock:
    """Maps bag time to wall time for a replay at ``rate``, with pause/resume and live rate
    changes: ``wall(t) = anchor_wall + (t - anchor_bag) / 1e9 / rate`` (monotonic seconds).
    Thread-safe (services pause it while a player thread waits on it)."""

    def __init__(self, start_ns: int, rate: float = 1.0, *, paused: bool = False,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._lock = threading.Lock()
        self._rate = self._check_rate(rate)
        self._anchor_bag = int(start_ns)
        self._anchor_wall = clock()
        self._paused = bool(paused)

    @staticmethod
    def _check_rate(rate: float) -> float:
        if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not rate > 0 \
                or rate == float('inf'):
            raise ConfigError(f'expected a replay rate > 0, got {rate!r}')
        return float(rate)

    @property
    def rate(self) -> float:
        return self._rate

    @property
    def paused(self) -> bool:
        return self._paused

    def _bag_now(self) -> int:
        if self._paused:
            return self._anchor_bag
        return self._anchor_bag + int((self._clock() - self._anchor_wall) * self._rate * 1e9)

    def bag_now(self) -> int:
        """The bag time being played now (ns)."""
        with self._lock:
            return self._bag_now()

    def delay(self, t_ns: int) -> float | None:
        """Seconds of wall time until bag time ``t_ns`` is due (<= 0: due); None while
        paused."""
        with self._lock:
            if self._paused:
                return None
            due = self._anchor_wall + (t_ns - self._anchor_bag) / 1e9 / self._rate
            return due - self._clock()

    def pause(self) -> bool:
        """Stop the bag time; False if it was already paused."""
        with self._lock:
            if self._paused:
                return False
            self._anchor_bag = self._bag_now()
            self._paused = True
            return True

    def resume(self) -> bool:
        """Let the bag time run on from where it stopped; False if it was not paused."""
        with self._lock:
            if not self._paused:
                return False
            self._anchor_wall = self._clock()
            self._paused = False
            return True

    def set_rate(self, rate: float) -> None:
        with self._lock:
            rate = self._check_rate(rate)
            self._anchor_bag = self._bag_now()
            self._anchor_wall = self._clock()
            self._rate = rate

    def restart(self, start_ns: int) -> None:
        """Start over at bag time ``start_ns`` now (loops); keeps the paused state."""
        with self._lock:
            self._anchor_bag = int(start_ns)
            self._anchor_wall = self._clock()


ALL_TOPICS = 'all'


def select_topics(available: Iterable[str], selection: Sequence[str]) -> list[str]:
    """The topics of ``available`` named by ``selection``: exact names or fnmatch patterns
    (``/camera/rgb/*``); empty, ``['']`` or ``['all']`` selects everything. Raises
    :class:`ConfigError` for an entry that matches nothing (listing what there is)."""
    topics = sorted(available)
    wanted = [s for s in selection if s]
    if not wanted or wanted == [ALL_TOPICS]:
        return topics
    chosen: list[str] = []
    for entry in wanted:
        hits = [t for t in topics if t == entry or fnmatch.fnmatchcase(t, entry)]
        if not hits:
            raise ConfigError(f'expected topics of the bag ({", ".join(topics)}), got'
                              f' {entry!r} matching none')
        chosen += [t for t in hits if t not in chosen]
    return sorted(chosen)


def parse_remaps(entries: Sequence[str]) -> dict[str, str]:
    """``['from:=to', ...]`` -> ``{from: to}``; empty strings are ignored. Raises
    :class:`ConfigError` for a malformed entry or a topic remapped twice."""
    out: dict[str, str] = {}
    for entry in entries:
        if not entry:
            continue
        src, sep, dst = entry.partition(':=')
        src, dst = src.strip(), dst.strip()
        if not sep or not src or not dst or ':=' in dst or any(c.isspace() for c in src + dst):
            raise ConfigError(f"expected a remapping 'from:=to', got {entry!r}")
        if src in out:
            raise ConfigError(f'expected each topic remapped once, got {src} twice')
        out[src] = dst
    return out
