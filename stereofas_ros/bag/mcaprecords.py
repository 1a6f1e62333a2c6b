"""MCAP records: opcodes, the record framing a damaged file is walked by, record bodies read
and written with the ``mcap`` library, and what a scan of one file found (:class:`McapScan`).

Record bodies (schemas, channels, messages, chunks, indexes, statistics, footer ...) are the
``mcap`` library's record classes, read through a bounded stream and written through its
``RecordBuilder``. The framing, one opcode byte and a u64 body length in front of every
record, is read here by hand: the library's ``StreamReader`` hides it (no record offsets, no
opcode of a record it skips), skips unknown opcodes silently, does not check a body against
its declared length, and raises on a cut-off last record before handing out what it read. A
repair needs all four: where each record starts and ends, which opcode is invalid (the end of
what can be trusted), custom records to keep, and the complete part of a cut-off chunk.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any, TypeVar

from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.exceptions import McapError, UnsupportedCompressionError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, McapRecord, Message, Schema
from mcap.stream_reader import CRCValidationError, get_chunk_data_stream

MCAP_MAGIC = b'\x89MCAP0\r\n'
ROSBAG2_METADATA_NAME = 'rosbag2'  # the MCAP metadata record rosbag2 writes

OP_HEADER = int(Opcode.HEADER)
OP_FOOTER = int(Opcode.FOOTER)
OP_SCHEMA = int(Opcode.SCHEMA)
OP_CHANNEL = int(Opcode.CHANNEL)
OP_MESSAGE = int(Opcode.MESSAGE)
OP_CHUNK = int(Opcode.CHUNK)
OP_MESSAGE_INDEX = int(Opcode.MESSAGE_INDEX)
OP_CHUNK_INDEX = int(Opcode.CHUNK_INDEX)
OP_ATTACHMENT = int(Opcode.ATTACHMENT)
OP_ATTACHMENT_INDEX = int(Opcode.ATTACHMENT_INDEX)
OP_STATISTICS = int(Opcode.STATISTICS)
OP_METADATA = int(Opcode.METADATA)
OP_METADATA_INDEX = int(Opcode.METADATA_INDEX)
OP_SUMMARY_OFFSET = int(Opcode.SUMMARY_OFFSET)
OP_DATA_END = int(Opcode.DATA_END)
SUMMARY_OPS = frozenset({OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT_INDEX,
                         OP_STATISTICS, OP_METADATA_INDEX, OP_SUMMARY_OFFSET})
"""Opcodes of index and summary records: a rebuild writes its own, so it skips these."""

FRAME = struct.Struct('<BQ')
"""The framing in front of every MCAP record: opcode (u8) and body length (u64)."""
FOOTER_BODY_LEN = 20
FOOTER_LEN = FRAME.size + FOOTER_BODY_LEN + len(MCAP_MAGIC)
"""The footer record and the closing magic: the last bytes of a complete MCAP file."""
MESSAGE_HEAD_LEN = 22  # channel id, sequence, log time, publish time

_KNOWN_COMPRESSIONS = ('', 'zstd', 'lz4')
MAX_CHUNK_BYTES = 1 << 32
"""The largest uncompressed chunk read (a writer closes chunks at about 1 MiB): a damaged
size field is refused before a decompressor allocates it."""
R = TypeVar('R', bound=McapRecord)


class McapCorrupt(Exception):
    """A record that does not parse. Internal to the bag package: callers turn it into a
    repair note or a :class:`~stereofas_ros.errors.BagError` naming the file."""


class BoundedStream(ReadDataStream):
    """The ``mcap`` library's read stream, over one record body in memory. ``strict``: a read
    past the end raises :class:`McapCorrupt` (the library's own stream returns the short data);
    else the short data is returned and :attr:`cut` is set (a cut-off chunk keeps what
    arrived)."""

    def __init__(self, body: bytes | memoryview, strict: bool = True) -> None:
        super().__init__(BytesIO(b''))
        self._body = memoryview(body)
        self._pos = 0
        self.strict = strict
        self.cut = False

    @property
    def count(self) -> int:
        return self._pos

    def read(self, length: int) -> bytes:
        end = self._pos + length
        if length < 0 or end > len(self._body):
            if self.strict or length < 0:
                raise McapCorrupt(f'expected {length} more bytes at {self._pos}, got'
                                  f' {len(self._body) - self._pos}')
            self.cut = True
        data = bytes(self._body[self._pos:end])
        self._pos += len(data)
        return data


_PARSE_ERRORS = (McapError, McapCorrupt, struct.error, UnicodeDecodeError)


def read_record(record_type: type[R], body: bytes | memoryview, *args: Any) -> R:
    """Parse one record body (without its framing) with the ``mcap`` library's
    ``record_type.read``; raises :class:`McapCorrupt` when it does not fit the body."""
    try:
        # mcap's McapRecord base declares no read(); every record class has one (static)
        record = record_type.read(BoundedStream(body), *args)  # type: ignore[attr-defined]
    except _PARSE_ERRORS as exc:
        raise McapCorrupt(f'expected a {record_type.__name__} record, got: {exc}') from None
    return record


def record_bytes(*records: McapRecord) -> bytes:
    """The records, framed, as the ``mcap`` library writes them."""
    builder = RecordBuilder()
    for record in records:
        record.write(builder)
    # mcap's RecordBuilder.end() is unannotated (it returns the bytes written)
    return builder.end()  # type: ignore[no-untyped-call]


def split_records(data: memoryview) -> tuple[list[tuple[int, int, int, int]], int]:
    """The complete records in ``data``: (op, start, body_start, end) each, and the offset
    where parsing stopped (``len(data)`` when everything parsed). Framing only (see the module
    docstring); opcode 0 ends the data (zero padding, or garbage)."""
    out = []
    pos, n = 0, len(data)
    while pos + FRAME.size <= n:
        op, length = FRAME.unpack_from(data, pos)
        end = pos + FRAME.size + length
        if op == 0 or end > n:
            break
        out.append((op, pos, pos + FRAME.size, end))
        pos = end
    return out, pos


def read_chunk(body: bytes | memoryview, strict: bool = True) -> tuple[Chunk, bool]:
    """A chunk record's body through the library: the chunk, and whether its data was cut
    short (only possible with ``strict=False``, for the last record of a cut-off file)."""
    stream = BoundedStream(body, strict=strict)
    try:
        chunk = Chunk.read(stream)
    except _PARSE_ERRORS as exc:
        raise McapCorrupt(f'expected a chunk header, got: {exc}') from None
    return chunk, stream.cut


def chunk_data(chunk: Chunk) -> bytes:
    """The chunk's records, decompressed and CRC-checked by the library."""
    compression = chunk.compression
    if compression not in _KNOWN_COMPRESSIONS:  # the library would take it as uncompressed
        raise McapCorrupt(f'expected chunk compression "", zstd or lz4, got {compression!r}')
    if chunk.uncompressed_size > MAX_CHUNK_BYTES or (
            not compression and chunk.uncompressed_size != len(chunk.data)):
        raise McapCorrupt(f'expected an uncompressed size of at most {MAX_CHUNK_BYTES} bytes'
                          f' (that of the data when uncompressed), got'
                          f' {chunk.uncompressed_size}')
    try:
        stream, size = get_chunk_data_stream(chunk, validate_crc=True)
        data = stream.read(size) if size else b''
    except CRCValidationError:
        raise McapCorrupt('CRC mismatch') from None
    except UnsupportedCompressionError as exc:
        raise McapCorrupt(f'expected a {compression} decompressor, got: {exc}') from None
    except Exception as exc:  # noqa: BLE001 - the decompressors raise their own error types
        raise McapCorrupt(f'expected {compression} data, got: {exc}') from None
    if len(data) != chunk.uncompressed_size:
        raise McapCorrupt(f'expected {chunk.uncompressed_size} bytes, got {len(data)}')
    return data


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
    """One MCAP schema: the message type (``name``), its encoding and definition text."""

    id: int
    name: str
    encoding: str
    data: str


def schema_info(schema: Schema) -> SchemaInfo:
    return SchemaInfo(schema.id, schema.name, schema.encoding,
                      bytes(schema.data).decode('utf-8', errors='replace'))


def channel_info(channel: Channel) -> ChannelInfo:
    return ChannelInfo(channel.id, channel.schema_id, channel.topic, channel.message_encoding,
                       dict(channel.metadata))


def parse_schema(body: memoryview) -> SchemaInfo:
    """A schema record body; raises :class:`McapCorrupt` (also for the reserved id 0)."""
    schema = schema_info(read_record(Schema, body))
    if schema.id == 0:
        raise McapCorrupt('expected a schema id > 0, got 0')
    return schema


def parse_channel(body: memoryview) -> ChannelInfo:
    return channel_info(read_record(Channel, body))


def parse_message_head(body: memoryview) -> tuple[int, int]:
    """(channel id, log time) of a message record body; its data is not read (the record is
    copied byte for byte)."""
    if len(body) < MESSAGE_HEAD_LEN:
        raise McapCorrupt(f'expected a message record of {MESSAGE_HEAD_LEN} bytes or more,'
                          f' got {len(body)}')
    msg = read_record(Message, body[:MESSAGE_HEAD_LEN], MESSAGE_HEAD_LEN)
    return msg.channel_id, msg.log_time


@dataclass
class McapScan:
    """What a rebuild found in (and kept from) one MCAP file, or what the summary of a
    complete one says."""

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
