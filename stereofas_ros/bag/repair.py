"""Bag layout checks, the MCAP record reading they need, and repair after a crash.

A recorder killed mid-session leaves an MCAP file without its summary section and footer, and
the ``metadata.yaml`` that :class:`~stereofas_ros.bag.io.BagWriter` writes early and
refreshes while recording (storage, files, topics, custom data, counts so far).
:func:`repair_bag` scans the data section record by record (header, schemas, channels, chunks;
a truncated last record is dropped, the complete records of a truncated uncompressed chunk are
kept), writes a new complete MCAP next to the old one (``<name>.mcap.repaired``), keeps the
original as ``<name>.mcap.orig`` and swaps the new file in atomically, then rebuilds
``metadata.yaml`` with the real counts. Message records are copied byte for byte; chunks are
copied as they are (only their index is rebuilt) unless a chunk has to be cut. Nothing is ever
deleted. A complete bag is left untouched.

:func:`find_bag` resolves a bag path (folder, .mcap or .db3 file), :func:`check_bag` raises a
:class:`BagError` naming the file and the problem for anything a reader would choke on, and
:func:`mcap_topic_times` reads the per-topic first/last log times cheaply from the MCAP index.

No rclpy and no ``*_msgs`` here.
"""

from __future__ import annotations

import io
import os
import sqlite3
import struct
import zlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePath
from typing import Any, BinaryIO

import yaml

from stereofas_ros.contract import FILE_MODE
from stereofas_ros.errors import BagError
from stereofas_ros.files import atomic_write_text

MCAP_MAGIC = b'\x89MCAP0\r\n'
SQLITE_MAGIC = b'SQLite format 3\x00'
METADATA_YAML = 'metadata.yaml'
METADATA_KEY = 'rosbag2_bagfile_information'
ROSBAG2_METADATA_NAME = 'rosbag2'
STORAGE_SUFFIX = {'mcap': '.mcap', 'sqlite3': '.db3'}

OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_MESSAGE_INDEX = 0x07
OP_CHUNK_INDEX = 0x08
OP_ATTACHMENT = 0x09
OP_ATTACHMENT_INDEX = 0x0A
OP_STATISTICS = 0x0B
OP_METADATA = 0x0C
OP_METADATA_INDEX = 0x0D
OP_SUMMARY_OFFSET = 0x0E
OP_DATA_END = 0x0F
_SUMMARY_OPS = {OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT_INDEX, OP_STATISTICS,
                OP_METADATA_INDEX, OP_SUMMARY_OFFSET}
_FOOTER_LEN = 1 + 8 + 20 + 8  # footer record + closing magic
CHUNK_TARGET_BYTES = 1 << 20  # loose and salvaged records are regrouped into chunks this big
_REPAIR_HINT = 'run `stereofas bag repair {}` to rebuild it'

_U16 = struct.Struct('<H')
_U32 = struct.Struct('<I')
_U64 = struct.Struct('<Q')


# ------------------------------------------------------------------------ MCAP primitives

class _Corrupt(Exception):
    """A record that does not parse (internal; callers turn it into a report or BagError)."""


class _Cursor:
    """Read little-endian MCAP fields from a buffer; raises _Corrupt on an overrun."""

    __slots__ = ('data', 'pos', 'end')

    def __init__(self, data: bytes | memoryview, pos: int = 0, end: int | None = None) -> None:
        self.data = memoryview(data)
        self.pos = pos
        self.end = len(self.data) if end is None else end

    def take(self, n: int) -> memoryview:
        if n < 0 or self.pos + n > self.end:
            raise _Corrupt(f'expected {n} more bytes at {self.pos}, got {self.end - self.pos}')
        view = self.data[self.pos:self.pos + n]
        self.pos += n
        return view

    def u16(self) -> int:
        return _U16.unpack(self.take(2))[0]

    def u32(self) -> int:
        return _U32.unpack(self.take(4))[0]

    def u64(self) -> int:
        return _U64.unpack(self.take(8))[0]

    def string(self) -> str:
        try:
            return bytes(self.take(self.u32())).decode('utf-8')
        except UnicodeDecodeError as exc:
            raise _Corrupt(f'expected UTF-8 text, got {exc}') from None

    def blob32(self) -> memoryview:
        return self.take(self.u32())

    def str_map(self) -> dict[str, str]:
        sub = _Cursor(self.take(self.u32()))
        out: dict[str, str] = {}
        while sub.pos < sub.end:
            key = sub.string()
            out[key] = sub.string()
        return out


def _str(s: str) -> bytes:
    b = s.encode('utf-8')
    return _U32.pack(len(b)) + b


def _str_map(m: Mapping[str, str]) -> bytes:
    body = b''.join(_str(k) + _str(v) for k, v in m.items())
    return _U32.pack(len(body)) + body


def _record(op: int, body: bytes | memoryview) -> bytes:
    return bytes((op,)) + _U64.pack(len(body)) + bytes(body)


def _split_records(data: memoryview) -> tuple[list[tuple[int, int, int, int]], int]:
    """The complete records in ``data``: (op, start, body_start, end) each, and the offset
    where parsing stopped (``len(data)`` when everything parsed)."""
    out = []
    pos, n = 0, len(data)
    while pos + 9 <= n:
        op = data[pos]
        (length,) = _U64.unpack(data[pos + 1:pos + 9])
        end = pos + 9 + length
        if op == 0 or end > n:
            break
        out.append((op, pos, pos + 9, end))
        pos = end
    return out, pos


def _decompress(data: memoryview, compression: str, size: int) -> bytes:
    if compression == '':
        return bytes(data)
    try:
        if compression == 'zstd':
            try:
                from compression import zstd  # type: ignore[import-not-found]
            except ImportError:
                from backports import zstd  # type: ignore[import-not-found,no-redef]
            return zstd.decompress(bytes(data))
        if compression == 'lz4':
            from lz4.frame import decompress  # type: ignore[import-untyped]
            return decompress(bytes(data))
    except ImportError as exc:
        raise _Corrupt(f'expected a {compression} decompressor, got: {exc}') from None
    except Exception as exc:  # noqa: BLE001 - the decompressors raise their own error types
        raise _Corrupt(f'expected {compression} data, got: {exc}') from None
    raise _Corrupt(f'expected chunk compression "", zstd or lz4, got {compression!r}')


@dataclass(frozen=True)
class ChannelInfo:
    """One MCAP channel: its topic, message type (schema name), encoding and metadata."""

    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


@dataclass(frozen=True)
class SchemaInfo:
    id: int
    name: str
    encoding: str
    data: str


def _parse_schema(body: memoryview) -> SchemaInfo:
    c = _Cursor(body)
    sid = c.u16()
    name, encoding = c.string(), c.string()
    data = bytes(c.blob32()).decode('utf-8', errors='replace')
    if sid == 0:
        raise _Corrupt('expected a schema id > 0, got 0')
    return SchemaInfo(sid, name, encoding, data)


def _parse_channel(body: memoryview) -> ChannelInfo:
    c = _Cursor(body)
    cid, sid = c.u16(), c.u16()
    topic, encoding = c.string(), c.string()
    return ChannelInfo(cid, sid, topic, encoding, c.str_map())


# -------------------------------------------------------------------------- bag layout

@dataclass(frozen=True)
class BagLayout:
    """Where a bag's pieces are. ``folder`` is None for a bare .mcap/.db3 file; ``metadata``
    is the parsed ``rosbag2_bagfile_information`` mapping (None when missing or unreadable,
    ``metadata_problem`` then says why)."""

    path: Path
    folder: Path | None
    storage: str
    files: tuple[Path, ...]
    metadata: dict[str, Any] | None
    metadata_problem: str | None

    @property
    def metadata_path(self) -> Path | None:
        return None if self.folder is None else self.folder / METADATA_YAML


def _read_metadata(folder: Path) -> tuple[dict[str, Any] | None, str | None]:
    path = folder / METADATA_YAML
    if not path.exists():
        return None, 'is missing (the recording did not finish?)'
    try:
        doc = yaml.safe_load(path.read_text(encoding='utf-8'))
    except (OSError, UnicodeDecodeError) as exc:
        return None, f'is not readable: {exc}'
    except yaml.YAMLError as exc:
        return None, f'is not valid YAML: {str(exc).splitlines()[0]}'
    info = doc.get(METADATA_KEY) if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        return None, f'expected a {METADATA_KEY} mapping, got {type(info).__name__}'
    if info.get('storage_identifier') not in STORAGE_SUFFIX:
        return None, (f'expected storage_identifier mcap or sqlite3, got '
                      f'{info.get("storage_identifier")!r}')
    paths = info.get('relative_file_paths')
    if not isinstance(paths, list) or not all(isinstance(p, str) for p in paths):
        return None, f'expected a list of relative_file_paths, got {paths!r}'
    if not isinstance(info.get('topics_with_message_count', []), list):
        return None, 'expected a list of topics_with_message_count'
    return info, None


def find_bag(path: str | os.PathLike[str]) -> BagLayout:
    """Resolve a rosbag2 folder or a single .mcap/.db3 file into its pieces.

    Raises :class:`BagError` when the path does not exist or holds no storage file.
    """
    p = Path(path)
    if not p.exists():
        raise BagError(f'expected a bag at {p}, got no such file or folder')
    if p.is_file():
        storage = {v: k for k, v in STORAGE_SUFFIX.items()}.get(p.suffix)
        if storage is None:
            raise BagError(f'expected a rosbag2 folder, .mcap or .db3 file, got {p}')
        return BagLayout(p, None, storage, (p,), None, None)
    if not p.is_dir():
        raise BagError(f'expected a rosbag2 folder, .mcap or .db3 file, got {p}')
    meta, problem = _read_metadata(p)
    if meta is not None:
        files = tuple(p / PurePath(f).name for f in meta['relative_file_paths'])
        storage = str(meta['storage_identifier'])
        if not files:
            found = sorted(p.glob(f'*{STORAGE_SUFFIX[storage]}'))
            files = tuple(found)
        return BagLayout(p, p, storage, files, meta, None)
    found = {s: sorted(f for f in p.glob(f'*{suffix}') if f.is_file())
             for s, suffix in STORAGE_SUFFIX.items()}
    if found['mcap'] and found['sqlite3']:
        raise BagError(f'expected one storage format in {p}, got both .mcap and .db3 files'
                       f' and {METADATA_YAML} {problem}')
    storage = 'mcap' if found['mcap'] or not found['sqlite3'] else 'sqlite3'
    if not found[storage]:
        raise BagError(f'expected a rosbag2 folder ({METADATA_YAML} and .mcap or .db3 files)'
                       f' at {p}, got neither')
    return BagLayout(p, p, storage, tuple(found[storage]), None, problem)


def lock_for_writing(fd: int | None) -> None:
    """Mark an open file as being recorded: an exclusive advisory lock (flock) that the
    kernel drops when the writer closes it or dies, even by SIGKILL. No-op where flock is
    not available."""
    if fd is None:
        return
    try:
        import fcntl

        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except (ImportError, OSError):
        pass


def being_recorded(path: Path) -> bool:
    """Whether a live writer holds :func:`lock_for_writing` on ``path``."""
    try:
        import fcntl
    except ImportError:
        return False
    try:
        with open(path, 'rb') as f:
            try:
                fcntl.flock(f.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)
    except OSError:
        return False
    return False


def mcap_problem(path: Path) -> str | None:
    """What stops a reader from opening this MCAP file, or None when it looks complete (magic
    at both ends and a footer pointing into the file)."""
    problem = _mcap_problem(path)
    if problem is not None and being_recorded(path):
        return 'is being recorded right now (its MCAP footer comes when recording stops)'
    return problem


def _mcap_problem(path: Path) -> str | None:
    try:
        size = path.stat().st_size
        with open(path, 'rb') as f:
            head = f.read(8)
            if size >= _FOOTER_LEN + 8:
                f.seek(size - _FOOTER_LEN)
                tail = f.read(_FOOTER_LEN)
            else:
                tail = b''
    except OSError as exc:
        return f'is not readable: {exc}'
    if size == 0:
        return 'is empty (0 bytes)'
    if head != MCAP_MAGIC[:len(head)] or len(head) < 8:
        return 'is not an MCAP file (bad magic at the start)'
    if len(tail) != _FOOTER_LEN or tail[-8:] != MCAP_MAGIC or tail[0] != OP_FOOTER \
            or _U64.unpack(tail[1:9])[0] != 20:
        return ('has no MCAP footer (truncated, or the recorder stopped without closing'
                ' the file)')
    summary_start = _U64.unpack(tail[9:17])[0]
    if summary_start and not 8 <= summary_start <= size - _FOOTER_LEN:
        return f'has an MCAP footer pointing outside the file (summary at {summary_start})'
    return None


def sqlite_problem(path: Path) -> str | None:
    try:
        with open(path, 'rb') as f:
            head = f.read(16)
    except OSError as exc:
        return f'is not readable: {exc}'
    if not head:
        return 'is empty (0 bytes)'
    if head != SQLITE_MAGIC:
        return 'is not an SQLite database (bad header)'
    return None


def check_bag(path: str | os.PathLike[str]) -> BagLayout:
    """The layout of a bag that readers can open; else a :class:`BagError` naming the file
    and the problem (and ``stereofas bag repair`` where a repair can help)."""
    layout = find_bag(path)
    if layout.folder is not None and layout.metadata is None:
        hint = _REPAIR_HINT.format(layout.folder)
        raise BagError(f'{layout.metadata_path} {layout.metadata_problem}; {hint}')
    for f in layout.files:
        if not f.is_file():
            raise BagError(f'{f}: expected the storage file listed in {METADATA_YAML}, got'
                           ' no such file')
        if layout.storage == 'mcap':
            problem = mcap_problem(f)
            if problem:
                repairable = 'no MCAP footer' in problem
                hint = f'; {_REPAIR_HINT.format(layout.path)}' if repairable else ''
                raise BagError(f'{f} {problem}{hint}')
        else:
            problem = sqlite_problem(f)
            if problem:
                raise BagError(f'{f} {problem}')
    return layout


# ------------------------------------------------------------------- MCAP index reading

def _read_summary(f: BinaryIO, size: int) -> tuple[dict[int, ChannelInfo], list[Any],
                                                   dict[int, int]]:
    """Channels, chunk indexes (start, end, message_index_offsets) and per-channel message
    counts from a complete MCAP's summary section."""
    f.seek(size - _FOOTER_LEN)
    tail = f.read(_FOOTER_LEN)
    summary_start = _U64.unpack(tail[9:17])[0]
    if not summary_start:
        raise _Corrupt('expected a summary section, got none')
    f.seek(summary_start)
    data = memoryview(f.read(size - _FOOTER_LEN - summary_start))
    channels: dict[int, ChannelInfo] = {}
    chunks: list[tuple[int, int, dict[int, int]]] = []
    counts: dict[int, int] = {}
    for op, _, body_start, end in _split_records(data)[0]:
        body = data[body_start:end]
        if op == OP_CHANNEL:
            ch = _parse_channel(body)
            channels[ch.id] = ch
        elif op == OP_CHUNK_INDEX:
            c = _Cursor(body)
            start, stop = c.u64(), c.u64()
            c.take(16)  # chunk offset and length
            sub = _Cursor(c.take(c.u32()))
            offsets = {}
            while sub.pos < sub.end:
                cid = sub.u16()
                offsets[cid] = sub.u64()
            chunks.append((start, stop, offsets))
        elif op == OP_STATISTICS:
            c = _Cursor(body)
            c.take(42)
            sub = _Cursor(c.take(c.u32()))
            while sub.pos < sub.end:
                cid = sub.u16()
                counts[cid] = sub.u64()
    return channels, chunks, counts


def _index_times(f: BinaryIO, offset: int) -> list[int]:
    f.seek(offset)
    head = f.read(9)
    if len(head) != 9 or head[0] != OP_MESSAGE_INDEX:
        raise _Corrupt(f'expected a message index at {offset}')
    c = _Cursor(f.read(_U64.unpack(head[1:9])[0]))
    c.u16()
    entries = c.take(c.u32())
    return [_U64.unpack_from(entries, i)[0] for i in range(0, len(entries), 16)]


def mcap_topic_times(path: str | os.PathLike[str]) -> dict[str, tuple[int, int | None,
                                                                      int | None]]:
    """topic -> (count, first log time, last log time) from a complete MCAP's index.

    Reads only the summary and, per channel, the message indexes of the chunks that can hold
    its first and last message. Raises :class:`BagError` for a file without a usable index.
    """
    p = Path(path)
    try:
        size = p.stat().st_size
        with open(p, 'rb') as f:
            channels, chunks, counts = _read_summary(f, size)
            out: dict[str, tuple[int, int | None, int | None]] = {}
            for cid, ch in channels.items():
                first: int | None = None
                last: int | None = None
                mine = [c for c in chunks if cid in c[2]]
                for start, _, offsets in sorted(mine, key=lambda c: c[0]):
                    if first is not None and start > first:
                        break
                    times = _index_times(f, offsets[cid])
                    if times:
                        first = min(times) if first is None else min(first, *times)
                for _, stop, offsets in sorted(mine, key=lambda c: -c[1]):
                    if last is not None and stop < last:
                        break
                    times = _index_times(f, offsets[cid])
                    if times:
                        last = max(times) if last is None else max(last, *times)
                n, f0, f1 = out.get(ch.topic, (0, None, None))
                out[ch.topic] = (
                    n + counts.get(cid, 0),
                    first if f0 is None else (f0 if first is None else min(f0, first)),
                    last if f1 is None else (f1 if last is None else max(f1, last)),
                )
            return out
    except (OSError, _Corrupt, struct.error) as exc:
        raise BagError(f'{p}: expected a readable MCAP index, got: {exc}') from None


def sqlite_topic_times(path: str | os.PathLike[str]) -> dict[str, tuple[int, int | None,
                                                                        int | None]]:
    """topic -> (count, first, last) timestamps from a rosbag2 .db3 (read only)."""
    p = Path(path)
    try:
        con = sqlite3.connect(f'{p.resolve().as_uri()}?immutable=1', uri=True)
        try:
            rows = con.execute(
                'SELECT topics.name, COUNT(messages.id), MIN(messages.timestamp),'
                ' MAX(messages.timestamp) FROM topics LEFT JOIN messages'
                ' ON topics.id = messages.topic_id GROUP BY topics.id').fetchall()
        finally:
            con.close()
    except sqlite3.Error as exc:
        raise BagError(f'{p}: expected a rosbag2 SQLite database, got: {exc}') from None
    out: dict[str, tuple[int, int | None, int | None]] = {}
    for name, n, first, last in rows:
        c0, f0, l0 = out.get(name, (0, None, None))
        out[name] = (c0 + int(n), first if f0 is None else min(f0, first or f0),
                     last if l0 is None else max(l0, last or l0))
    return out


# ------------------------------------------------------------------ rosbag2 metadata.yaml

@dataclass(frozen=True)
class FileStats:
    """One storage file's messages: count and first/last timestamps (None when empty)."""

    name: str
    message_count: int
    start_ns: int | None
    end_ns: int | None


def topic_entry(name: str, msgtype: str, message_count: int, *,
                serialization_format: str = 'cdr', offered_qos_profiles: Any = None,
                type_description_hash: str = '') -> dict[str, Any]:
    """One ``topics_with_message_count`` item of metadata.yaml."""
    return {
        'topic_metadata': {
            'name': name,
            'type': msgtype,
            'serialization_format': serialization_format,
            'offered_qos_profiles': offered_qos_profiles if offered_qos_profiles is not None
            else [],
            'type_description_hash': type_description_hash,
        },
        'message_count': int(message_count),
    }


def rosbag2_metadata(storage: str, files: Sequence[FileStats],
                     topics: Sequence[Mapping[str, Any]], *,
                     custom_data: Mapping[str, str] | None = None, version: int = 9,
                     ros_distro: str = 'rosbags', compression_format: str = '',
                     compression_mode: str = '') -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping as ``ros2 bag`` and rosbags read it.

    ``topics``: items from :func:`topic_entry`. Empty bags get start 0 and duration 0.
    """
    starts = [f.start_ns for f in files if f.start_ns is not None]
    ends = [f.end_ns for f in files if f.end_ns is not None]
    start = min(starts) if starts else 0
    duration = max(0, max(ends) - start) if ends else 0

    def span(f: FileStats) -> tuple[int, int]:
        if f.start_ns is None or f.end_ns is None:
            return 0, 0
        return f.start_ns, max(0, f.end_ns - f.start_ns)

    return {
        'version': int(version),
        'storage_identifier': storage,
        'relative_file_paths': [f.name for f in files],
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': sum(f.message_count for f in files),
        'topics_with_message_count': [dict(t) for t in topics],
        'compression_format': compression_format,
        'compression_mode': compression_mode,
        'files': [{'path': f.name,
                   'starting_time': {'nanoseconds_since_epoch': span(f)[0]},
                   'duration': {'nanoseconds': span(f)[1]},
                   'message_count': f.message_count} for f in files],
        'custom_data': dict(custom_data) if custom_data else None,
        'ros_distro': ros_distro,
    }


def metadata_yaml_text(info: Mapping[str, Any]) -> str:
    return yaml.safe_dump({METADATA_KEY: dict(info)}, sort_keys=False,
                          default_flow_style=False, allow_unicode=True)


def write_metadata_yaml(folder: str | os.PathLike[str], info: Mapping[str, Any]) -> Path:
    """Write ``folder/metadata.yaml`` atomically (temporary file + rename), mode 0600."""
    try:
        return atomic_write_text(Path(folder) / METADATA_YAML, metadata_yaml_text(info),
                                 mode=FILE_MODE, backup=False)
    except OSError as exc:
        raise BagError(f'expected to write {Path(folder) / METADATA_YAML}, got: {exc}') \
            from None


# ------------------------------------------------------------------------- MCAP rebuild

@dataclass
class McapScan:
    """What a rebuild found in (and kept from) one MCAP file."""

    path: Path
    profile: str = ''
    schemas: dict[int, SchemaInfo] = field(default_factory=dict)
    channels: dict[int, ChannelInfo] = field(default_factory=dict)
    channel_counts: dict[int, int] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int | None = None
    chunks_copied: int = 0
    chunks_written: int = 0
    salvaged_messages: int = 0
    dropped_messages: int = 0
    dropped_bytes: int = 0
    complete_data_section: bool = False
    rosbag2_metadata: dict[str, Any] | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def message_count(self) -> int:
        return sum(self.channel_counts.values())

    def topic_counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for cid, ch in self.channels.items():
            out[ch.topic] = out.get(ch.topic, 0) + self.channel_counts.get(cid, 0)
        return out


class _McapRebuilder:
    """Stream the complete records of a damaged MCAP into a new, indexed one."""

    def __init__(self, src: Path, out: BinaryIO) -> None:
        self.scan = McapScan(src)
        self.out = out
        self.pos = 0
        self.schema_bodies: dict[int, bytes] = {}
        self.channel_bodies: dict[int, bytes] = {}
        self.chunk_indexes: list[bytes] = []
        self.attachment_indexes: list[bytes] = []
        self.metadata_indexes: list[bytes] = []
        self.loose = io.BytesIO()
        self.loose_index: dict[int, list[tuple[int, int]]] = {}
        self.loose_times: list[int] = []

    # -- output --------------------------------------------------------------------------

    def _write(self, data: bytes) -> int:
        start = self.pos
        self.out.write(data)
        self.pos += len(data)
        return start

    def _emit_chunk(self, start: int, end: int, usize: int, crc: int, compression: str,
                    compressed: bytes | memoryview,
                    index: Mapping[int, list[tuple[int, int]]]) -> None:
        body = (_U64.pack(start) + _U64.pack(end) + _U64.pack(usize) + _U32.pack(crc)
                + _str(compression) + _U64.pack(len(compressed)))
        chunk_start = self._write(bytes((OP_CHUNK,)) + _U64.pack(len(body) + len(compressed))
                                  + body)
        self._write(bytes(compressed))
        chunk_end = self.pos
        offsets = []
        for cid in sorted(index):
            entries = sorted(index[cid])
            rec = _U16.pack(cid) + _U32.pack(16 * len(entries)) + b''.join(
                _U64.pack(t) + _U64.pack(o) for t, o in entries)
            offsets.append((cid, self._write(_record(OP_MESSAGE_INDEX, rec))))
        self.chunk_indexes.append(
            _U64.pack(start) + _U64.pack(end) + _U64.pack(chunk_start)
            + _U64.pack(chunk_end - chunk_start) + _U32.pack(10 * len(offsets))
            + b''.join(_U16.pack(c) + _U64.pack(o) for c, o in offsets)
            + _U64.pack(self.pos - chunk_end) + _str(compression)
            + _U64.pack(len(compressed)) + _U64.pack(usize))
        self.scan.chunks_written += 1

    def _flush_loose(self) -> None:
        if not self.loose.tell():
            return
        data = self.loose.getvalue()
        times = self.loose_times
        self._emit_chunk(min(times) if times else 0, max(times) if times else 0, len(data),
                         zlib.crc32(data), '', data, self.loose_index)
        self.loose = io.BytesIO()
        self.loose_index = {}
        self.loose_times = []

    # -- records -------------------------------------------------------------------------

    def _count(self, cid: int, log_time: int) -> None:
        s = self.scan
        s.channel_counts[cid] = s.channel_counts.get(cid, 0) + 1
        s.start_ns = log_time if s.start_ns is None else min(s.start_ns, log_time)
        s.end_ns = log_time if s.end_ns is None else max(s.end_ns, log_time)

    def _register(self, op: int, body: memoryview) -> tuple[int, int] | None:
        """Check one schema/channel/message record (others pass). Returns (channel, log
        time) for a message; raises _Corrupt for a record that must be dropped."""
        if op == OP_SCHEMA:
            schema = _parse_schema(body)
            self.scan.schemas.setdefault(schema.id, schema)
            self.schema_bodies.setdefault(schema.id, bytes(body))
        elif op == OP_CHANNEL:
            ch = _parse_channel(body)
            if ch.schema_id and ch.schema_id not in self.scan.schemas:
                raise _Corrupt(f'channel {ch.id} ({ch.topic}) refers to unknown schema'
                               f' {ch.schema_id}')
            self.scan.channels.setdefault(ch.id, ch)
            self.channel_bodies.setdefault(ch.id, bytes(body))
        elif op == OP_MESSAGE:
            c = _Cursor(body)
            cid, _, log_time = c.u16(), c.u32(), c.u64()
            c.u64()
            if cid not in self.scan.channels:
                raise _Corrupt(f'message on unknown channel {cid}')
            return cid, log_time
        return None

    def _add_loose(self, op: int, raw: memoryview, body: memoryview) -> bool:
        """Queue one top-level or salvaged record for a regrouped chunk; False if dropped."""
        try:
            msg = self._register(op, body)
        except (_Corrupt, struct.error):
            if op == OP_MESSAGE:
                self.scan.dropped_messages += 1
            return False
        if op not in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE):
            return True  # other records inside chunks carry nothing readers need
        if msg is not None:
            cid, log_time = msg
            self.loose_index.setdefault(cid, []).append((log_time, self.loose.tell()))
            self.loose_times.append(log_time)
            self._count(cid, log_time)
        self.loose.write(bytes(raw))
        if self.loose.tell() >= CHUNK_TARGET_BYTES:
            self._flush_loose()
        return True

    def _chunk(self, body: memoryview, truncated: bool, offset: int) -> None:
        c = _Cursor(body)
        try:
            c.take(16)  # message start/end times: recomputed from the messages
            usize, crc = c.u64(), c.u32()
            compression = c.string()
            clen = c.u64()
        except _Corrupt:
            self.scan.notes.append(f'chunk at offset {offset}: header cut off, dropped')
            return
        compressed = body[c.pos:c.pos + clen]
        if truncated:
            if compression:
                self.scan.notes.append(
                    f'chunk at offset {offset}: {compression} data cut off, dropped')
                return
            data = compressed
        else:
            if len(compressed) != clen:
                self.scan.notes.append(f'chunk at offset {offset}: length mismatch, dropped')
                return
            try:
                raw = _decompress(compressed, compression, usize)
                if len(raw) != usize:
                    raise _Corrupt(f'expected {usize} bytes, got {len(raw)}')
                if crc and zlib.crc32(raw) != crc:
                    raise _Corrupt('CRC mismatch')
            except _Corrupt as exc:
                self.scan.notes.append(f'chunk at offset {offset}: {exc}; dropped')
                return
            data = memoryview(raw)
        records, stop = _split_records(data)
        clean = not truncated and stop == len(data)
        if clean:
            # Copy the chunk as it is if every record in it checks out.
            saved = (dict(self.scan.schemas), dict(self.scan.channels),
                     dict(self.schema_bodies), dict(self.channel_bodies))
            index: dict[int, list[tuple[int, int]]] = {}
            msgs: list[tuple[int, int]] = []
            try:
                for op, start, body_start, end in records:
                    msg = self._register(op, data[body_start:end])
                    if msg is not None:
                        index.setdefault(msg[0], []).append((msg[1], start))
                        msgs.append(msg)
            except (_Corrupt, struct.error):
                clean = False
                (self.scan.schemas, self.scan.channels, self.schema_bodies,
                 self.channel_bodies) = saved
            if clean:
                self._flush_loose()
                for cid, t in msgs:
                    self._count(cid, t)
                times = [t for _, t in msgs]
                self._emit_chunk(min(times) if times else 0, max(times) if times else 0,
                                 usize, crc, compression, compressed, index)
                self.scan.chunks_copied += 1
                return
        kept = 0
        for op, start, body_start, end in records:
            if self._add_loose(op, data[start:end], data[body_start:end]) and op == OP_MESSAGE:
                kept += 1
        self.scan.salvaged_messages += kept
        what = 'cut off' if truncated or stop != len(data) else 'with bad records'
        self.scan.notes.append(f'chunk at offset {offset} {what}: kept its {kept} complete'
                               ' messages')

    def run(self, f: BinaryIO, size: int) -> None:
        s = self.scan
        if f.read(8) != MCAP_MAGIC:
            raise _Corrupt('is not an MCAP file (bad magic at the start)')
        head = f.read(9)
        if len(head) != 9 or head[0] != OP_HEADER:
            raise _Corrupt('has no MCAP header record')
        hlen = _U64.unpack(head[1:9])[0]
        if hlen > size - 17:
            raise _Corrupt('has a cut-off MCAP header record')
        hbody = f.read(hlen)
        c = _Cursor(hbody)
        s.profile = c.string()
        library = c.string()
        self._write(MCAP_MAGIC)
        self._write(_record(OP_HEADER, _str(s.profile) + _str(library)))
        pos = 17 + hlen
        while True:
            if pos + 9 > size:
                if pos < size:
                    s.dropped_bytes += size - pos
                    s.notes.append(f'{size - pos} bytes of a cut-off record at offset {pos}'
                                   ' dropped')
                break
            f.seek(pos)
            head = f.read(9)
            op, length = head[0], _U64.unpack(head[1:9])[0]
            body_start = pos + 9
            if op in (OP_DATA_END, OP_FOOTER):
                s.complete_data_section = op == OP_DATA_END
                break
            if op == OP_HEADER or op == 0 or 0x10 <= op < 0x80:
                s.dropped_bytes += size - pos
                s.notes.append(f'invalid record (opcode 0x{op:02x}) at offset {pos}: the'
                               f' {size - pos} bytes from there on were not recovered')
                break
            if length > size - body_start:
                avail = size - body_start
                if op == OP_CHUNK:
                    self._chunk(memoryview(f.read(avail)), True, pos)
                else:
                    s.notes.append(f'record (opcode 0x{op:02x}) at offset {pos} cut off,'
                                   ' dropped')
                s.dropped_bytes += size - pos
                break
            if op in _SUMMARY_OPS:
                pos = body_start + length
                continue
            body = memoryview(f.read(length))
            raw = memoryview(head + bytes(body)) if op != OP_CHUNK else body
            if op in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE):
                if not self._add_loose(op, raw, body):
                    s.notes.append(f'record (opcode 0x{op:02x}) at offset {pos} invalid,'
                                   ' dropped')
            elif op == OP_CHUNK:
                self._chunk(body, False, pos)
            elif op == OP_METADATA:
                self._metadata(raw, body, pos)
            elif op == OP_ATTACHMENT:
                self._attachment(raw, body, pos)
            else:  # a custom record (0x80-0xff): keep it where it was
                self._flush_loose()
                self._write(bytes(raw))
            pos = body_start + length
        self._flush_loose()

    def _metadata(self, raw: memoryview, body: memoryview, pos: int) -> None:
        try:
            c = _Cursor(body)
            name = c.string()
            values = c.str_map()
        except _Corrupt:
            self.scan.notes.append(f'metadata record at offset {pos} invalid, dropped')
            return
        if name == ROSBAG2_METADATA_NAME:  # rebuilt at the end
            try:
                doc = yaml.safe_load(values.get('serialized_metadata', ''))
                if isinstance(doc, dict):
                    self.scan.rosbag2_metadata = doc
            except yaml.YAMLError:
                pass
            return
        self._flush_loose()
        start = self._write(bytes(raw))
        self.metadata_indexes.append(_U64.pack(start) + _U64.pack(len(raw)) + _str(name))

    def _attachment(self, raw: memoryview, body: memoryview, pos: int) -> None:
        try:
            c = _Cursor(body)
            log_time, create_time = c.u64(), c.u64()
            name, media_type = c.string(), c.string()
            size = c.u64()
            c.take(size)
        except _Corrupt:
            self.scan.notes.append(f'attachment at offset {pos} invalid, dropped')
            return
        self._flush_loose()
        start = self._write(bytes(raw))
        self.attachment_indexes.append(
            _U64.pack(start) + _U64.pack(len(raw)) + _U64.pack(log_time)
            + _U64.pack(create_time) + _U64.pack(size) + _str(name) + _str(media_type))

    def finish(self, serialized_metadata: str | None) -> None:
        """Write the rosbag2 metadata record, DataEnd, the summary section and the footer."""
        if serialized_metadata is not None:
            rec = _record(OP_METADATA, _str(ROSBAG2_METADATA_NAME)
                          + _str_map({'serialized_metadata': serialized_metadata}))
            start = self._write(rec)
            self.metadata_indexes.append(_U64.pack(start) + _U64.pack(len(rec))
                                         + _str(ROSBAG2_METADATA_NAME))
        self._write(_record(OP_DATA_END, _U32.pack(0)))
        summary_start = self.pos
        buf = io.BytesIO()
        groups = []

        def group(op: int, bodies: Iterable[bytes]) -> None:
            start = buf.tell()
            for b in bodies:
                buf.write(_record(op, b))
            if buf.tell() > start:
                groups.append((op, summary_start + start, buf.tell() - start))

        s = self.scan
        group(OP_SCHEMA, [self.schema_bodies[k] for k in sorted(self.schema_bodies)])
        group(OP_CHANNEL, [self.channel_bodies[k] for k in sorted(self.channel_bodies)])
        group(OP_CHUNK_INDEX, self.chunk_indexes)
        group(OP_ATTACHMENT_INDEX, self.attachment_indexes)
        group(OP_METADATA_INDEX, self.metadata_indexes)
        counts = sorted(s.channel_counts.items())
        group(OP_STATISTICS, [
            _U64.pack(s.message_count) + _U16.pack(len(self.schema_bodies))
            + _U32.pack(len(self.channel_bodies)) + _U32.pack(len(self.attachment_indexes))
            + _U32.pack(len(self.metadata_indexes)) + _U32.pack(s.chunks_written)
            + _U64.pack(s.start_ns or 0) + _U64.pack(s.end_ns or 0)
            + _U32.pack(10 * len(counts))
            + b''.join(_U16.pack(k) + _U64.pack(v) for k, v in counts)])
        offsets_start = summary_start + buf.tell()
        for op, start, length in groups:
            buf.write(_record(OP_SUMMARY_OFFSET, bytes((op,)) + _U64.pack(start)
                              + _U64.pack(length)))
        footer = bytes((OP_FOOTER,)) + _U64.pack(20) + _U64.pack(summary_start) \
            + _U64.pack(offsets_start)
        crc = zlib.crc32(buf.getvalue() + footer)
        self._write(buf.getvalue() + footer + _U32.pack(crc) + MCAP_MAGIC)


def rebuild_mcap(src: str | os.PathLike[str], dst: str | os.PathLike[str],
                 serialized_metadata: Callable[[McapScan], str | None] | None = None
                 ) -> McapScan:
    """Write the complete records of MCAP ``src`` into a new, complete MCAP ``dst``.

    ``serialized_metadata(scan)`` gives the text of the ``rosbag2`` metadata record (None: no
    record). ``dst`` is created with mode 0600 and must not exist. Raises :class:`BagError`
    when ``src`` is not an MCAP file at all.
    """
    src, dst = Path(src), Path(dst)
    try:
        size = src.stat().st_size
        fd = os.open(dst, os.O_WRONLY | os.O_CREAT | os.O_EXCL, FILE_MODE)
    except OSError as exc:
        raise BagError(f'expected to read {src} and create {dst}, got: {exc}') from None
    ok = False
    try:
        with open(src, 'rb') as f, os.fdopen(fd, 'wb') as out:
            rb = _McapRebuilder(src, out)
            try:
                rb.run(f, size)
            except (_Corrupt, struct.error) as exc:
                raise BagError(f'{src} {exc}') from None
            rb.finish(serialized_metadata(rb.scan) if serialized_metadata else None)
            out.flush()
            os.fsync(out.fileno())
        ok = True
    except OSError as exc:
        raise BagError(f'expected to rebuild {src} into {dst}, got: {exc}') from None
    finally:
        if not ok and dst.exists():
            dst.unlink()  # our own partial output, never the source
    return rb.scan


# ----------------------------------------------------------------------------- repair

@dataclass(frozen=True)
class RepairReport:
    """What :func:`repair_bag` did. ``action``: 'none', 'metadata' (metadata.yaml rebuilt) or
    'rebuilt' (MCAP files rebuilt too). ``backups``: the originals kept (``*.orig``)."""

    path: Path
    action: str
    storage: str
    topics: dict[str, int]
    message_count: int
    start_ns: int | None
    end_ns: int | None
    rebuilt: tuple[Path, ...] = ()
    backups: tuple[Path, ...] = ()
    notes: tuple[str, ...] = ()

    @property
    def changed(self) -> bool:
        return self.action != 'none'

    def summary(self) -> str:
        if self.action == 'none':
            head = f'{self.path}: nothing to repair ({self.message_count} messages,' \
                f' {len(self.topics)} topics)'
        else:
            what = ('rebuilt ' + ', '.join(p.name for p in self.rebuilt) + ' and metadata.yaml'
                    if self.rebuilt else 'rebuilt metadata.yaml')
            head = f'{self.path}: {what}; {self.message_count} messages on' \
                f' {len(self.topics)} topics'
            if self.start_ns is not None and self.end_ns is not None:
                head += f', {(self.end_ns - self.start_ns) / 1e9:.3f} s'
        lines = [head]
        lines += [f'  {t}: {n}' for t, n in sorted(self.topics.items())]
        lines += [f'  kept the original as {b}' for b in self.backups]
        lines += [f'  note: {n}' for n in self.notes]
        return '\n'.join(lines)


def _free_name(path: Path, suffix: str) -> Path:
    candidate = path.with_name(path.name + suffix)
    i = 2
    while candidate.exists():
        candidate = path.with_name(f'{path.name}{suffix}{i}')
        i += 1
    return candidate


def _swap_in(original: Path, repaired: Path) -> Path:
    """Keep ``original`` as ``<name>.orig`` and atomically put ``repaired`` in its place."""
    backup = _free_name(original, '.orig')
    try:
        try:
            os.link(original, backup)  # so that the name never points at nothing
        except OSError:  # no hard links here: a moment without the file
            os.rename(original, backup)
        os.replace(repaired, original)
        os.chmod(backup, FILE_MODE)
        _fsync_dir(original.parent)
    except OSError as exc:
        raise BagError(f'expected to replace {original} by {repaired} (keeping {backup}),'
                       f' got: {exc}') from None
    return backup


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _qos_from_channel(ch: ChannelInfo, version: int) -> Any:
    text = ch.metadata.get('offered_qos_profiles', '')
    if version < 9:
        return text
    try:
        value = yaml.safe_load(text) if text else []
    except yaml.YAMLError:
        return []
    return value if isinstance(value, list) else []


def _hash_for(schema: SchemaInfo | None, msgtype: str) -> str:
    if schema is None or not schema.data:
        return ''
    from stereofas_ros.bag.io import _hash_from_msgdef

    try:
        return _hash_from_msgdef(msgtype, schema.data)
    except BagError:
        return ''


def _old_topics(meta: Mapping[str, Any] | None) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for t in (meta or {}).get('topics_with_message_count') or []:
        tm = t.get('topic_metadata') if isinstance(t, dict) else None
        if isinstance(tm, dict) and isinstance(tm.get('name'), str):
            out[tm['name']] = tm
    return out


def _mcap_complete_stats(path: Path) -> McapScan:
    """Topics and counts of a complete MCAP, read through rosbags (its summary)."""
    from rosbags.rosbag2.storage_mcap import McapReader

    scan = McapScan(path, complete_data_section=True)
    reader = McapReader(path)
    try:
        reader.open()
    except Exception as exc:  # noqa: BLE001 - rosbags raises several error types
        raise _Corrupt(str(exc)) from None
    try:
        for sid, s in reader.schemas.items():
            scan.schemas[sid] = SchemaInfo(sid, s.name, s.encoding, s.data)
        schema_ids = {s.name: sid for sid, s in reader.schemas.items()}
        for cid, ch in reader.channels.items():
            meta: dict[str, str] = {}
            c = _Cursor(ch.metadata)
            while c.pos < c.end:
                k = c.string()
                meta[k] = c.string()
            scan.channels[cid] = ChannelInfo(cid, schema_ids.get(ch.schema, 0), ch.topic,
                                             ch.message_encoding, meta)
        stats = reader.statistics
        if stats is None:
            raise _Corrupt('expected MCAP statistics, got none')
        scan.channel_counts = {cid: int(n) for cid, n in stats.channel_message_counts.items()}
        if stats.message_count:
            scan.start_ns, scan.end_ns = stats.start_time, stats.end_time
    finally:
        reader.close()
    scan.rosbag2_metadata = _mcap_rosbag2_metadata(path)
    return scan


def _mcap_rosbag2_metadata(path: Path) -> dict[str, Any] | None:
    """The ``rosbag2`` metadata record of a complete MCAP (found through its summary)."""
    try:
        size = path.stat().st_size
        with open(path, 'rb') as f:
            f.seek(size - _FOOTER_LEN)
            summary_start = _U64.unpack(f.read(_FOOTER_LEN)[9:17])[0]
            if not summary_start:
                return None
            f.seek(summary_start)
            data = memoryview(f.read(size - _FOOTER_LEN - summary_start))
            for op, _, body_start, end in _split_records(data)[0]:
                if op != OP_METADATA_INDEX:
                    continue
                c = _Cursor(data[body_start:end])
                offset, length, name = c.u64(), c.u64(), c.string()
                if name != ROSBAG2_METADATA_NAME or length < 9:
                    continue
                f.seek(offset + 9)
                c = _Cursor(f.read(length - 9))
                c.string()
                doc = yaml.safe_load(c.str_map().get('serialized_metadata', ''))
                return doc if isinstance(doc, dict) else None
    except (OSError, _Corrupt, struct.error, yaml.YAMLError):
        return None
    return None


def _topics_from_scans(scans: Sequence[McapScan], old: Mapping[str, Any] | None,
                       version: int) -> list[dict[str, Any]]:
    old_topics = _old_topics(old)
    entries: dict[str, dict[str, Any]] = {}
    for scan in scans:
        for cid, ch in sorted(scan.channels.items()):
            schema = scan.schemas.get(ch.schema_id)
            msgtype = schema.name if schema else ''
            n = scan.channel_counts.get(cid, 0)
            if ch.topic in entries:
                entries[ch.topic]['message_count'] += n
                continue
            prev = old_topics.get(ch.topic)
            if prev is not None and prev.get('type') == msgtype:
                entry = {'topic_metadata': dict(prev), 'message_count': n}
            else:
                entry = topic_entry(
                    ch.topic, msgtype, n, serialization_format=ch.message_encoding,
                    offered_qos_profiles=_qos_from_channel(ch, version),
                    type_description_hash=_hash_for(schema, msgtype))
            entries[ch.topic] = entry
    return list(entries.values())


def _metadata_agrees(meta: Mapping[str, Any] | None, layout: BagLayout,
                     counts: Mapping[str, int]) -> bool:
    if meta is None:
        return False
    names = [PurePath(p).name for p in meta.get('relative_file_paths', [])]
    if names != [f.name for f in layout.files]:
        return False
    try:
        stored = {t['topic_metadata']['name']: int(t['message_count'])
                  for t in meta.get('topics_with_message_count') or []}
        total = int(meta.get('message_count', -1))
        int(meta['duration']['nanoseconds'])
        int(meta['starting_time']['nanoseconds_since_epoch'])
    except (KeyError, TypeError, ValueError):
        return False
    return stored == dict(counts) and total == sum(counts.values())


def _sqlite_scan(path: Path, old: Mapping[str, Any] | None,
                 version: int) -> tuple[list[dict[str, Any]], FileStats]:
    """Topics and counts of a rosbag2 .db3. Opened read-write so that SQLite itself can roll
    back a transaction a crash left half-done (its journal); nothing else is changed."""
    try:
        con = sqlite3.connect(f'{path.resolve().as_uri()}?mode=rw', uri=True)
    except sqlite3.Error as exc:
        raise BagError(f'{path}: expected a rosbag2 SQLite database, got: {exc}') from None
    try:
        cols = {r[1] for r in con.execute('PRAGMA table_info(topics)')}
        if not {'id', 'name', 'type', 'serialization_format'} <= cols:
            raise BagError(f'{path}: expected a rosbag2 topics table, got columns'
                           f' {sorted(cols)}')
        qos_col = 'offered_qos_profiles' if 'offered_qos_profiles' in cols else "''"
        hash_col = 'type_description_hash' if 'type_description_hash' in cols else "''"
        rows = con.execute(
            f'SELECT topics.name, topics.type, topics.serialization_format, {qos_col},'
            f' {hash_col}, COUNT(messages.id) FROM topics LEFT JOIN messages'
            ' ON topics.id = messages.topic_id GROUP BY topics.id ORDER BY topics.id'
        ).fetchall()
        first, last, total = con.execute(
            'SELECT MIN(timestamp), MAX(timestamp), COUNT(*) FROM messages').fetchone()
    except sqlite3.Error as exc:
        raise BagError(f'{path}: expected a readable rosbag2 SQLite database, got: {exc}') \
            from None
    finally:
        con.close()
    old_topics = _old_topics(old)
    topics = []
    for name, msgtype, fmt, qos, digest, n in rows:
        prev = old_topics.get(name)
        if prev is not None and prev.get('type') == msgtype:
            topics.append({'topic_metadata': dict(prev), 'message_count': int(n)})
            continue
        qos_value: Any = qos or ''
        if version >= 9:
            try:
                qos_value = yaml.safe_load(qos) if qos else []
            except yaml.YAMLError:
                qos_value = []
        topics.append(topic_entry(name, msgtype, int(n), serialization_format=fmt,
                                  offered_qos_profiles=qos_value,
                                  type_description_hash=digest or ''))
    return topics, FileStats(path.name, int(total), first, last)


def repair_bag(path: str | os.PathLike[str]) -> RepairReport:
    """Make a bag readable again after a crash; a complete bag is left as it is.

    For each MCAP file without a footer (or with a summary that does not read): rebuild it
    from its complete records (see the module docstring), keep the original as
    ``<name>.mcap.orig``. Then rebuild ``metadata.yaml`` from the files (real per-topic
    counts, start time, duration), keeping the custom data and topic metadata (QoS, type
    hashes) of the one written while recording. SQLite bags get their metadata.yaml rebuilt
    from the database. Raises :class:`BagError` when there is nothing readable to rebuild
    from.
    """
    layout = find_bag(path)
    folder = layout.folder
    old = layout.metadata
    if old is None and folder is not None and (folder / METADATA_YAML).exists():
        try:  # unusable as metadata, but its custom data may still be there
            doc = yaml.safe_load((folder / METADATA_YAML).read_text(encoding='utf-8'))
            cand = doc.get(METADATA_KEY) if isinstance(doc, dict) else None
            old = cand if isinstance(cand, dict) else None
        except (OSError, UnicodeDecodeError, yaml.YAMLError):
            old = None
    try:
        version = int((old or {}).get('version', 9))
    except (TypeError, ValueError):
        version = 9
    notes: list[str] = []
    if folder is not None:
        stale = [*folder.glob(f'.{METADATA_YAML}.*.tmp'), *folder.glob(f'{METADATA_YAML}.tmp')]
        for p in stale:  # our own temporary metadata files, never data
            p.unlink()
        if stale:
            notes.append(f'removed {len(stale)} stale temporary metadata file(s)')

    if layout.storage == 'sqlite3':
        topics_all: list[dict[str, Any]] = []
        files: list[FileStats] = []
        for f in layout.files:
            problem = sqlite_problem(f) if f.exists() else 'is missing'
            if problem:
                raise BagError(f'{f} {problem}')
            topics, stats = _sqlite_scan(f, old, version)
            files.append(stats)
            by_name = {t['topic_metadata']['name']: t for t in topics_all}
            for t in topics:
                name = t['topic_metadata']['name']
                if name in by_name:
                    by_name[name]['message_count'] += t['message_count']
                else:
                    topics_all.append(t)
        counts = {t['topic_metadata']['name']: t['message_count'] for t in topics_all}
        return _finish_metadata(layout, old, 'sqlite3', files, topics_all, counts, version,
                                (), (), notes, custom=None)

    scans: list[McapScan] = []
    rebuilt: list[Path] = []
    backups: list[Path] = []
    pending: list[tuple[Path, Path]] = []
    for f in layout.files:
        if not f.exists():
            raise BagError(f'{f}: expected the storage file listed in {METADATA_YAML}, got'
                           ' no such file')
        problem = mcap_problem(f)
        if problem is None:
            try:
                scans.append(_mcap_complete_stats(f))
                continue
            except (_Corrupt, struct.error) as exc:
                problem = f'has an unreadable summary ({exc})'
        if 'being recorded' in problem:
            raise BagError(f'{f} {problem}; stop the recording before repairing it')
        if 'bad magic' in problem or 'empty' in problem:
            raise BagError(f'{f} {problem}: nothing to rebuild it from')
        repaired = f.with_name(f.name + '.repaired')
        if repaired.exists():
            repaired.unlink()  # left over from an interrupted repair: our own output
        custom = (old or {}).get('custom_data')

        def serialized(scan: McapScan, custom: Any = custom) -> str:
            if not custom and scan.rosbag2_metadata:
                custom_here = scan.rosbag2_metadata.get('custom_data')
            else:
                custom_here = custom
            info = rosbag2_metadata(
                'mcap', [FileStats(scan.path.name, scan.message_count, scan.start_ns,
                                   scan.end_ns)],
                _topics_from_scans([scan], old, version), custom_data=custom_here,
                version=version)
            return yaml.safe_dump(info, sort_keys=False, default_flow_style=False,
                                  allow_unicode=True).strip()

        scan = rebuild_mcap(f, repaired, serialized)
        _verify_mcap(repaired, scan)
        scans.append(scan)
        pending.append((f, repaired))
        notes += [f'{f.name}: {n}' for n in scan.notes]
        if not scan.complete_data_section:
            notes.append(f'{f.name}: {scan.message_count} messages recovered'
                         + (f' ({scan.salvaged_messages} from cut-off chunks)'
                            if scan.salvaged_messages else '')
                         + (f', {scan.dropped_bytes} bytes of cut-off records dropped'
                            if scan.dropped_bytes else ''))
    for f, repaired in pending:
        backups.append(_swap_in(f, repaired))
        rebuilt.append(f)
    topics = _topics_from_scans(scans, old, version)
    counts: dict[str, int] = {}
    for t in topics:
        counts[t['topic_metadata']['name']] = t['message_count']
    files_stats = [FileStats(s.path.name, s.message_count, s.start_ns, s.end_ns)
                   for s in scans]
    custom = (old or {}).get('custom_data')
    if not custom:
        custom = next((s.rosbag2_metadata.get('custom_data') for s in scans
                       if s.rosbag2_metadata and s.rosbag2_metadata.get('custom_data')), None)
    return _finish_metadata(layout, old, 'mcap', files_stats, topics, counts, version,
                            tuple(rebuilt), tuple(backups), notes, custom=custom)


def _verify_mcap(path: Path, scan: McapScan) -> None:
    """Open the rebuilt file with rosbags: its summary must agree with what was written."""
    try:
        check = _mcap_complete_stats(path)
    except (_Corrupt, struct.error) as exc:
        raise BagError(f'{path}: the rebuilt file does not read back ({exc}); the original'
                       ' is unchanged') from None
    want = {k: v for k, v in scan.channel_counts.items() if v}
    got = {k: v for k, v in check.channel_counts.items() if v}
    if want != got or check.message_count != scan.message_count:
        raise BagError(f'{path}: expected {scan.message_count} messages in the rebuilt file,'
                       f' got {check.message_count}; the original is unchanged')


def _finish_metadata(layout: BagLayout, old: Mapping[str, Any] | None, storage: str,
                     files: Sequence[FileStats], topics: Sequence[dict[str, Any]],
                     counts: Mapping[str, int], version: int, rebuilt: tuple[Path, ...],
                     backups: tuple[Path, ...], notes: list[str],
                     custom: Any) -> RepairReport:
    starts = [f.start_ns for f in files if f.start_ns is not None]
    ends = [f.end_ns for f in files if f.end_ns is not None]
    total = sum(f.message_count for f in files)
    if custom is None and old is not None:
        custom = old.get('custom_data')
    action = 'rebuilt' if rebuilt else 'none'
    if layout.folder is not None and (rebuilt or not _metadata_agrees(layout.metadata, layout,
                                                                      counts)):
        info = rosbag2_metadata(
            storage, files, topics, custom_data=custom if isinstance(custom, dict) else None,
            version=version, ros_distro=str((old or {}).get('ros_distro') or 'rosbags'))
        write_metadata_yaml(layout.folder, info)
        _fsync_dir(layout.folder)
        action = 'rebuilt' if rebuilt else 'metadata'
    return RepairReport(layout.path, action, storage, dict(counts), total,
                        min(starts) if starts else None, max(ends) if ends else None,
                        rebuilt, backups, tuple(notes))
