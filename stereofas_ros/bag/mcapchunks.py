"""Fewer copies for rosbags' MCAP writer: chunks that keep references to the messages.

rosbags' writer copies every message five times on its way to the file (into a record
buffer, into the chunk buffer, out of it, into the chunk record, into the file buffer). At
the image rates of a session (4 MB a frame when ``stereofas process`` writes the raw and the
aligned topics) those copies are most of the writing process's CPU time. :func:`install`
replaces, on one writer's storage, the message write and the chunk close by versions that
keep the chunk as a list of pieces (the serialized messages by reference) and write them to
the file as they are. The file is what rosbags writes (uncompressed chunks), byte for byte but
for the CRCs, which rosbags leaves at 0: each chunk's CRC-32 of its records (computed over the
pieces, one pass) and, after the close (:func:`write_summary_crc`), the footer's CRC of the
summary section, so that readers (ours, the ``mcap`` library, Foxglove) detect flipped bytes.
The data section CRC stays 0 ("not computed", as the format allows): it would cost a second
pass over every byte, and the chunk CRCs already cover every message. Everything else
(schemas, channels, summary, statistics) is still rosbags' own code.

This patches rosbags' internals (``McapWriter.chunk``, a ``PendingChunk`` dataclass, its
``write``/``close_chunk`` and counters), as rosbags 0.11 has them. On another rosbags version,
or internals that are not as expected, :func:`install` leaves the writer as it is (rosbags'
own, slower code) and warns once.
"""

from __future__ import annotations

import dataclasses
import os
import struct
import types
import warnings
import zlib
from collections import defaultdict
from importlib.metadata import PackageNotFoundError, version
from typing import Any

SUPPORTED_ROSBAGS = ((0, 11), (0, 12))
"""[first, end) (major, minor) of the rosbags versions whose MCAP writer this patches (keep
in step with requirements/base.txt and setup.py)."""
try:
    ROSBAGS_VERSION = version('rosbags')
except PackageNotFoundError:  # pragma: no cover - rosbags is a dependency
    ROSBAGS_VERSION = ''
_CHUNK_FIELDS = ('message_start_time', 'message_end_time', 'bio', 'msgs')
_STORAGE_ATTRS = ('chunk', 'chunks', 'bio', 'channel_stats', 'compression',
                  'message_start_time', 'message_end_time', 'write', 'close_chunk')
_warned: set[str] = set()

_MESSAGE_HEAD = struct.Struct('<BQHIQQ')  # op, record length, channel, sequence, 2 times
_CHUNK_HEAD = struct.Struct('<BQQQQI')  # op, record length, start, end, size, crc
_SMALL = 4096  # pieces below this are gathered into one buffer (schemas, headers)


class PieceBuffer:
    """The part of BytesIO a rosbags chunk uses (write, tell), keeping large ``bytes``
    writes by reference and gathering small ones."""

    def __init__(self) -> None:
        self.pieces: list[bytes | bytearray] = []
        self._tail = bytearray()
        self._size = 0

    def write(self, data: Any) -> int:
        n = len(data) if isinstance(data, (bytes, bytearray)) else memoryview(data).nbytes
        if n >= _SMALL and isinstance(data, bytes):
            if self._tail:
                self.pieces.append(self._tail)
                self._tail = bytearray()
            self.pieces.append(data)
        else:
            self._tail += data
        self._size += n
        return n

    def tell(self) -> int:
        return self._size

    def parts(self) -> list[bytes | bytearray]:
        return [*self.pieces, self._tail] if self._tail else list(self.pieces)


def _new_chunk(storage: Any) -> Any:
    return type(storage.chunk)(2**63 - 1, 0, PieceBuffer(), defaultdict(list))


def _write(self: Any, connection: Any, timestamp: int, data: Any) -> None:
    """rosbags' McapWriter.write, without copying ``data`` (bytes are kept by reference;
    anything else is copied once, since the caller may reuse it)."""
    if not isinstance(data, bytes):
        data = bytes(data)
    self.message_start_time = min(timestamp, self.message_start_time)
    self.message_end_time = max(timestamp, self.message_end_time)
    self.channel_stats[connection.id] += 1
    chunk = self.chunk
    chunk.message_start_time = min(timestamp, chunk.message_start_time)
    chunk.message_end_time = max(timestamp, chunk.message_end_time)
    chunk.msgs[connection.id].append((timestamp, chunk.bio.tell()))
    chunk.bio.write(_MESSAGE_HEAD.pack(0x05, 22 + len(data), connection.id, 0, timestamp,
                                       timestamp))
    chunk.bio.write(data)
    if chunk.bio.tell() > 2**20:
        self.close_chunk()


def _close_chunk(self: Any) -> None:
    """rosbags' McapWriter.close_chunk for uncompressed chunks, writing the pieces."""
    chunk = self.chunk
    size = chunk.bio.tell()
    parts = chunk.bio.parts()
    bio = self.bio
    chunk_start = bio.tell()
    crc = 0
    for part in parts:
        crc = zlib.crc32(part, crc)
    # chunk record: start, end, uncompressed size, crc of the records, compression '' (a u32
    # 0), compressed size, records
    bio.write(_CHUNK_HEAD.pack(0x06, 8 + 8 + 8 + 4 + 4 + 8 + size, chunk.message_start_time,
                               chunk.message_end_time, size, crc))
    bio.write(struct.pack('<IQ', 0, size))
    for part in parts:
        bio.write(part)
    chunk_end = bio.tell()
    offsets: list[tuple[int, int]] = []
    for cid, msgs in chunk.msgs.items():
        offsets.append((cid, bio.tell()))
        body = struct.pack(f'<HI{2 * len(msgs)}Q', cid, 16 * len(msgs),
                           *(x for pair in msgs for x in pair))
        bio.write(struct.pack('<BQ', 0x07, len(body)))
        bio.write(body)
    index = struct.pack('<QQQQI', chunk.message_start_time, chunk.message_end_time,
                        chunk_start, chunk_end - chunk_start, 10 * len(offsets))
    index += b''.join(struct.pack('<HQ', cid, off) for cid, off in offsets)
    index += struct.pack('<QIQQ', bio.tell() - chunk_end, 0, size, size)
    self.chunks.append(_Record(index))
    self.chunk = _new_chunk(self)


class _Record:
    """A finished chunk-index record body, as rosbags keeps them (it writes each one with
    ``write_record(bio, 0x08, rec)``, which reads ``tell()`` and ``getbuffer()``)."""

    def __init__(self, body: bytes) -> None:
        self._body = body

    def tell(self) -> int:
        return len(self._body)

    def getbuffer(self) -> bytes:
        return self._body


_FOOTER_TAIL = struct.Struct('<BQQQI8s')  # op, length, summary start, offsets start, crc, magic


def write_summary_crc(path: str | os.PathLike[str]) -> bool:
    """Fill in the footer's summary CRC of a closed MCAP file (CRC-32 of the summary section
    up to the footer's crc field); False (nothing changed) if the file has no summary or its
    end is not a footer."""
    with open(path, 'r+b') as f:
        size = f.seek(0, os.SEEK_END)
        if size < _FOOTER_TAIL.size:
            return False
        f.seek(size - _FOOTER_TAIL.size)
        op, length, summary_start, offsets_start, crc, magic = _FOOTER_TAIL.unpack(
            f.read(_FOOTER_TAIL.size))
        crc_at = size - 12  # the u32 crc, then the 8-byte magic
        if op != 0x02 or length != 20 or magic[1:5] != b'MCAP' or not 0 < summary_start < crc_at:
            return False
        f.seek(summary_start)
        value = 0
        left = crc_at - summary_start
        while left:
            block = f.read(min(left, 1 << 20))
            if not block:
                return False
            value = zlib.crc32(block, value)
            left -= len(block)
        f.seek(crc_at)
        f.write(struct.pack('<I', value))
    return True


def rosbags_supported(rosbags_version: str) -> bool:
    """Whether ``rosbags_version`` (e.g. '0.11.9') is in :data:`SUPPORTED_ROSBAGS`."""
    try:
        major, minor = (int(p) for p in rosbags_version.split('.')[:2])
    except ValueError:
        return False
    first, end = SUPPORTED_ROSBAGS
    return first <= (major, minor) < end


def _internals_problem(storage: Any) -> str | None:
    missing = [a for a in _STORAGE_ATTRS if not hasattr(storage, a)]
    if missing:
        return f'its MCAP writer has no {", ".join(missing)}'
    chunk = storage.chunk
    if not dataclasses.is_dataclass(chunk) or isinstance(chunk, type) or tuple(
            f.name for f in dataclasses.fields(chunk)) != _CHUNK_FIELDS:
        return f'its pending chunk is not a dataclass of {", ".join(_CHUNK_FIELDS)}'
    if not hasattr(getattr(chunk, 'bio', None), 'getvalue'):
        return 'its pending chunk has no BytesIO buffer'
    return None


def _fall_back(reason: str) -> bool:
    if reason not in _warned:
        _warned.add(reason)
        warnings.warn(f'stereofas_ros.bag.mcapchunks: {reason}; writing bags with the plain'
                      ' rosbags writer (correct, but more copies per message)',
                      RuntimeWarning, stacklevel=3)
    return False


def install(storage: Any) -> bool:
    """Use the piece chunks on a freshly opened rosbags McapWriter with uncompressed chunks
    (nothing written to its chunk but the schemas and channels so far). False if the
    storage is not one (nothing changed); also False, with one warning, on a rosbags version
    outside :data:`SUPPORTED_ROSBAGS` or whose writer internals are not as expected."""
    if not rosbags_supported(ROSBAGS_VERSION):
        first, end = ('.'.join(map(str, v)) for v in SUPPORTED_ROSBAGS)
        return _fall_back(f'rosbags {ROSBAGS_VERSION} is not in the range it was written for'
                          f' (>={first}, <{end})')
    problem = _internals_problem(storage)
    if problem is not None:
        return _fall_back(f'rosbags {ROSBAGS_VERSION}: {problem}')
    chunk = storage.chunk
    if storage.compression != '' or chunk.msgs:
        return False
    pieces = PieceBuffer()
    pieces.write(chunk.bio.getvalue())  # schemas and channels written before
    storage.chunk = type(chunk)(chunk.message_start_time, chunk.message_end_time, pieces,
                                chunk.msgs)
    storage.write = types.MethodType(_write, storage)
    storage.close_chunk = types.MethodType(_close_chunk, storage)
    return True
