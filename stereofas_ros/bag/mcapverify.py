"""Verified MCAP reading: every chunk's CRC is checked (by the ``mcap`` library) before any
of its messages is handed out; a chunk that fails is reported and skipped, never passed on as
data. Also the check of a whole file (``stereofas bag info --verify``): every chunk's CRC
and the summary CRC (the data section CRC is not written: see ``mcapchunks``).

The messages come in time order (log time, then file order, as rosbags' reader gives them),
one chunk in memory at a time: each chunk's source yields a marker at its start time first,
so that the merge opens a chunk only when its turn comes.
"""

from __future__ import annotations

import heapq
import os
import sqlite3
import struct
import zlib
from collections.abc import Callable, Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import ChunkIndex

from stereofas_ros.bag.mcaprecords import (
    FRAME,
    MCAP_MAGIC,
    MESSAGE_HEAD_LEN,
    OP_CHUNK,
    OP_MESSAGE,
    McapCorrupt,
    chunk_data,
    parse_message_head,
    read_chunk,
    split_records,
)

Problem = Callable[[str], None]


@dataclass(frozen=True)
class McapIndex:
    """What the summary of one file says: its chunks (by offset) and channel topics."""

    path: Path
    chunks: tuple[ChunkIndex, ...]
    topics: dict[int, str]


def read_index(path: Path) -> McapIndex | None:
    """The chunk index and channels of a complete MCAP file; None when it has no summary or
    no chunk index (an unchunked or cut-off file: read it another way)."""
    try:
        with open(path, 'rb') as f:  # no record longer than the file is ever allocated
            size = os.fstat(f.fileno()).st_size
            summary = SeekingReader(f, record_size_limit=size).get_summary()
    except (McapError, OSError, ValueError, struct.error, EOFError):
        return None
    if summary is None or not summary.chunk_indexes:
        return None
    chunks = tuple(sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset))
    return McapIndex(path, chunks, {cid: c.topic for cid, c in summary.channels.items()})


def describe_chunk(path: Path, ci: ChunkIndex) -> str:
    return (f'{path}: chunk at byte {ci.chunk_start_offset} ({ci.message_start_time} ..'
            f' {ci.message_end_time} ns)')


def load_chunk(f: BinaryIO, ci: ChunkIndex) -> tuple[bytes, int]:
    """The records of the chunk ``ci`` points at, decompressed and CRC-checked (by the
    library), and its CRC (0: none written); :class:`McapCorrupt` when they do not check
    out."""
    size = os.fstat(f.fileno()).st_size
    if ci.chunk_start_offset + ci.chunk_length > size:  # a damaged index: never allocated
        raise McapCorrupt(f'expected a chunk within the file ({size} bytes), got'
                          f' {ci.chunk_length} bytes at {ci.chunk_start_offset}')
    f.seek(ci.chunk_start_offset)
    raw = f.read(ci.chunk_length)
    if len(raw) != ci.chunk_length or len(raw) < FRAME.size:
        raise McapCorrupt(f'expected {ci.chunk_length} bytes, got {len(raw)} (cut off)')
    op, length = FRAME.unpack_from(raw)
    if op != OP_CHUNK or FRAME.size + length != len(raw):
        raise McapCorrupt(f'expected a chunk record of {ci.chunk_length} bytes, got opcode'
                          f' {op:#04x} of {FRAME.size + length}')
    chunk, _ = read_chunk(memoryview(raw)[FRAME.size:])
    return chunk_data(chunk), chunk.uncompressed_crc


def _chunk_messages(f: BinaryIO, index: McapIndex, ci: ChunkIndex, order: int,
                    wanted: dict[int, str], start_ns: int, problem: Problem
                    ) -> Iterator[tuple[int, int, int, str, bytes]]:
    yield ci.message_start_time, order, -1, '', b''  # the marker: opened when its turn comes
    try:
        data = memoryview(load_chunk(f, ci)[0])
        records, stop = split_records(data)
        if stop != len(data):
            raise McapCorrupt(f'expected whole records, got {len(data) - stop} bytes left')
        msgs = []
        for i, (op, _, body, end) in enumerate(records):
            if op != OP_MESSAGE:
                continue
            cid, t = parse_message_head(data[body:end])
            if cid in wanted and t >= start_ns:
                msgs.append((t, order, i, wanted[cid], bytes(data[body + MESSAGE_HEAD_LEN:end])))
    except McapCorrupt as exc:
        problem(f'{describe_chunk(index.path, ci)}: {exc}; skipped')
        return
    msgs.sort()
    yield from msgs


def verified_messages(indexes: Collection[McapIndex], topics: Collection[str] | None,
                      start_ns: int | None, problem: Problem
                      ) -> Iterator[tuple[str, int, bytes]]:
    """(topic, log time, serialized bytes) of ``topics`` (None: all) at or after
    ``start_ns`` from the chunks of the files, in time order; a chunk that fails its CRC (or
    does not parse) is given to ``problem`` as one line and skipped."""
    start = -1 if start_ns is None else start_ns
    files = [open(index.path, 'rb') for index in indexes]  # noqa: SIM115 - closed below
    try:
        sources = []
        order = 0
        for f, index in zip(files, indexes, strict=True):
            wanted = {cid: t for cid, t in index.topics.items()
                      if topics is None or t in topics}
            for ci in index.chunks:
                order += 1
                if ci.message_end_time < start or not wanted:
                    continue
                sources.append(_chunk_messages(f, index, ci, order, wanted, start, problem))
        for t, _, i, topic, data in heapq.merge(*sources):
            if i >= 0:
                yield topic, t, data
    finally:
        for f in files:
            f.close()


# ----------------------------------------------------------------------- whole-file check

@dataclass
class McapVerification:
    """What ``bag info --verify`` found in one file."""

    path: Path
    chunks: int = 0
    chunks_bad: int = 0
    chunks_without_crc: int = 0
    messages: int = 0
    summary_crc: str = 'absent'  # ok | bad | absent (0: not written)
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def as_dict(self) -> dict[str, Any]:
        return {'path': str(self.path), 'chunks': self.chunks, 'chunks_bad': self.chunks_bad,
                'chunks_without_crc': self.chunks_without_crc, 'messages': self.messages,
                'summary_crc': self.summary_crc, 'problems': list(self.problems)}


_FOOTER = struct.Struct('<BQQQI')


def _check_summary_crc(f: BinaryIO, size: int, v: McapVerification) -> None:
    tail = len(MCAP_MAGIC) + _FOOTER.size
    f.seek(size - tail)
    op, _, summary_start, _, crc = _FOOTER.unpack(f.read(_FOOTER.size))
    if op != 0x02 or f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
        v.problems.append(f'{v.path}: expected a footer and the closing magic at the end, got'
                          ' none (cut off? run stereofas bag repair)')
        return
    if crc == 0 or not 0 < summary_start < size - tail:
        return
    f.seek(summary_start)
    if zlib.crc32(f.read(size - len(MCAP_MAGIC) - 4 - summary_start)) == crc:
        v.summary_crc = 'ok'
    else:
        v.summary_crc = 'bad'
        v.problems.append(f'{v.path}: the summary section fails its CRC')


def verify_mcap(path: str | os.PathLike[str]) -> McapVerification:
    """Check every chunk of a complete MCAP file against its CRC, and the summary CRC."""
    p = Path(path)
    v = McapVerification(p)
    with open(p, 'rb') as f:
        size = os.fstat(f.fileno()).st_size
        if size < 2 * len(MCAP_MAGIC) + _FOOTER.size:
            v.problems.append(f'{p}: expected an MCAP file, got {size} bytes')
            return v
        _check_summary_crc(f, size, v)
        index = read_index(p)
        if index is None:
            v.problems.append(f'{p}: expected a chunk index in the summary, got none (cut off'
                              ' or unchunked; stereofas bag repair rebuilds it)')
            return v
        for ci in index.chunks:
            v.chunks += 1
            try:
                data, crc = load_chunk(f, ci)
            except McapCorrupt as exc:
                v.chunks_bad += 1
                v.problems.append(f'{describe_chunk(p, ci)}: {exc}')
                continue
            v.chunks_without_crc += crc == 0
            records, _ = split_records(memoryview(data))
            v.messages += sum(1 for r in records if r[0] == OP_MESSAGE)
    return v


def verify_bag(path: str | os.PathLike[str]) -> list[McapVerification]:
    """:func:`verify_mcap` for every MCAP file of a bag (``stereofas bag info --verify``); a
    .db3 file gets SQLite's own integrity check. Raises BagError for what is not a bag."""
    from stereofas_ros.bag.layout import check_bag

    layout = check_bag(path)
    if layout.storage == 'mcap':
        return [verify_mcap(f) for f in layout.files]
    out = []
    for f in layout.files:
        v = McapVerification(f)
        with sqlite3.connect(f'file:{f}?mode=ro', uri=True) as db:
            rows = [r[0] for r in db.execute('PRAGMA integrity_check')]
            v.messages = int(db.execute('SELECT count(*) FROM messages').fetchone()[0])
        if rows != ['ok']:
            v.problems += [f'{f}: {r}' for r in rows]
        out.append(v)
    return out
