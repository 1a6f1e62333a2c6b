"""A crash-safe rosbag2 (version 9, MCAP) writer for raw CDR messages.

Messages are written as received from a raw rclpy subscription (serialized CDR bytes), never
deserialized. Type definitions and RIHS01 hashes come from the rosbags ROS 2 kilted typestore,
so the bag reads in ``ros2 bag``, Foxglove, rosbags and the ``mcap`` library. The bag folder is
0700 and its files 0600 (biometric data).
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Final

from rosbags.interfaces import Connection, Qos
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.typesys.store import Typestore

from stereofas_ros.bag import mcapchunks
from stereofas_ros.bag.layout import lock_for_writing
from stereofas_ros.bag.metadata_yaml import (
    METADATA_YAML,
    FileStats,
    metadata_yaml_text,
    rosbag2_metadata,
    topic_entry,
)
from stereofas_ros.bag.typestore import default_typestore, hash_from_msgdef
from stereofas_ros.contract import DIR_MODE, FILE_MODE
from stereofas_ros.errors import BagError

BAG_VERSION: Final = 9
# A crash loses at most about FLUSH_INTERVAL_S + HOUSEKEEPING_PERIOD_S of data.
FLUSH_INTERVAL_S = 0.6
HOUSEKEEPING_PERIOD_S = 0.1
METADATA_INTERVAL_S = 2.0
FSYNC_INTERVAL_S = 5.0
_MAX_STAMP = 2**63 - 1


@dataclass(frozen=True)
class TopicStats:
    """Per-topic counts; ``first_ns``/``last_ns`` are None until a message is written."""

    msgtype: str
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None


def sync_and_drop(fd: int) -> None:
    """fsync a file being recorded, then drop its pages that are on disk from the page cache.

    A session writes ~150 MB/s that nobody reads back while recording: kept in the cache,
    a 10-minute session would push everything else out of memory, and writing into ever new
    cache pages costs the writer more CPU than reusing the pages just dropped (measured: the
    bag writer at 124 MB/s, 0.41 -> 0.23 cores for the whole machine).
    """
    os.fsync(fd)
    if hasattr(os, 'posix_fadvise'):  # not on macOS
        os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)


def make_private(folder: Path) -> None:
    """chmod the bag folder to 0700 and every file in it to 0600 (a missing folder: no-op)."""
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
    - the data file is fsync'ed every ``fsync_interval_s`` (0: never) off the write path, and
      what is on disk then leaves the page cache (:func:`sync_and_drop`).

    What the crash leaves is made readable again by :func:`~stereofas_ros.bag.repair.repair_bag`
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
        make_private(self._path)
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
            rihs01 = hash_from_msgdef(msgtype, msgdef)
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
                self._writer.write(conn, timestamp_ns, data)  # type: ignore[arg-type]  # bytearray ok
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
                sync_and_drop(fd)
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
                    sync_and_drop(fd)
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
                for mcap in self._path.glob('*.mcap'):
                    mcapchunks.write_summary_crc(mcap)
            except (WriterError, OSError) as exc:
                try:
                    self._writer.abort()
                except Exception:  # noqa: BLE001 - already failing, report the first error
                    pass
                raise BagError(f'expected to close {self._path}, got: {exc}') from None
            finally:
                make_private(self._path)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        # Close normally even on an error: the messages written so far stay readable.
        self.close()
